#pragma once
// The ideal stereo calibration of a rectified pair: no distortion, parallel eyes (R = I), the right
// eye at +baseline along x (T = (-baseline, 0, 0)), principal point at the image centre. The
// Middlebury pairs of opencv-doc are rectified so; the synthetic plane scenes render with it.
#include <opencv2/core.hpp>

#include "mcscan/io/calibration.h"

namespace mcscan::test {

inline io::StereoCalibration ideal_calibration(cv::Size size, double f, double baseline_mm) {
  io::StereoCalibration c;
  c.image_size = size;
  c.M1 = (cv::Mat_<double>(3, 3) << f, 0, size.width / 2.0, 0, f, size.height / 2.0, 0, 0, 1);
  c.M2 = c.M1.clone();
  c.D1 = cv::Mat::zeros(1, 5, CV_64F);
  c.D2 = cv::Mat::zeros(1, 5, CV_64F);
  c.R = cv::Mat::eye(3, 3, CV_64F);
  c.T = (cv::Mat_<double>(3, 1) << -baseline_mm, 0, 0);
  return c;
}

}  // namespace mcscan::test
