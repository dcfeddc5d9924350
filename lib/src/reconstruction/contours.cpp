// Contours JSON (docs/reconstruction.md), contour checks and overlays.
#include <spdlog/fmt/fmt.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/loft.h"
#include "mcscan/reconstruction/segmentation.h"

namespace mcscan::reconstruction {

std::size_t Contours::found_count() const {
  std::size_t n = 0;
  for (const auto& f : frames) n += f.found;
  return n;
}

void validate_contour_px(const std::vector<Eigen::Vector2d>& points, const std::string& what) {
  Contour3d c;
  c.reserve(points.size());
  for (const auto& p : points) c.emplace_back(p.x(), p.y(), 0.0);
  validate_contour(c, what);
}

Contours read_contours_json(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw FileError(path, "cannot open the contours file");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const std::exception& e) {
    throw FileError(path, std::string("not valid JSON: ") + e.what());
  }
  Contours c;
  try {
    if (j.value("format", std::string()) != "mcscan-contours")
      throw FileError(path, "\"format\" must be \"mcscan-contours\"");
    if (j.value("version", 0) != 1) throw FileError(path, "\"version\" must be 1");
    c.method = j.value("method", std::string("manual"));
    c.sequence = j.value("sequence", std::string());
    if (j.contains("image_size")) {
      c.width = j.at("image_size").at(0).get<int>();
      c.height = j.at("image_size").at(1).get<int>();
    }
    if (!j.contains("frames") || !j["frames"].is_array()) throw FileError(path, "\"frames\" must be an array");
    for (const auto& f : j["frames"]) {
      FrameContour fc;
      if (!f.is_object() || !f.contains("frame") || !f["frame"].is_number_integer())
        throw FileError(path, "frames[" + std::to_string(c.frames.size()) + "]: \"frame\" must be an integer (got " +
                                  (f.is_object() && f.contains("frame") ? f["frame"].dump() : std::string("none")) + ")");
      const long long frame = f.at("frame").get<long long>();
      if (frame < 0) throw FileError(path, "frame " + std::to_string(frame) + ": \"frame\" must be >= 0");
      fc.frame = std::size_t(frame);
      fc.found = f.value("found", true);
      fc.message = f.value("message", std::string());
      const std::string where = "frame " + std::to_string(fc.frame);
      const nlohmann::json pts = f.value("points_px", nlohmann::json::array());
      if (!pts.is_array()) throw FileError(path, where + ": \"points_px\" must be an array of [u, v]");
      // The self-intersection check is quadratic in the points: bounded (core/limits.h).
      try {
        check_limit(limits::contour_points, static_cast<long double>(pts.size()), where + " points_px");
      } catch (const InvalidArgument& e) {
        throw FileError(path, e.what());
      }
      for (const auto& p : pts) {
        if (!p.is_array() || p.size() != 2 || !p[0].is_number() || !p[1].is_number())
          throw FileError(path, where + ": each point must be [u, v] in pixels");
        fc.points_px.emplace_back(p[0].get<double>(), p[1].get<double>());
      }
      if (fc.found) {
        try {
          validate_contour_px(fc.points_px, where);
        } catch (const InvalidArgument& e) {
          throw FileError(path, e.what());
        }
        for (const auto& p : fc.points_px)
          if (c.width > 0 && (p.x() < -0.5 || p.y() < -0.5 || p.x() > c.width - 0.5 || p.y() > c.height - 0.5))
            throw FileError(path, fmt::format("{}: point ({}, {}) is outside the {}x{} image", where, p.x(), p.y(),
                                              c.width, c.height));
      }
      for (const auto& other : c.frames)
        if (other.frame == fc.frame) throw FileError(path, where + " appears twice");
      c.frames.push_back(std::move(fc));
    }
  } catch (const nlohmann::json::exception& e) {
    throw FileError(path, std::string("malformed contours: ") + e.what());
  }
  return c;
}

void write_contours_json(const std::string& path, const Contours& c) {
  nlohmann::json j;
  j["format"] = "mcscan-contours";
  j["version"] = 1;
  j["method"] = c.method;
  j["sequence"] = c.sequence;
  j["image_size"] = {c.width, c.height};
  j["frames"] = nlohmann::json::array();
  for (const auto& f : c.frames) {
    nlohmann::json pts = nlohmann::json::array();
    for (const auto& p : f.points_px) pts.push_back({p.x(), p.y()});
    j["frames"].push_back({{"frame", f.frame}, {"found", f.found}, {"message", f.message}, {"points_px", pts}});
  }
  io::write_text_atomic(path, j.dump(1) + "\n");
}

namespace {

/// The frames a mosaic shows: all when few, else evenly spaced over the found span (with a 10 %
/// margin on both sides), or over the whole sweep when nothing was found.
std::vector<int> mosaic_frames(int n, const Contours& contours, int max_tiles) {
  std::vector<int> all;
  if (n <= max_tiles) {
    for (int i = 0; i < n; ++i) all.push_back(i);
    return all;
  }
  int a = n, b = -1;
  for (const auto& f : contours.frames)
    if (f.found && int(f.frame) < n) a = std::min(a, int(f.frame)), b = std::max(b, int(f.frame));
  if (b < a) a = 0, b = n - 1;
  const int margin = std::max(1, (b - a) / 10);
  a = std::max(0, a - margin), b = std::min(n - 1, b + margin);
  for (int k = 0; k < max_tiles; ++k) {
    const int i = a + int(std::lround(double(k) * (b - a) / double(max_tiles - 1)));
    if (all.empty() || all.back() != i) all.push_back(i);
  }
  return all;
}

}  // namespace

cv::Mat overlay_montage(const std::vector<cv::Mat>& images, const Contours& contours, int max_width_px, double mm_per_px,
                        int max_tiles) {
  if (images.empty()) throw InvalidArgument("images", "no frames to draw");
  const int n = int(images.size());
  const std::vector<int> shown = mosaic_frames(n, contours, std::max(1, max_tiles));
  const int k = int(shown.size());
  const int cols = std::min(6, int(std::ceil(std::sqrt(double(k)))));
  const int rows = (k + cols - 1) / cols;
  const int w = images[0].cols, h = images[0].rows;
  const double scale = std::min(2.0, double(max_width_px) / double(cols * w));
  const int tw = std::max(1, int(w * scale)), th = std::max(1, int(h * scale));
  constexpr int kCaption = 22, kHeader = 30, kGap = 4;
  const int cell_h = th + kCaption + kGap;
  cv::Mat canvas(kHeader + rows * cell_h, cols * (tw + kGap), CV_8UC3, cv::Scalar(255, 255, 255));
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  std::size_t found = 0;
  for (const auto& f : contours.frames) found += f.found ? 1 : 0;
  std::string header = std::to_string(found) + " of " + std::to_string(n) + " frames segmented (" + contours.method + ")";
  if (k < n) header += "; showing " + std::to_string(k) + " frames, " + std::to_string(shown.front()) + " to " +
                       std::to_string(shown.back());
  cv::putText(canvas, header, {6, 20}, font, 0.55, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  double bar_mm = 0;
  if (mm_per_px > 0) {
    // A 1-2-5 length near a fifth of the frame width.
    const double target = 0.2 * w * mm_per_px, mag = std::pow(10.0, std::floor(std::log10(target)));
    bar_mm = mag;
    for (double m : {2.0, 5.0})
      if (m * mag <= target) bar_mm = m * mag;
  }
  for (int t = 0; t < k; ++t) {
    const int i = shown[std::size_t(t)];
    cv::Mat g;
    if (images[std::size_t(i)].depth() != CV_8U) cv::normalize(images[std::size_t(i)], g, 0, 255, cv::NORM_MINMAX, CV_8U);
    else g = images[std::size_t(i)];
    cv::Mat bgr;
    if (g.channels() == 1) cv::cvtColor(g, bgr, cv::COLOR_GRAY2BGR);
    else bgr = g.clone();
    cv::Mat tile;
    cv::resize(bgr, tile, cv::Size(tw, th), 0, 0, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    const FrameContour* fc = nullptr;
    for (const auto& f : contours.frames)
      if (f.frame == std::size_t(i)) fc = &f;
    const bool ok = fc && fc->found && fc->points_px.size() >= 3;
    double area_px = 0;
    if (ok) {
      std::vector<cv::Point> poly;
      std::vector<cv::Point2f> pf;
      for (const auto& p : fc->points_px) {
        poly.emplace_back(int(std::lround(p.x() * scale)), int(std::lround(p.y() * scale)));
        pf.emplace_back(float(p.x()), float(p.y()));
      }
      area_px = std::abs(cv::contourArea(pf));
      cv::polylines(tile, std::vector<std::vector<cv::Point>>{poly}, true, cv::Scalar(0, 220, 0), tw >= 300 ? 2 : 1, cv::LINE_AA);
    }
    if (bar_mm > 0) {
      const int len = int(std::lround(bar_mm / mm_per_px * scale)), x1 = tw - 8, y = th - 10;
      cv::line(tile, {x1 - len, y}, {x1, y}, cv::Scalar(255, 255, 255), 3);
      cv::putText(tile, fmt::format("{:g} mm", bar_mm), {x1 - len, y - 6}, font, 0.4, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    }
    const int x = t % cols * (tw + kGap), y = kHeader + t / cols * cell_h;
    tile.copyTo(canvas(cv::Rect(x, y, tw, th)));
    std::string cap = "frame " + std::to_string(i) + ": ";
    if (ok) cap += mm_per_px > 0 ? fmt::format("{:.1f} mm2", area_px * mm_per_px * mm_per_px) : fmt::format("{:.0f} px", area_px);
    else cap += "not found" + (fc && !fc->message.empty() ? " - " + fc->message : std::string());
    int base = 0;
    while (cap.size() > 8 && cv::getTextSize(cap, font, 0.42, 1, &base).width > tw - 4) cap = cap.substr(0, cap.size() - 4) + "...";
    cv::putText(canvas, cap, {x + 2, y + th + 16}, font, 0.42, ok ? cv::Scalar(0, 130, 0) : cv::Scalar(0, 0, 200), 1, cv::LINE_AA);
  }
  return canvas;
}

void write_overlay(const std::string& path, const std::vector<cv::Mat>& images, const Contours& contours, double mm_per_px) {
  const cv::Mat m = overlay_montage(images, contours, 2400, mm_per_px);
  io::write_image_atomic(path, m);  // FileError names an unknown extension (use .png or .jpg)
}

}  // namespace mcscan::reconstruction
