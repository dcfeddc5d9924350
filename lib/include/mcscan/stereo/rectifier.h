#pragma once
// Stereo rectification of a calibrated pair (§2.1: 3D surface points from matched left/right
// projections). The undistort+rectify maps are computed once; images are remapped only over the
// region a caller needs (the region of interest of the motion estimation), not the full frame.
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

#include "mcscan/io/calibration.h"

namespace mcscan::stereo {

class StereoRectifier {
 public:
  /// cv::stereoRectify (CALIB_ZERO_DISPARITY, alpha as given: 0 keeps only valid pixels) and
  /// the maps of both eyes. Throws InvalidArgument (from calib.validate()) on a bad calibration.
  explicit StereoRectifier(const io::StereoCalibration& calib, double alpha = 0.0);

  cv::Size size() const { return size_; }
  /// The rectified pixels of `region` (rectified image coordinates; clipped to the image, the
  /// clipped rect is returned) from the raw left/right image (any depth/channels as captured).
  cv::Rect rectify_left(const cv::Mat& left, const cv::Rect& region, cv::Mat& out) const;
  cv::Rect rectify_right(const cv::Mat& right, const cv::Rect& region, cv::Mat& out) const;

  /// The raw right-image pixels that rectify_right(right, region, out) reads (the bounding
  /// rect of the remap's source pixels and their bilinear neighbours, clipped to the image;
  /// empty when none): outside it the raw image can be anything.
  cv::Rect raw_right_rect_read(const cv::Rect& region) const;
  /// The same for rectify_left(left, region, out): the raw left pixels it reads.
  cv::Rect raw_left_rect_read(const cv::Rect& region) const;
  /// 3D point in the (unrectified) left camera frame C, mm, from a rectified left pixel and its
  /// disparity (px, > 0): Z = f B / d in the rectified frame, rotated back by R1^T.
  Eigen::Vector3d point_cam(double x_rect, double y_rect, double disparity_px) const;
  /// Pixels of the raw left image to rectified left coordinates.
  std::vector<cv::Point2f> rectify_left_points(const std::vector<cv::Point2f>& raw_px) const;
  /// Rectified left pixels back to raw left image coordinates (distorted, as captured).
  std::vector<cv::Point2f> raw_left_points(const std::vector<cv::Point2f>& rect_px) const;
  /// Bounding rect (rectified coordinates) of a rect given in raw left image coordinates.
  cv::Rect rectified_rect_of_raw(const cv::Rect& raw) const;
  /// Bounding rect (raw left coordinates) of a rect given in rectified coordinates.
  cv::Rect raw_rect_of_rectified(const cv::Rect& rect) const;

  double focal_px() const { return f_; }
  double baseline_mm() const { return baseline_; }
  double cx() const { return cx_; }
  double cy() const { return cy_; }
  const cv::Mat& R1() const { return R1_; }
  const cv::Mat& P1() const { return P1_; }
  const cv::Mat& P2() const { return P2_; }
  const cv::Mat& Q() const { return Q_; }
  /// Rectified rect in which both rectified images hold valid pixels (from stereoRectify).
  cv::Rect valid_rect() const { return valid_; }

 private:
  cv::Rect remap_region(const cv::Mat& src, const cv::Mat& m1, const cv::Mat& m2, const cv::Rect& region,
                        cv::Mat& out) const;
  cv::Rect raw_rect_read(const cv::Mat& m1, const cv::Rect& region) const;
  io::StereoCalibration calib_;
  cv::Size size_;
  cv::Mat R1_, R2_, P1_, P2_, Q_;
  cv::Mat map1l_, map2l_, map1r_, map2r_;  // CV_16SC2 + CV_16UC1 (fixed point, fast remap)
  Eigen::Matrix3d cam_from_rect_ = Eigen::Matrix3d::Identity();
  double f_ = 0, cx_ = 0, cy_ = 0, baseline_ = 0;
  cv::Rect valid_;
};

}  // namespace mcscan::stereo
