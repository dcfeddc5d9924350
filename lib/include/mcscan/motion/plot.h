#pragma once
// A plot of the projected (PCA) trace and the fitted Eq. (1) model: PNG (drawn with OpenCV) or
// SVG (written as text), chosen by the file extension.
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"

namespace mcscan::motion {

struct PlotData {
  std::vector<double> t_frames;     // sample times (frames)
  std::vector<double> z_mm;         // projected trace
  BreathingModel model;             // fitted model (drawn when draw_model)
  bool draw_model = true;
  std::string title;
};

/// Writes `path` (.png or .svg). Throws InvalidArgument("plot") for another extension or empty
/// data, FileError when the file cannot be written.
void write_motion_plot(const std::string& path, const PlotData& data);

}  // namespace mcscan::motion

namespace mcscan::motion {

/// Several curves over time (s) in one plot, e.g. truth against predictions: PNG or SVG by the
/// extension. NaN values are gaps. Throws InvalidArgument("plot") for another extension, no
/// curve or mismatched sizes, FileError when the file cannot be written.
struct Curve {
  std::string label;
  std::vector<double> values;  // one per time
};
void write_curves_plot(const std::string& path, const std::vector<double>& t_s, const std::vector<Curve>& curves,
                       const std::string& title, const std::string& y_label = "projection (mm)");

}  // namespace mcscan::motion
