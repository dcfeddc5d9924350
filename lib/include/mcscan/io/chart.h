#pragma once
// A small line chart for the commands' figures (fit.png, ncc.png): stacked panels sharing the x
// axis, 1-2-5 ticks, axis labels with units, dashed reference lines, a legend. Written as PNG
// (OpenCV drawing) or SVG (text), chosen by the extension.
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::io {

struct ChartSeries {
  std::string label;           // legend text ("" = not in the legend)
  std::vector<double> x, y;    // non-finite y values break the line
  cv::Scalar bgr{180, 119, 31};
  double width = 1.5;
  bool dashed = false;
  bool dots = false;           // a dot at every sample (measured data)
};

struct ChartMark {             // a vertical (x) or horizontal (y) reference line with a label
  double at = 0;
  bool vertical = true;
  std::string label;
  cv::Scalar bgr{90, 90, 90};
};

struct ChartPanel {
  std::string ylabel;          // with the unit: "displacement (mm)"
  double weight = 1.0;         // share of the height
  std::vector<ChartSeries> series;
  std::vector<ChartMark> marks;
  bool fixed_y = false;        // use y0..y1 instead of the data range
  double y0 = 0, y1 = 1;
};

struct Chart {
  std::string title, subtitle, xlabel;  // xlabel with the unit: "time (s)"
  std::vector<ChartPanel> panels;       // top to bottom; the x axis is labelled under the last
  int width = 1000, height = 560;
};

/// 1-2-5 tick positions covering [lo, hi] with about `n` intervals.
std::vector<double> nice_ticks(double lo, double hi, int n);

/// Writes `path` (.png or .svg). Throws InvalidArgument("plot") for another extension or no
/// panel, FileError when the file cannot be written.
void write_chart(const std::string& path, const Chart& chart);

}  // namespace mcscan::io
