#include "mcscan/io/media.h"
#include "mcscan/motion/plot.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fmt/format.h>
#include <fstream>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

namespace mcscan::motion {

namespace {
struct Frame {
  double t0, t1, z0, z1;
  int w = 1000, h = 440, left = 70, right = 20, top = 64, bottom = 50;
  double x(double t) const { return left + (t - t0) / (t1 - t0) * (w - left - right); }
  double y(double z) const { return top + (z1 - z) / (z1 - z0) * (h - top - bottom); }
};
}  // namespace

void write_motion_plot(const std::string& path, const PlotData& d) {
  if (d.t_frames.empty() || d.t_frames.size() != d.z_mm.size())
    throw InvalidArgument("plot", "needs equally many (>0) times and values");
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext != ".png" && ext != ".svg") throw InvalidArgument("plot", "file must end in .png or .svg (got '" + path + "')");

  Frame f;
  f.t0 = d.t_frames.front();
  f.t1 = std::max(d.t_frames.back(), f.t0 + 1);
  // The model, sampled at sub-frame steps.
  std::vector<std::pair<double, double>> model;
  if (d.draw_model) {
    const int steps = 800;
    for (int i = 0; i <= steps; ++i) {
      const double t = f.t0 + (f.t1 - f.t0) * i / steps;
      model.emplace_back(t, d.model.at_frame(t));
    }
  }
  double lo = *std::min_element(d.z_mm.begin(), d.z_mm.end()), hi = *std::max_element(d.z_mm.begin(), d.z_mm.end());
  for (const auto& [t, z] : model) { lo = std::min(lo, z); hi = std::max(hi, z); }
  const double pad = std::max(0.05 * (hi - lo), 1e-3);
  f.z0 = lo - pad;
  f.z1 = hi + pad;
  const double fps = d.model.fps > 0 ? d.model.fps : 1.0;
  const std::string xlabel = fmt::format("time (s, {:.3g} frames/s)", fps);
  const std::string legend = d.draw_model ? fmt::format("fit: z0 {:.3f} mm, b {:.3f} mm, tau {:.2f} frames ({:.3f} s), phi {:.3f} rad, n {}",
                                                        d.model.z0_mm, d.model.b_mm, d.model.tau_frames, d.model.tau_s(),
                                                        d.model.phi_rad, d.model.n)
                                            : std::string("no model (fit did not converge)");
  const int ticks = 6;
  if (ext == ".svg") {
    std::ofstream out(path);
    if (!out) throw FileError(path, "cannot write plot");
    out << fmt::format("<svg xmlns='http://www.w3.org/2000/svg' width='{}' height='{}' font-family='sans-serif' font-size='12'>\n", f.w, f.h);
    out << "<rect width='100%' height='100%' fill='white'/>\n";
    out << fmt::format("<text x='{}' y='20' font-size='14'>{}</text>\n", f.left, d.title);
    out << fmt::format("<rect x='{}' y='{}' width='{}' height='{}' fill='none' stroke='black'/>\n", f.left, f.top,
                       f.w - f.left - f.right, f.h - f.top - f.bottom);
    for (int i = 0; i <= ticks; ++i) {
      const double t = f.t0 + (f.t1 - f.t0) * i / ticks, z = f.z0 + (f.z1 - f.z0) * i / ticks;
      out << fmt::format("<text x='{:.1f}' y='{}' text-anchor='middle'>{:.1f}</text>\n", f.x(t), f.h - f.bottom + 16, t / fps);
      out << fmt::format("<text x='{}' y='{:.1f}' text-anchor='end'>{:.2f}</text>\n", f.left - 4, f.y(z) + 4, z);
    }
    out << fmt::format("<text x='{}' y='{}' text-anchor='middle'>{}</text>\n", f.w / 2, f.h - 8, xlabel);
    out << fmt::format("<text x='14' y='{}' transform='rotate(-90 14 {})' text-anchor='middle'>projection (mm)</text>\n", f.h / 2, f.h / 2);
    out << "<polyline fill='none' stroke='#1f77b4' stroke-width='1.2' points='";
    for (std::size_t i = 0; i < d.t_frames.size(); ++i) out << fmt::format("{:.1f},{:.1f} ", f.x(d.t_frames[i]), f.y(d.z_mm[i]));
    out << "'/>\n";
    if (!model.empty()) {
      out << "<polyline fill='none' stroke='#d62728' stroke-width='1.5' points='";
      for (const auto& [t, z] : model) out << fmt::format("{:.1f},{:.1f} ", f.x(t), f.y(z));
      out << "'/>\n";
    }
    out << fmt::format("<text x='{}' y='{}' fill='#1f77b4'>trace (PCA projection)</text>\n", f.left, 38);
    out << fmt::format("<text x='{}' y='{}' fill='#d62728'>{}</text>\n", f.left, 55, legend);
    out << "</svg>\n";
    if (!out) throw FileError(path, "write failed");
    return;
  }
  cv::Mat img(f.h, f.w, CV_8UC3, cv::Scalar(255, 255, 255));
  auto P = [&](double t, double z) { return cv::Point(static_cast<int>(std::lround(f.x(t))), static_cast<int>(std::lround(f.y(z)))); };
  cv::rectangle(img, cv::Point(f.left, f.top), cv::Point(f.w - f.right, f.h - f.bottom), cv::Scalar(0, 0, 0));
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  for (int i = 0; i <= ticks; ++i) {
    const double t = f.t0 + (f.t1 - f.t0) * i / ticks, z = f.z0 + (f.z1 - f.z0) * i / ticks;
    cv::putText(img, fmt::format("{:.1f}", t / fps), P(t, f.z0) + cv::Point(-10, 18), font, 0.4, cv::Scalar(0, 0, 0));
    cv::putText(img, fmt::format("{:.2f}", z), cv::Point(8, P(f.t0, z).y + 4), font, 0.4, cv::Scalar(0, 0, 0));
  }
  cv::putText(img, xlabel, cv::Point(f.w / 2 - 80, f.h - 10), font, 0.45, cv::Scalar(0, 0, 0));
  cv::putText(img, d.title, cv::Point(f.left, 22), font, 0.5, cv::Scalar(0, 0, 0));
  std::vector<cv::Point> pts;
  for (std::size_t i = 0; i < d.t_frames.size(); ++i) pts.push_back(P(d.t_frames[i], d.z_mm[i]));
  cv::polylines(img, pts, false, cv::Scalar(180, 119, 31), 1, cv::LINE_AA);
  pts.clear();
  for (const auto& [t, z] : model) pts.push_back(P(t, z));
  if (!pts.empty()) cv::polylines(img, pts, false, cv::Scalar(40, 39, 214), 2, cv::LINE_AA);
  cv::putText(img, "trace (PCA projection)", cv::Point(f.left, 38), font, 0.45, cv::Scalar(180, 119, 31));
  cv::putText(img, legend, cv::Point(f.left, 56), font, 0.45, cv::Scalar(40, 39, 214));
  bool ok = false;
  try {
    ok = io::write_image(path, img);
  } catch (const cv::Exception& e) {
    throw FileError(path, std::string("cannot write plot: ") + e.what());
  }
  if (!ok) throw FileError(path, "cannot write plot");
}

}  // namespace mcscan::motion
