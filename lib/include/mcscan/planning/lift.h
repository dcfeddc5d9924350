#pragma once
// Stereo lifting for planning: the 3D point of every pixel of a region of the raw (distorted)
// left image, in the camera frame, from the disparity of the rectified pair (§2.2: "benefiting
// from stereo matching, the corresponding 3D positions of these 2D trajectory points").
#include <opencv2/core.hpp>
#include <string>

#include "mcscan/io/calibration.h"
#include "mcscan/planning/zigzag.h"

namespace mcscan::planning {

/// CV_64FC3 image of the left image's size: p_in_cam (mm) inside `roi`, NaN elsewhere and where
/// the disparity is invalid. Throws InvalidArgument("roi") when the region lies outside the image.
cv::Mat points_in_cam(const io::StereoCalibration& calib, const cv::Mat& left, const cv::Mat& right, const cv::Rect& roi);

/// The plan as JSON (docs/formats.md, "Scan plan"): region, start, spacing, and per waypoint the
/// pixel, line, p_in_cam, normal_in_cam, cam_from_transducer_goal and cam_from_marker_goal
/// (16 numbers, row-major).
std::string to_json(const ScanPlan& plan);

}  // namespace mcscan::planning
