// io: ROS camera_info YAML (left + right) accepted as a stereo calibration.
#include <filesystem>
#include <fstream>
#include <opencv2/calib3d.hpp>

#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/ros_camera_info.h"
#include "mcscan_test.h"

namespace mcscan::io {
namespace {

using ::testing::HasSubstr;

StereoCalibration endoscope() {
  StereoCalibration c;
  c.image_size = cv::Size(640, 480);
  c.M1 = (cv::Mat_<double>(3, 3) << 820, 0, 318, 0, 818, 242, 0, 0, 1);
  c.M2 = (cv::Mat_<double>(3, 3) << 815, 0, 325, 0, 816, 238, 0, 0, 1);
  c.D1 = (cv::Mat_<double>(1, 5) << -0.21, 0.08, 0.001, -0.0005, 0);
  c.D2 = (cv::Mat_<double>(1, 5) << -0.19, 0.05, -0.001, 0.0004, 0);
  cv::Rodrigues(cv::Mat((cv::Mat_<double>(3, 1) << 0.01, -0.02, 0.005)), c.R);
  c.T = (cv::Mat_<double>(3, 1) << -5.2, 0.08, 0.11);  // mm: a dVRK-like 5 mm baseline
  c.compute_rectification(0.0);
  return c;
}

double max_abs_diff(const cv::Mat& a, const cv::Mat& b) { return cv::norm(a, b, cv::NORM_INF); }

TEST(RosCameraInfo, StereoPairRoundTripsThroughOpenCvRectification) {
  test::TempDir dir;
  const StereoCalibration c = endoscope();
  write_ros_camera_info((dir / "left.yaml").string(), c, 0, "davinci/left");
  write_ros_camera_info((dir / "right.yaml").string(), c, 1, "davinci/right");
  EXPECT_TRUE(is_ros_camera_info((dir / "left.yaml").string()));
  const StereoCalibration r = read_stereo_calibration(std::vector<std::string>{(dir / "left.yaml").string(), (dir / "right.yaml").string()});
  EXPECT_EQ(r.image_size, c.image_size);
  EXPECT_LT(max_abs_diff(r.M1, c.M1), 1e-9);
  EXPECT_LT(max_abs_diff(r.D2, c.D2), 1e-12);
  EXPECT_LT(max_abs_diff(r.R, c.R), 1e-9);  // R = R2^T R1 recovers OpenCV's R
  EXPECT_LT(max_abs_diff(r.T, c.T), 1e-6);  // mm, from Tx in metres
  EXPECT_NEAR(r.baseline_mm(), c.baseline_mm(), 1e-6);
  ASSERT_TRUE(r.has_rectification());
  EXPECT_LT(max_abs_diff(r.Q, c.Q), 1e-9 * cv::norm(c.Q, cv::NORM_INF));
  // The file itself says metres: right Tx = -fx' * 0.0052.
  const RosCameraInfo right = read_ros_camera_info((dir / "right.yaml").string());
  EXPECT_NEAR(right.P.at<double>(0, 3) / right.P.at<double>(0, 0), -c.baseline_mm() / 1000.0, 1e-6);
  EXPECT_EQ(right.camera_name, "davinci/right");
}

TEST(RosCameraInfo, HandWrittenFileAsCameraCalibrationWritesIt) {
  test::TempDir dir;
  const std::string common =
      "image_width: 640\nimage_height: 480\n"
      "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n"
      "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
      "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [800, 0, 320, 0, 800, 240, 0, 0, 1]\n";
  std::ofstream(dir / "l.yaml") << "camera_name: left\ndistortion_model: plumb_bob\n" << common
                                << "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [800, 0, 320, 0, 0, 800, 240, 0, 0, 0, 1, 0]\n";
  std::ofstream(dir / "r.yaml") << "camera_name: right\ndistortion_model: plumb_bob\n" << common
                                << "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [800, 0, 320, -4.0, 0, 800, 240, 0, 0, 0, 1, 0]\n";
  const auto c = read_stereo_calibration(std::vector<std::string>{(dir / "l.yaml").string(), (dir / "r.yaml").string()});
  EXPECT_NEAR(c.baseline_mm(), 5.0, 1e-12);  // 4.0 / 800 m
  EXPECT_NEAR(c.T.at<double>(0), -5.0, 1e-12);
  EXPECT_TRUE(cv::norm(c.R, cv::Mat::eye(3, 3, CV_64F), cv::NORM_INF) < 1e-15);

  auto expect_error = [&](const std::vector<std::string>& files, const std::string& part) {
    try {
      read_stereo_calibration(files);
      ADD_FAILURE() << "expected FileError for " << part;
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), HasSubstr(part));
    }
  };
  expect_error({(dir / "r.yaml").string(), (dir / "l.yaml").string()}, "left then right");
  expect_error({(dir / "l.yaml").string()}, "needs two camera_info files");
  std::ofstream(dir / "mm.yaml") << "camera_name: right\n" << common
                                 << "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [800, 0, 320, -4000, 0, 800, 240, 0, 0, 0, 1, 0]\n";
  expect_error({(dir / "l.yaml").string(), (dir / "mm.yaml").string()}, "REP 103");
  std::ofstream(dir / "fish.yaml") << "camera_name: right\ndistortion_model: equidistant\n" << common
                                   << "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [800, 0, 320, -4.0, 0, 800, 240, 0, 0, 0, 1, 0]\n";
  expect_error({(dir / "l.yaml").string(), (dir / "fish.yaml").string()}, "equidistant");
  std::ofstream(dir / "short.yaml") << "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 2]\n";
  expect_error({(dir / "l.yaml").string(), (dir / "short.yaml").string()}, "camera_matrix");
}

TEST(RosCameraInfo, AFolderGivenAsACalibrationIsRefusedAsAFolderWithoutParsingIt) {
  test::TempDir dir;
  std::filesystem::create_directory(dir / "calib");
  EXPECT_FALSE(is_ros_camera_info((dir / "calib").string()));
  try {
    read_stereo_calibration(std::vector<std::string>{(dir / "calib").string()});
    ADD_FAILURE() << "expected FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("calib"));
    EXPECT_THAT(e.what(), HasSubstr("is a folder"));
  }
}

}  // namespace
}  // namespace mcscan::io
