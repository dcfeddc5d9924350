// ROS camera_info YAML through yaml-cpp (these files are not OpenCV FileStorage files).
#include "mcscan/io/ros_camera_info.h"

#include <yaml-cpp/yaml.h>

#include <cmath>
#include <filesystem>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::io {
namespace {

YAML::Node load(const std::string& path) {
  if (!std::filesystem::is_regular_file(path)) throw FileError(path, "calibration file not found");
  try {
    return YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("not valid YAML: ") + e.what());
  }
}

cv::Mat matrix(const YAML::Node& root, const std::string& path, const char* key, int rows, int cols) {
  const YAML::Node n = root[key];
  if (!n || !n.IsMap()) throw FileError(path, std::string("ROS camera_info: missing key '") + key + "' ({rows, cols, data})");
  int r = 0, c = 0;
  std::vector<double> data;
  try {
    r = n["rows"].as<int>(), c = n["cols"].as<int>();
    data = n["data"].as<std::vector<double>>();
  } catch (const YAML::Exception&) {
    throw FileError(path, std::string("ROS camera_info: '") + key + "' needs integer rows, cols and a list of numbers data");
  }
  if ((rows > 0 && r != rows) || (cols > 0 && c != cols) || std::size_t(r) * std::size_t(c) != data.size() || data.empty())
    throw FileError(path, std::string("ROS camera_info: '") + key + "' must be " + (rows > 0 ? std::to_string(rows) : "1") + "x" +
                              (cols > 0 ? std::to_string(cols) : "N") + " with rows*cols numbers (got " + std::to_string(r) +
                              "x" + std::to_string(c) + ", " + std::to_string(data.size()) + " numbers)");
  for (double x : data)
    if (!std::isfinite(x)) throw FileError(path, std::string("ROS camera_info: '") + key + "' has a non-finite value");
  return cv::Mat(r, c, CV_64F, data.data()).clone();
}

void emit_matrix(YAML::Emitter& e, const char* key, const cv::Mat& m) {
  e << YAML::Key << key << YAML::Value << YAML::BeginMap << YAML::Key << "rows" << YAML::Value << m.rows << YAML::Key
    << "cols" << YAML::Value << m.cols << YAML::Key << "data" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (int i = 0; i < m.rows; ++i)
    for (int j = 0; j < m.cols; ++j) e << m.at<double>(i, j);
  e << YAML::EndSeq << YAML::EndMap;
}

}  // namespace

bool is_ros_camera_info(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return false;  // folders, devices: not parsed at all
  try {
    const YAML::Node root = YAML::LoadFile(path);
    return root.IsMap() && root["camera_matrix"] && root["camera_matrix"].IsMap() && root["camera_matrix"]["data"];
  } catch (const std::exception&) {
    return false;  // OpenCV's "%YAML:1.0" files, XML, missing files: not camera_info
  }
}

RosCameraInfo read_ros_camera_info(const std::string& path) {
  const YAML::Node root = load(path);
  RosCameraInfo c;
  c.path = path;
  try {
    c.image_size = cv::Size(root["image_width"].as<int>(), root["image_height"].as<int>());
  } catch (const YAML::Exception&) {
    throw FileError(path, "ROS camera_info: image_width and image_height must be integers");
  }
  if (c.image_size.width <= 0 || c.image_size.height <= 0) throw FileError(path, "ROS camera_info: image size must be positive");
  if (root["camera_name"]) c.camera_name = root["camera_name"].as<std::string>();
  c.distortion_model = root["distortion_model"] ? root["distortion_model"].as<std::string>() : "plumb_bob";
  if (c.distortion_model != "plumb_bob" && c.distortion_model != "rational_polynomial")
    throw FileError(path, "ROS camera_info: distortion_model '" + c.distortion_model +
                              "' is not supported (plumb_bob or rational_polynomial, OpenCV's pinhole model)");
  c.K = matrix(root, path, "camera_matrix", 3, 3);
  c.D = matrix(root, path, "distortion_coefficients", 1, 0);
  c.R = matrix(root, path, "rectification_matrix", 3, 3);
  c.P = matrix(root, path, "projection_matrix", 3, 4);
  return c;
}

StereoCalibration stereo_from_camera_info(const RosCameraInfo& l, const RosCameraInfo& r) {
  const std::string both = l.path + " + " + r.path;
  if (l.image_size != r.image_size) throw FileError(both, "ROS camera_info: left and right image sizes differ");
  const double fx = r.P.at<double>(0, 0), tx_m = r.P.at<double>(0, 3);
  if (std::abs(l.P.at<double>(0, 3)) > 1e-12 && std::abs(tx_m) < 1e-12)
    throw FileError(both, "ROS camera_info: the first file has the projection offset Tx of a right camera; give left then right");
  if (!(tx_m < 0))
    throw FileError(r.path, "ROS camera_info: projection_matrix Tx (row 0, column 3) must be -fx' * baseline < 0 for the "
                            "right camera (got " + std::to_string(tx_m) + ")");
  const double baseline_m = -tx_m / fx;
  if (baseline_m > 1.0)
    throw FileError(r.path, "ROS camera_info: baseline " + std::to_string(baseline_m) +
                            " m is implausible: Tx must be in metres (ROS REP 103), this file looks like millimetres");
  StereoCalibration c;
  c.image_size = l.image_size;
  c.M1 = l.K.clone(), c.D1 = l.D.clone(), c.M2 = r.K.clone(), c.D2 = r.D.clone();
  // p_rect_left = R1 p_left; p_rect_right = p_rect_left + (Tx/fx', 0, 0); p_right = R2^T p_rect_right.
  const cv::Mat t_rect = (cv::Mat_<double>(3, 1) << 1000.0 * tx_m / fx, 0, 0);
  c.R = r.R.t() * l.R;
  c.T = r.R.t() * t_rect;
  c.R1 = l.R.clone(), c.R2 = r.R.clone(), c.P1 = l.P.clone(), c.P2 = r.P.clone();
  c.P2.at<double>(0, 3) = 1000.0 * tx_m;  // mm, as OpenCV's P2 with T in mm
  const double cx1 = c.P1.at<double>(0, 2), cx2 = c.P2.at<double>(0, 2), cy = c.P1.at<double>(1, 2);
  const double tx = c.P2.at<double>(0, 3) / fx;  // -baseline, mm
  c.Q = (cv::Mat_<double>(4, 4) << 1, 0, 0, -cx1, 0, 1, 0, -cy, 0, 0, 0, c.P1.at<double>(0, 0), 0, 0, -1.0 / tx, (cx1 - cx2) / tx);
  try {
    c.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(both, std::string("invalid calibration: ") + e.what());
  }
  return c;
}

void write_ros_camera_info(const std::string& path, const StereoCalibration& c, int camera, const std::string& name) {
  c.validate();
  if (!c.has_rectification()) throw InvalidArgument("calibration", "camera_info needs the rectification (R1 R2 P1 P2)");
  if (camera != 0 && camera != 1) throw InvalidArgument("camera", "0 (left) or 1 (right)");
  cv::Mat P = (camera ? c.P2 : c.P1).clone();
  P.at<double>(0, 3) /= 1000.0;  // mm -> m
  YAML::Emitter e;
  e << YAML::BeginMap;
  e << YAML::Key << "image_width" << YAML::Value << c.image_size.width;
  e << YAML::Key << "image_height" << YAML::Value << c.image_size.height;
  e << YAML::Key << "camera_name" << YAML::Value << name;
  emit_matrix(e, "camera_matrix", camera ? c.M2 : c.M1);
  e << YAML::Key << "distortion_model" << YAML::Value << ((camera ? c.D2 : c.D1).total() > 5 ? "rational_polynomial" : "plumb_bob");
  emit_matrix(e, "distortion_coefficients", camera ? c.D2 : c.D1);
  emit_matrix(e, "rectification_matrix", camera ? c.R2 : c.R1);
  emit_matrix(e, "projection_matrix", P);
  e << YAML::EndMap;
  write_text_atomic(path, std::string(e.c_str()) + "\n");
}

}  // namespace mcscan::io
