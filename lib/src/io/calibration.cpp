#include "mcscan/io/calibration.h"

#include <cmath>
#include <filesystem>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/persistence.hpp>  // writing
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/ros_camera_info.h"
#include "opencv_storage.h"

namespace mcscan::io {

namespace {

bool all_finite(const cv::Mat& m) { return m.empty() || cv::checkRange(m, true, nullptr, -1e300, 1e300); }

void check_matrix(const cv::Mat& m, const char* name, int rows, int cols) {
  if (m.empty()) throw InvalidArgument(name, "missing");
  if (m.rows != rows || m.cols != cols)
    throw InvalidArgument(name, "must be " + std::to_string(rows) + "x" + std::to_string(cols) + " (got " +
                                    std::to_string(m.rows) + "x" + std::to_string(m.cols) + ")");
  if (m.type() != CV_64F) throw InvalidArgument(name, "must be CV_64F");
  if (!all_finite(m)) throw InvalidArgument(name, "has non-finite values");
}

void check_intrinsics(const cv::Mat& M, const char* name) {
  check_matrix(M, name, 3, 3);
  const double fx = M.at<double>(0, 0), fy = M.at<double>(1, 1);
  if (!(fx > 0) || !(fy > 0)) throw InvalidArgument(name, "focal lengths must be > 0");
  if (M.at<double>(1, 0) != 0 || M.at<double>(2, 0) != 0 || M.at<double>(2, 1) != 0 ||
      std::abs(M.at<double>(2, 2) - 1.0) > 1e-9)
    throw InvalidArgument(name, "must be a camera matrix [fx s cx; 0 fy cy; 0 0 1]");
}

void check_distortion(const cv::Mat& D, const char* name) {
  if (D.empty()) throw InvalidArgument(name, "missing");
  const int n = static_cast<int>(D.total());
  if (D.rows != 1 || !(n == 4 || n == 5 || n == 8 || n == 12 || n == 14))
    throw InvalidArgument(name, "must be 1x4, 1x5, 1x8, 1x12 or 1x14 (got " + std::to_string(D.rows) + "x" +
                                    std::to_string(D.cols) + ")");
  if (D.type() != CV_64F) throw InvalidArgument(name, "must be CV_64F");
  if (!all_finite(D)) throw InvalidArgument(name, "has non-finite values");
}

}  // namespace

void StereoCalibration::validate() const {
  if (image_size.width <= 0 || image_size.height <= 0)
    throw InvalidArgument("image_size", "must be positive (got " + std::to_string(image_size.width) + "x" +
                                            std::to_string(image_size.height) + ")");
  check_intrinsics(M1, "M1");
  check_intrinsics(M2, "M2");
  check_distortion(D1, "D1");
  check_distortion(D2, "D2");
  check_matrix(R, "R", 3, 3);
  {
    cv::Mat should_be_i = R * R.t();
    if (cv::norm(should_be_i, cv::Mat::eye(3, 3, CV_64F), cv::NORM_INF) > 1e-4 || cv::determinant(R) < 0)
      throw InvalidArgument("R", "must be a rotation matrix (orthonormal, det +1)");
  }
  check_matrix(T, "T", 3, 1);
  if (!(baseline_mm() > 1e-9)) throw InvalidArgument("T", "baseline must be > 0");
  if (!R1.empty()) check_matrix(R1, "R1", 3, 3);
  if (!R2.empty()) check_matrix(R2, "R2", 3, 3);
  if (!P1.empty()) check_matrix(P1, "P1", 3, 4);
  if (!P2.empty()) check_matrix(P2, "P2", 3, 4);
  if (!Q.empty()) check_matrix(Q, "Q", 4, 4);
}

double StereoCalibration::baseline_mm() const { return T.empty() ? 0.0 : cv::norm(T); }

bool StereoCalibration::has_rectification() const {
  return !R1.empty() && !R2.empty() && !P1.empty() && !P2.empty() && !Q.empty();
}

void StereoCalibration::compute_rectification(double alpha) {
  cv::stereoRectify(M1, D1, M2, D2, image_size, R, T, R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, alpha);
}

namespace {

using detail::StorageNode;

// One matrix key as CV_64F (distortion becomes a row, T a column, a 3-vector R (Rodrigues) a
// matrix below). Empty when absent.
cv::Mat read_matrix(const StorageNode& file, const std::string& path, const std::string& key) {
  const StorageNode* node = file.find(key);
  if (!node || (node->kind == StorageNode::Kind::Scalar && node->scalar.empty())) return {};
  return detail::storage_matrix(*node, path, key);
}

// The keys of parsed OpenCV FileStorage files (one calibration split over several).
StereoCalibration from_files(const std::vector<StorageNode>& files, const std::vector<std::string>& paths,
                             cv::Size image_size_fallback) {
  const std::string all = [&] {
    std::string s;
    for (const auto& p : paths) s += (s.empty() ? "" : " + ") + p;
    return s;
  }();

  // Looks a key up in the files in order; remembers where it came from for messages.
  auto lookup = [&](const std::string& key, std::string* where) -> cv::Mat {
    for (std::size_t i = 0; i < files.size(); ++i) {
      cv::Mat m = read_matrix(files[i], paths[i], key);
      if (!m.empty()) {
        if (where) *where = paths[i];
        return m;
      }
    }
    return {};
  };
  auto hint = [&]() -> std::string {
    for (const auto& f : files)
      if (f.find("imagelist") || f.find("images"))
        return " (this looks like the image list of OpenCV's stereo_calib sample, not its output: "
               "calibrate first; stereo_calib writes intrinsics.yml (M1 D1 M2 D2) and extrinsics.yml "
               "(R T R1 R2 P1 P2 Q), give both)";
    for (const auto& f : files)
      if (f.find("camera_matrix"))
        return " (this looks like a single-camera calibration (camera_matrix); a stereo calibration needs both eyes)";
    return "";
  };

  StereoCalibration c;
  std::string where;
  const char* required[] = {"M1", "D1", "M2", "D2", "R", "T"};
  for (const char* key : required) {
    cv::Mat m = lookup(key, &where);
    if (m.empty()) throw FileError(all, std::string("missing required key '") + key + "'" + hint());
    const std::string k = key;
    if (k == "D1" || k == "D2") m = m.reshape(1, 1);
    if (k == "T" && m.total() != 3) throw FileError(where, "key 'T' must hold 3 numbers (got " + std::to_string(m.total()) + ")");
    if (k == "T") m = m.reshape(1, 3);
    if (k == "R" && m.total() == 3) {
      cv::Mat rm;
      cv::Rodrigues(m.reshape(1, 3), rm);
      m = rm;
    }
    if (k == "M1") c.M1 = m;
    if (k == "D1") c.D1 = m;
    if (k == "M2") c.M2 = m;
    if (k == "D2") c.D2 = m;
    if (k == "R") c.R = m;
    if (k == "T") c.T = m;
  }
  c.R1 = lookup("R1", nullptr);
  c.R2 = lookup("R2", nullptr);
  c.P1 = lookup("P1", nullptr);
  c.P2 = lookup("P2", nullptr);
  c.Q = lookup("Q", nullptr);

  // Image size: image_size [w, h] or image_width / image_height, else the fallback.
  bool have_size = false;
  for (std::size_t i = 0; i < files.size() && !have_size; ++i) {
    const StorageNode* size = files[i].find("image_size");
    const StorageNode* w = files[i].find("image_width");
    const StorageNode* h = files[i].find("image_height");
    if (size) {
      int v[2] = {0, 0};
      if (size->kind != StorageNode::Kind::Seq || size->items.size() != 2 || !detail::storage_int(size->items[0], v[0]) ||
          !detail::storage_int(size->items[1], v[1]))
        throw FileError(paths[i], "key 'image_size' must be [width, height]");
      c.image_size = cv::Size(v[0], v[1]);
      have_size = true;
    } else if (w || h) {
      if (!w || !h) throw FileError(paths[i], "has only one of 'image_width' / 'image_height'");
      int width = 0, height = 0;
      if (!detail::storage_int(*w, width) || !detail::storage_int(*h, height))
        throw FileError(paths[i], "keys 'image_width' / 'image_height' must be integers");
      c.image_size = cv::Size(width, height);
      have_size = true;
    }
  }
  if (!have_size) {
    if (image_size_fallback.width <= 0 || image_size_fallback.height <= 0)
      throw FileError(all, "missing image size (keys 'image_width'/'image_height' or 'image_size')");
    c.image_size = image_size_fallback;
  }
  try {
    c.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(all, std::string("invalid calibration: ") + e.what());
  }
  return c;
}

}  // namespace

StereoCalibration read_stereo_calibration(const std::vector<std::string>& paths, cv::Size image_size_fallback) {
  if (paths.empty()) throw InvalidArgument("calibration", "no calibration file given");
  // ROS camera_info YAML (left + right), as camera_calibration and the dVRK write them.
  std::size_t ros = 0;
  for (const auto& p : paths) ros += is_ros_camera_info(p);
  if (ros > 0) {
    if (ros != paths.size() || paths.size() != 2)
      throw FileError(paths[0], "ROS camera_info: a stereo calibration needs two camera_info files, left then right (got " +
                                    std::to_string(paths.size()) + " file(s), " + std::to_string(ros) + " camera_info)");
    return stereo_from_camera_info(read_ros_camera_info(paths[0]), read_ros_camera_info(paths[1]));
  }
  std::vector<StorageNode> files;
  for (const auto& p : paths) {
    std::error_code ec;  // error_code forms: a name the file system refuses is "not found", not an exception
    if (!std::filesystem::exists(p, ec)) throw FileError(p, "calibration file not found" + (ec ? " (" + ec.message() + ")" : std::string()));
    if (std::filesystem::is_directory(p, ec))
      throw FileError(p, "is a folder; expected a calibration file (OpenCV YAML/XML, or two ROS camera_info YAML)");
    files.push_back(detail::read_opencv_storage(p));
  }
  return from_files(files, paths, image_size_fallback);
}

StereoCalibration read_stereo_calibration(const std::string& path, cv::Size image_size_fallback) {
  return read_stereo_calibration(std::vector<std::string>{path}, image_size_fallback);
}

void write_stereo_calibration(const std::string& path, const StereoCalibration& calib) {
  calib.validate();
  // Formatted in memory (YAML, XML or JSON as the file is named), then written atomically.
  const std::string ext = std::filesystem::path(path).extension().string();
  cv::FileStorage fs;
  try {
    fs.open(ext == ".xml" || ext == ".json" ? ext : ".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  } catch (const cv::Exception& e) {
    throw FileError(path, "cannot write: " + e.err);
  }
  if (!fs.isOpened()) throw FileError(path, "cannot open for writing");
  fs << "image_width" << calib.image_size.width;
  fs << "image_height" << calib.image_size.height;
  fs << "M1" << calib.M1 << "D1" << calib.D1 << "M2" << calib.M2 << "D2" << calib.D2;
  fs << "R" << calib.R << "T" << calib.T;
  if (!calib.R1.empty()) fs << "R1" << calib.R1;
  if (!calib.R2.empty()) fs << "R2" << calib.R2;
  if (!calib.P1.empty()) fs << "P1" << calib.P1;
  if (!calib.P2.empty()) fs << "P2" << calib.P2;
  if (!calib.Q.empty()) fs << "Q" << calib.Q;
  write_text_atomic(path, fs.releaseAndGetString());
}

}  // namespace mcscan::io
