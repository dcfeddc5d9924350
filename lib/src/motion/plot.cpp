#include "mcscan/motion/plot.h"

#include <cmath>
#include <fmt/format.h>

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
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext != ".png" && ext != ".svg") throw InvalidArgument("plot", "file must end in .png or .svg (got '" + path + "')");
  Frame f;
  f.w = 1200;
  f.top = 30 + 16 * static_cast<int>(curves.size());
  f.t0 = t.front();
  f.t1 = std::max(t.back(), f.t0 + 1e-6);
  double lo = INFINITY, hi = -INFINITY;
  for (const auto& c : curves)
    for (double v : c.values)
      if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  if (!std::isfinite(lo)) lo = 0, hi = 1;
  const double pad = std::max(0.05 * (hi - lo), 1e-3);
  f.z0 = lo - pad;
  f.z1 = hi + pad;
  static const char* svg_colours[] = {"#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"};
  static const cv::Scalar bgr[] = {{180, 119, 31}, {40, 39, 214}, {44, 160, 44}, {189, 103, 148}, {14, 127, 255}, {75, 86, 140}};
  // Runs of finite values.
  auto runs = [&](const std::vector<double>& v) {
    std::vector<std::vector<std::pair<double, double>>> out(1);
    for (std::size_t i = 0; i < v.size(); ++i) {
      if (std::isfinite(v[i])) out.back().emplace_back(f.x(t[i]), f.y(v[i]));
      else if (!out.back().empty()) out.emplace_back();
    }
    return out;
  };
  const int ticks = 8;
  if (ext == ".svg") {
    io::AtomicOutput file(path);
    std::ostream& out = file.out();
    out << fmt::format("<svg xmlns='http://www.w3.org/2000/svg' width='{}' height='{}' font-family='sans-serif' font-size='12'>\n", f.w, f.h);
    out << "<rect width='100%' height='100%' fill='white'/>\n";
    out << fmt::format("<text x='{}' y='18' font-size='14'>{}</text>\n", f.left, title);
    out << fmt::format("<rect x='{}' y='{}' width='{}' height='{}' fill='none' stroke='black'/>\n", f.left, f.top,
                       f.w - f.left - f.right, f.h - f.top - f.bottom);
    for (int i = 0; i <= ticks; ++i) {
      const double tt = f.t0 + (f.t1 - f.t0) * i / ticks, z = f.z0 + (f.z1 - f.z0) * i / ticks;
      out << fmt::format("<text x='{:.1f}' y='{}' text-anchor='middle'>{:.1f}</text>\n", f.x(tt), f.h - f.bottom + 16, tt);
      out << fmt::format("<text x='{}' y='{:.1f}' text-anchor='end'>{:.2f}</text>\n", f.left - 4, f.y(z) + 4, z);
    }
    out << fmt::format("<text x='{}' y='{}' text-anchor='middle'>time (s)</text>\n", f.w / 2, f.h - 8);
    out << fmt::format("<text x='14' y='{}' transform='rotate(-90 14 {})' text-anchor='middle'>{}</text>\n", f.h / 2, f.h / 2, y_label);
    for (std::size_t c = 0; c < curves.size(); ++c) {
      const char* col = svg_colours[c % 6];
      for (const auto& r : runs(curves[c].values)) {
        if (r.size() < 2) continue;
        out << fmt::format("<polyline fill='none' stroke='{}' stroke-width='1.2' points='", col);
        for (const auto& [x, y] : r) out << fmt::format("{:.1f},{:.1f} ", x, y);
        out << "'/>\n";
      }
      out << fmt::format("<text x='{}' y='{}' fill='{}'>{}</text>\n", f.left, 34 + 16 * static_cast<int>(c), col, curves[c].label);
    }
    out << "</svg>\n";
    file.commit();
    return;
  }
  cv::Mat img(f.h, f.w, CV_8UC3, cv::Scalar(255, 255, 255));
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  cv::rectangle(img, cv::Point(f.left, f.top), cv::Point(f.w - f.right, f.h - f.bottom), cv::Scalar(0, 0, 0));
  for (int i = 0; i <= ticks; ++i) {
    const double tt = f.t0 + (f.t1 - f.t0) * i / ticks, z = f.z0 + (f.z1 - f.z0) * i / ticks;
    cv::putText(img, fmt::format("{:.1f}", tt), cv::Point(static_cast<int>(f.x(tt)) - 10, f.h - f.bottom + 18), font, 0.4,
                cv::Scalar(0, 0, 0));
    cv::putText(img, fmt::format("{:.2f}", z), cv::Point(8, static_cast<int>(f.y(z)) + 4), font, 0.4, cv::Scalar(0, 0, 0));
  }
  cv::putText(img, "time (s)", cv::Point(f.w / 2 - 30, f.h - 10), font, 0.45, cv::Scalar(0, 0, 0));
  cv::putText(img, title, cv::Point(f.left, 18), font, 0.5, cv::Scalar(0, 0, 0));
  for (std::size_t c = 0; c < curves.size(); ++c) {
    for (const auto& r : runs(curves[c].values)) {
      std::vector<cv::Point> pts;
      for (const auto& [x, y] : r) pts.emplace_back(static_cast<int>(std::lround(x)), static_cast<int>(std::lround(y)));
      if (pts.size() >= 2) cv::polylines(img, pts, false, bgr[c % 6], 1, cv::LINE_AA);
    }
    cv::putText(img, curves[c].label, cv::Point(f.left, 34 + 16 * static_cast<int>(c)), font, 0.45, bgr[c % 6]);
  }
  io::write_image_atomic(path, img);
}

}  // namespace mcscan::motion
