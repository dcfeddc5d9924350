#pragma once
// ROS sensor_msgs/CameraInfo calibration files (camera_calibration_parsers YAML: image_width,
// image_height, camera_name, camera_matrix, distortion_model, distortion_coefficients,
// rectification_matrix, projection_matrix; matrices as {rows, cols, data}). A stereo pair is two
// files, left then right; the right projection's Tx = -fx' * baseline is in metres (ROS REP 103).
// docs/formats.md.
#include <opencv2/core.hpp>
#include <string>

#include "mcscan/io/calibration.h"

namespace mcscan::io {

struct RosCameraInfo {
  std::string path, camera_name, distortion_model;
  cv::Size image_size;
  cv::Mat K, D, R, P;  // CV_64F 3x3, 1xN, 3x3, 3x4 (P's Tx in metres, as in the file)
};

/// True when the file is YAML with a camera_matrix {rows, cols, data} map (not an OpenCV file).
bool is_ros_camera_info(const std::string& path);
/// Throws FileError naming the file and the key.
RosCameraInfo read_ros_camera_info(const std::string& path);
/// The stereo pair: M/D from K/D, R = R_right^T R_left, T = R_right^T (Tx / fx', 0, 0) in mm, and
/// the rectification R1 R2 P1 P2 (Tx in mm) Q from the files. Throws FileError naming the files
/// when they are swapped, of different sizes, or the baseline is implausible.
StereoCalibration stereo_from_camera_info(const RosCameraInfo& left, const RosCameraInfo& right);
/// Writes one camera of `calib` (0 left, 1 right) as ROS camera_info YAML (needs rectification).
void write_ros_camera_info(const std::string& path, const StereoCalibration& calib, int camera, const std::string& name);

}  // namespace mcscan::io
