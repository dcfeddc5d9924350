// NCC curves as in the paper's Fig. 4 (io::write_chart: PNG or SVG by the extension).
#include <algorithm>
#include <cmath>
#include <fmt/format.h>

#include "mcscan/core/error.h"
#include "mcscan/io/chart.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/ultrasound/ncc.h"

namespace mcscan::ultrasound {
namespace {
const cv::Scalar kColours[] = {{200, 90, 20}, {40, 40, 220}, {40, 160, 40}, {160, 40, 160}, {0, 140, 220}};
}  // namespace

void plot_ncc(const std::string& path, const std::vector<NccCurve>& curves, const std::string& title) {
  if (curves.empty()) throw InvalidArgument("curves", "nothing to plot");
  // Seconds from the first frame when every curve has a finite timestamp per frame.
  bool seconds = true;
  for (const auto& c : curves) {
    seconds = seconds && c.timestamp_s.size() == c.ncc.size() && !c.ncc.empty();
    for (double t : c.timestamp_s) seconds = seconds && std::isfinite(t);
  }
  io::Chart ch;
  ch.width = 960;
  ch.height = 500;
  ch.title = title;
  ch.xlabel = seconds ? "time (s)" : "frame";
  io::ChartPanel p;
  p.ylabel = "NCC to the reference frame";
  p.fixed_y = true;
  p.y0 = 0;
  p.y1 = 1.02;
  for (std::size_t k = 0; k < curves.size(); ++k) {
    const auto& c = curves[k];
    const auto sm = summarize(c.ncc);
    io::ChartSeries s{fmt::format("{} (mean {:.3f}, p05 {:.3f})", c.label, sm.mean, sm.p05), {}, c.ncc, kColours[k % 5], 2.0, false, false};
    const double t0 = seconds ? c.timestamp_s.front() : 0.0;
    for (std::size_t i = 0; i < c.ncc.size(); ++i) s.x.push_back(seconds ? c.timestamp_s[i] - t0 : static_cast<double>(i));
    if (c.reference_frame && *c.reference_frame < c.ncc.size()) {
      const double at = s.x[*c.reference_frame];
      bool dup = false;
      for (const auto& m : p.marks) dup = dup || std::abs(m.at - at) < 1e-9;
      if (!dup)
        p.marks.push_back({at, true, fmt::format("reference: frame {}{}", *c.reference_frame, curves.size() > 1 ? " (" + c.label + ")" : ""),
                           kColours[k % 5] * 0.7});
    }
    p.series.push_back(std::move(s));
  }
  ch.panels.push_back(std::move(p));
  io::write_chart(path, ch);
}

}  // namespace mcscan::ultrasound
