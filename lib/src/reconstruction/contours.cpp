// Contours JSON (docs/reconstruction.md), contour checks and overlays.
#include <spdlog/fmt/fmt.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>

#include "mcscan/io/media.h"
#include "mcscan/core/error.h"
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
      const long long frame = f.at("frame").get<long long>();
      if (frame < 0) throw FileError(path, "frame " + std::to_string(frame) + ": \"frame\" must be >= 0");
      fc.frame = std::size_t(frame);
      fc.found = f.value("found", true);
      fc.message = f.value("message", std::string());
      const std::string where = "frame " + std::to_string(fc.frame);
      for (const auto& p : f.value("points_px", nlohmann::json::array())) {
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
  std::ofstream out(path);
  if (!out) throw FileError(path, "cannot write the contours file");
  out << j.dump(1) << "\n";
  if (!out) throw FileError(path, "write failed");
}

cv::Mat overlay_montage(const std::vector<cv::Mat>& images, const Contours& contours, int max_width_px) {
  if (images.empty()) throw InvalidArgument("images", "no frames to draw");
  const int n = int(images.size());
  const int cols = int(std::ceil(std::sqrt(double(n))));
  const int rows = (n + cols - 1) / cols;
  const int w = images[0].cols, h = images[0].rows;
  const double scale = std::min(1.0, double(max_width_px) / double(cols * w));
  const int tw = std::max(1, int(w * scale)), th = std::max(1, int(h * scale));
  cv::Mat canvas(rows * th, cols * tw, CV_8UC3, cv::Scalar(40, 40, 40));
  for (int i = 0; i < n; ++i) {
    cv::Mat g;
    if (images[std::size_t(i)].depth() != CV_8U) cv::normalize(images[std::size_t(i)], g, 0, 255, cv::NORM_MINMAX, CV_8U);
    else g = images[std::size_t(i)];
    cv::Mat bgr;
    if (g.channels() == 1) cv::cvtColor(g, bgr, cv::COLOR_GRAY2BGR);
    else bgr = g.clone();
    const FrameContour* fc = nullptr;
    for (const auto& f : contours.frames)
      if (f.frame == std::size_t(i)) fc = &f;
    if (fc && fc->found && !fc->points_px.empty()) {
      std::vector<cv::Point> poly;
      for (const auto& p : fc->points_px) poly.emplace_back(int(std::lround(p.x())), int(std::lround(p.y())));
      cv::polylines(bgr, std::vector<std::vector<cv::Point>>{poly}, true, cv::Scalar(0, 255, 0), std::max(1, int(2 / scale)));
    }
    cv::Mat tile;
    cv::resize(bgr, tile, cv::Size(tw, th), 0, 0, cv::INTER_AREA);
    const std::string label = "frame " + std::to_string(i) + (fc && fc->found ? "" : ": not found");
    cv::putText(tile, label, cv::Point(6, 18), cv::FONT_HERSHEY_SIMPLEX, 0.5,
                fc && fc->found ? cv::Scalar(0, 255, 0) : cv::Scalar(0, 0, 255), 1);
    tile.copyTo(canvas(cv::Rect((i % cols) * tw, (i / cols) * th, tw, th)));
  }
  return canvas;
}

void write_overlay(const std::string& path, const std::vector<cv::Mat>& images, const Contours& contours) {
  const cv::Mat m = overlay_montage(images, contours);
  bool ok = false;
  try {
    ok = io::write_image(path, m);
  } catch (const cv::Exception& e) {
    throw FileError(path, std::string("cannot write the overlay: ") + e.what());
  }
  if (!ok) throw FileError(path, "cannot write the overlay (use .png or .jpg)");
}

}  // namespace mcscan::reconstruction
