#include "mcscan/motion/plot.h"

#include <cmath>
#include <fmt/format.h>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/io/chart.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::motion {

// As the paper's Fig. 3: the measured trace (dots) over the Eq. (1) model, seconds on x, and
// the residual below.
void write_motion_plot(const std::string& path, const PlotData& d) {
  if (d.t_frames.empty() || d.t_frames.size() != d.z_mm.size())
    throw InvalidArgument("plot", "needs equally many (>0) times and values");
  const double fps = d.model.fps > 0 ? d.model.fps : 1.0;
  io::Chart c;
  c.title = d.title;
  c.xlabel = d.model.fps > 0 ? fmt::format("time (s; {:.3g} frames/s)", fps) : "time (frames)";
  io::ChartPanel top;
  top.ylabel = "displacement along the principal direction (mm)";
  io::ChartSeries measured{"measured (PCA projection of the tracked trace)", {}, d.z_mm, {180, 119, 31}, 1.0, false, true};
  for (double t : d.t_frames) measured.x.push_back(t / fps);
  if (d.draw_model) {
    io::ChartSeries model{fmt::format("Eq. (1) model, n = {}", d.model.n), {}, {}, {40, 39, 214}, 2.0, false, false};
    const double t0 = d.t_frames.front(), t1 = d.t_frames.back();
    for (int i = 0; i <= 1000; ++i) {
      const double t = t0 + (t1 - t0) * i / 1000.0;
      model.x.push_back(t / fps);
      model.y.push_back(d.model.at_frame(t));
    }
    top.series.push_back(std::move(model));  // under the measured dots
    top.marks.push_back({d.model.z0_mm, false, "exhale z0", {40, 39, 214}});
    top.marks.push_back({d.model.z0_mm - d.model.b_mm, false, "inhale z0 - b", {40, 39, 214}});
    double ss = 0;
    io::ChartSeries res{"", measured.x, {}, {60, 60, 60}, 1.0, false, true};
    for (std::size_t i = 0; i < d.t_frames.size(); ++i) {
      res.y.push_back(d.z_mm[i] - d.model.at_frame(d.t_frames[i]));
      ss += res.y.back() * res.y.back();
    }
    c.subtitle = fmt::format("z0 {:.3f} mm, b {:.3f} mm, tau {:.2f} frames ({:.3f} s), phi {:.3f} rad, n {}; RMS residual {:.3f} mm",
                             d.model.z0_mm, d.model.b_mm, d.model.tau_frames, d.model.tau_s(), d.model.phi_rad, d.model.n,
                             std::sqrt(ss / static_cast<double>(d.t_frames.size())));
    top.series.push_back(std::move(measured));
    io::ChartPanel bottom;
    bottom.ylabel = "residual (mm)";
    bottom.weight = 0.4;
    bottom.series.push_back(std::move(res));
    bottom.marks.push_back({0.0, false, "", {40, 39, 214}});
    c.panels = {std::move(top), std::move(bottom)};
  } else {
    c.subtitle = "no model: the fit did not converge";
    top.series.push_back(std::move(measured));
    c.panels = {std::move(top)};
  }
  c.height = d.draw_model ? 640 : 460;
  io::write_chart(path, c);
}

}  // namespace mcscan::motion

namespace mcscan::motion {

void write_curves_plot(const std::string& path, const std::vector<double>& t, const std::vector<Curve>& curves,
                       const std::string& title, const std::string& y_label) {
  if (t.size() < 2 || curves.empty()) throw InvalidArgument("plot", "needs >= 2 times and at least one curve");
  for (const auto& c : curves)
    if (c.values.size() != t.size()) throw InvalidArgument("plot", "curve '" + c.label + "' has a different length");
  static const cv::Scalar bgr[] = {{180, 119, 31}, {40, 39, 214}, {44, 160, 44}, {189, 103, 148}, {14, 127, 255}, {75, 86, 140}};
  io::Chart ch;
  ch.title = title;
  ch.xlabel = "time (s)";
  ch.width = 1200;
  io::ChartPanel p;
  p.ylabel = y_label;
  for (std::size_t c = 0; c < curves.size(); ++c)
    p.series.push_back({curves[c].label, t, curves[c].values, bgr[c % 6], c == 0 ? 1.0 : 1.4, false, false});
  ch.panels.push_back(std::move(p));
  io::write_chart(path, ch);
}

}  // namespace mcscan::motion
