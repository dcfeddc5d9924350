#include "mcscan/planning/lift.h"

#include <cmath>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/stereo/disparity.h"
#include "mcscan/stereo/rectifier.h"

namespace mcscan::planning {

cv::Mat points_in_cam(const io::StereoCalibration& calib, const cv::Mat& left, const cv::Mat& right, const cv::Rect& roi_in) {
  const cv::Rect image(0, 0, left.cols, left.rows);
  const cv::Rect roi = roi_in & image;
  if (roi.area() <= 0)
    throw InvalidArgument("roi", "region " + std::to_string(roi_in.x) + "," + std::to_string(roi_in.y) + "," +
                                     std::to_string(roi_in.width) + "," + std::to_string(roi_in.height) +
                                     " lies outside the " + std::to_string(left.cols) + "x" + std::to_string(left.rows) + " image");
  const stereo::StereoRectifier rect(calib);
  stereo::BandDisparity bd(rect);
  const cv::Rect rroi = rect.rectified_rect_of_raw(roi) & cv::Rect(0, 0, rect.size().width, rect.size().height);
  cv::Rect got;
  const cv::Mat disp = bd.compute(left, right, rroi, &got);
  cv::Mat pts(left.size(), CV_64FC3, cv::Scalar::all(std::nan("")));
  std::vector<cv::Point2f> raw;
  raw.reserve(static_cast<std::size_t>(roi.area()));
  for (int v = roi.y; v < roi.y + roi.height; ++v)
    for (int u = roi.x; u < roi.x + roi.width; ++u) raw.emplace_back(static_cast<float>(u), static_cast<float>(v));
  const std::vector<cv::Point2f> rp = rect.rectify_left_points(raw);
  for (std::size_t i = 0; i < raw.size(); ++i) {
    const float d = stereo::sample_disparity(disp, rp[i].x - static_cast<float>(got.x), rp[i].y - static_cast<float>(got.y));
    if (!std::isfinite(d) || d <= 0) continue;
    const Eigen::Vector3d p = rect.point_cam(rp[i].x, rp[i].y, d);
    pts.at<cv::Vec3d>(static_cast<int>(raw[i].y), static_cast<int>(raw[i].x)) = cv::Vec3d(p.x(), p.y(), p.z());
  }
  return pts;
}

std::string to_json(const ScanPlan& plan) {
  auto rows = [](const Eigen::Isometry3d& t) {
    const Eigen::Matrix4d r = t.matrix().transpose();  // row-major
    return std::vector<double>(r.data(), r.data() + 16);
  };
  nlohmann::ordered_json j;
  j["ok"] = plan.ok;
  j["message"] = plan.message;
  for (const auto& p : plan.region) j["region"].push_back({p.x, p.y});
  j["start"] = {plan.start.x, plan.start.y};
  j["line_spacing_mm"] = plan.line_spacing_mm;
  j["lines"] = plan.lines;
  j["path_length_mm"] = plan.path_length_mm;
  j["waypoints"] = nlohmann::ordered_json::array();
  for (const auto& w : plan.waypoints)
    j["waypoints"].push_back({{"pixel", {w.pixel.x, w.pixel.y}},
                              {"line", w.line},
                              {"p_in_cam", {w.p_in_cam.x(), w.p_in_cam.y(), w.p_in_cam.z()}},
                              {"normal_in_cam", {w.normal_in_cam.x(), w.normal_in_cam.y(), w.normal_in_cam.z()}},
                              {"cam_from_transducer_goal", rows(w.cam_from_transducer_goal)},
                              {"cam_from_marker_goal", rows(w.cam_from_marker_goal)}});
  return j.dump(2);
}

}  // namespace mcscan::planning
