#include "mcscan/stereo/rectifier.h"

#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

namespace mcscan::stereo {

StereoRectifier::StereoRectifier(const io::StereoCalibration& calib, double alpha) : calib_(calib) {
  calib.validate();
  size_ = calib.image_size;
  const bool have = !calib.R1.empty() && !calib.R2.empty() && !calib.P1.empty() && !calib.P2.empty() && !calib.Q.empty();
  cv::Rect roi1, roi2;
  if (have && alpha == 0.0) {  // use the producer's rectification (stereoRectify, zero disparity, alpha 0)
    calib.R1.convertTo(R1_, CV_64F);
    calib.R2.convertTo(R2_, CV_64F);
    calib.P1.convertTo(P1_, CV_64F);
    calib.P2.convertTo(P2_, CV_64F);
    calib.Q.convertTo(Q_, CV_64F);
    cv::Mat r1, r2, p1, p2, q;
    cv::stereoRectify(calib.M1, calib.D1, calib.M2, calib.D2, size_, calib.R, calib.T, r1, r2, p1, p2, q,
                      cv::CALIB_ZERO_DISPARITY, alpha, size_, &roi1, &roi2);
  } else {
    cv::stereoRectify(calib.M1, calib.D1, calib.M2, calib.D2, size_, calib.R, calib.T, R1_, R2_, P1_, P2_, Q_,
                      cv::CALIB_ZERO_DISPARITY, alpha, size_, &roi1, &roi2);
  }
  valid_ = roi1 & roi2;
  if (valid_.area() == 0) valid_ = cv::Rect(cv::Point(0, 0), size_);
  cv::initUndistortRectifyMap(calib.M1, calib.D1, R1_, P1_, size_, CV_16SC2, map1l_, map2l_);
  cv::initUndistortRectifyMap(calib.M2, calib.D2, R2_, P2_, size_, CV_16SC2, map1r_, map2r_);
  f_ = P1_.at<double>(0, 0);
  cx_ = P1_.at<double>(0, 2);
  cy_ = P1_.at<double>(1, 2);
  baseline_ = std::abs(P2_.at<double>(0, 3)) / P2_.at<double>(0, 0);
  if (!(f_ > 0) || !(baseline_ > 0) || !std::isfinite(baseline_))
    throw InvalidArgument("calibration", "rectification gives no positive focal length / baseline");
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) cam_from_rect_(r, c) = R1_.at<double>(c, r);  // R1^T
}

cv::Rect StereoRectifier::remap_region(const cv::Mat& src, const cv::Mat& m1, const cv::Mat& m2,
                                       const cv::Rect& region, cv::Mat& out) const {
  if (src.size() != size_)
    throw InvalidArgument("image", "size " + std::to_string(src.cols) + "x" + std::to_string(src.rows) +
                                       " differs from the calibration's " + std::to_string(size_.width) + "x" +
                                       std::to_string(size_.height));
  const cv::Rect r = region & cv::Rect(cv::Point(0, 0), size_);
  if (r.area() == 0) {
    out.release();
    return r;
  }
  cv::remap(src, out, m1(r), m2(r), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  return r;
}

cv::Rect StereoRectifier::rectify_left(const cv::Mat& left, const cv::Rect& region, cv::Mat& out) const {
  return remap_region(left, map1l_, map2l_, region, out);
}
cv::Rect StereoRectifier::rectify_right(const cv::Mat& right, const cv::Rect& region, cv::Mat& out) const {
  return remap_region(right, map1r_, map2r_, region, out);
}

cv::Rect StereoRectifier::raw_right_rect_read(const cv::Rect& region) const { return raw_rect_read(map1r_, region); }
cv::Rect StereoRectifier::raw_left_rect_read(const cv::Rect& region) const { return raw_rect_read(map1l_, region); }

cv::Rect StereoRectifier::raw_rect_read(const cv::Mat& m1, const cv::Rect& region) const {
  const cv::Rect r = region & cv::Rect(cv::Point(0, 0), size_);
  int x0 = std::numeric_limits<int>::max(), y0 = x0, x1 = std::numeric_limits<int>::min(), y1 = x1;
  for (int y = r.y; y < r.br().y; ++y) {
    const cv::Vec2s* m = m1.ptr<cv::Vec2s>(y);  // integer source pixel (x, y) of each target
    for (int x = r.x; x < r.br().x; ++x) {
      x0 = std::min<int>(x0, m[x][0]);
      x1 = std::max<int>(x1, m[x][0]);
      y0 = std::min<int>(y0, m[x][1]);
      y1 = std::max<int>(y1, m[x][1]);
    }
  }
  if (x0 > x1) return {};
  // INTER_LINEAR also reads the pixel right of and below each source pixel.
  return cv::Rect(cv::Point(x0, y0), cv::Point(x1 + 2, y1 + 2)) & cv::Rect(cv::Point(0, 0), size_);
}

Eigen::Vector3d StereoRectifier::point_cam(double x, double y, double d) const {
  const double Z = f_ * baseline_ / d;
  const Eigen::Vector3d p_rect((x - cx_) * Z / f_, (y - cy_) * Z / f_, Z);
  return cam_from_rect_ * p_rect;
}

std::vector<cv::Point2f> StereoRectifier::rectify_left_points(const std::vector<cv::Point2f>& raw) const {
  std::vector<cv::Point2f> out;
  if (raw.empty()) return out;
  cv::undistortPoints(raw, out, calib_.M1, calib_.D1, R1_, P1_);
  return out;
}

std::vector<cv::Point2f> StereoRectifier::raw_left_points(const std::vector<cv::Point2f>& rect) const {
  std::vector<cv::Point2f> out;
  if (rect.empty()) return out;
  std::vector<cv::Point3d> rays;
  for (const auto& p : rect) {
    const Eigen::Vector3d r = cam_from_rect_ * Eigen::Vector3d((p.x - cx_) / f_, (p.y - cy_) / f_, 1.0);
    rays.emplace_back(r.x(), r.y(), r.z());
  }
  std::vector<cv::Point2d> proj;
  cv::projectPoints(rays, cv::Vec3d::zeros(), cv::Vec3d::zeros(), calib_.M1, calib_.D1, proj);
  for (const auto& q : proj) out.emplace_back(static_cast<float>(q.x), static_cast<float>(q.y));
  return out;
}

namespace {
std::vector<cv::Point2f> border_points(const cv::Rect& r, int per_side = 12) {
  std::vector<cv::Point2f> pts;
  for (int i = 0; i <= per_side; ++i) {
    const float a = static_cast<float>(i) / per_side;
    const float x = r.x + a * r.width, y = r.y + a * r.height;
    pts.emplace_back(x, float(r.y));
    pts.emplace_back(x, float(r.y + r.height));
    pts.emplace_back(float(r.x), y);
    pts.emplace_back(float(r.x + r.width), y);
  }
  return pts;
}
cv::Rect bbox(const std::vector<cv::Point2f>& p) {
  float x0 = 1e9f, y0 = 1e9f, x1 = -1e9f, y1 = -1e9f;
  for (const auto& q : p) {
    x0 = std::min(x0, q.x); y0 = std::min(y0, q.y); x1 = std::max(x1, q.x); y1 = std::max(y1, q.y);
  }
  const int ix = static_cast<int>(std::floor(x0)), iy = static_cast<int>(std::floor(y0));
  return {ix, iy, static_cast<int>(std::ceil(x1)) - ix, static_cast<int>(std::ceil(y1)) - iy};
}
}  // namespace

cv::Rect StereoRectifier::rectified_rect_of_raw(const cv::Rect& raw) const {
  return bbox(rectify_left_points(border_points(raw)));
}
cv::Rect StereoRectifier::raw_rect_of_rectified(const cv::Rect& rect) const {
  return bbox(raw_left_points(border_points(rect)));
}

}  // namespace mcscan::stereo
