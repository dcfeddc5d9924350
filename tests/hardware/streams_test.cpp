// The stereo and ultrasound back-ends: ROS topics and OpenIGTLink against `mcscan serve sim-dvrk`,
// replay of a recording written here.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>

#include "mcscan/io/recording_writer.h"
#include "mcscan/live/session_clock.h"
#include "mcscan/sim/stereo_renderer.h"
#include "middleware.h"

namespace mcscan::test {
namespace {

TEST(RosStereo, DeliversSynchronisedPairsWithTheCalibrationFromCameraInfo) {
  MCSCAN_REQUIRE_BACKEND("ros");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  live::RosCameraOptions o;
  o.connect_timeout_s = 10.0;
  auto cam = live::make_ros_stereo(o);
  // The served world's endoscope (seed 1), through camera_info and back: K, distortion, baseline.
  sim::EndoscopeOptions eo;
  eo.seed = 1;
  const io::StereoCalibration truth = sim::make_endoscope_calibration(eo);
  const io::StereoCalibration& c = cam->calibration();
  EXPECT_EQ(c.image_size, truth.image_size);
  EXPECT_LT(cv::norm(c.M1, truth.M1, cv::NORM_INF), 1e-9);
  EXPECT_LT(cv::norm(c.M2, truth.M2, cv::NORM_INF), 1e-9);
  EXPECT_NEAR(c.baseline_mm(), truth.baseline_mm(), 1e-6);
  EXPECT_LT(cv::norm(c.T, truth.T, cv::NORM_INF), 1e-6);
  EXPECT_LT(cv::norm(c.R, truth.R, cv::NORM_INF), 1e-9);

  std::vector<double> t;
  for (int i = 0; i < 10; ++i) {
    live::StereoFrame f;
    ASSERT_TRUE(cam->grab(f, true)) << cam->stop_reason();
    ASSERT_EQ(f.left.size(), truth.image_size);
    ASSERT_EQ(f.right.size(), truth.image_size);
    EXPECT_GT(cv::norm(f.left, f.right, cv::NORM_L1), 0.0);  // two eyes, not one image twice
    t.push_back(f.t_s);
  }
  EXPECT_NEAR(t.back(), live::session_now_s(), 0.5);
  // Stamps on the 25 Hz grid of the served camera (a slow reader may skip frames, never reorder).
  for (std::size_t i = 1; i < t.size(); ++i) {
    const double frames = (t[i] - t[i - 1]) * 25.0;
    EXPECT_GE(frames, 0.99);
    EXPECT_NEAR(frames, std::round(frames), 1e-3);
  }
}

TEST(RosStereo, StalledCameraEndsTheStreamWithAReason) {
  MCSCAN_REQUIRE_BACKEND("ros");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  live::RosCameraOptions o;
  o.timeout_s = 0.5;
  o.connect_timeout_s = 10.0;
  auto cam = live::make_ros_stereo(o);
  live::StereoFrame f;
  ASSERT_TRUE(cam->grab(f, true)) << cam->stop_reason();
  sim.child().write_line("stall-camera");
  ASSERT_TRUE(sim.child().wait_line("camera stalled", 2.0).has_value()) << sim.child().log();
  bool ended = false;
  for (int i = 0; i < 20 && !ended; ++i) ended = !cam->grab(f, false);
  EXPECT_TRUE(ended);
  EXPECT_NE(cam->stop_reason().find("stalled"), std::string::npos) << cam->stop_reason();
}

TEST(IgtlUltrasound, ReceivesPlusServerImagesWithTheirTimestamps) {
  MCSCAN_REQUIRE_BACKEND("igtl");
  SimDvrk sim({"--no-ros"});
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  live::IgtlOptions o = live::parse_igtl_address("127.0.0.1:" + std::to_string(sim.igtl_port()));
  auto us = live::make_igtl_ultrasound(o);
  std::vector<double> t;
  for (int i = 0; i < 10; ++i) {
    live::UltrasoundFrame f;
    ASSERT_TRUE(us->grab(f)) << us->stop_reason();
    EXPECT_EQ(f.image.type(), CV_8UC1);
    EXPECT_GT(f.image.cols, 100);
    EXPECT_GT(cv::countNonZero(f.image), 0);  // B-mode, not a blank frame
    t.push_back(f.t_s);
  }
  EXPECT_NEAR(t.back(), live::session_now_s(), 0.5);
  for (std::size_t i = 1; i < t.size(); ++i) {  // the served 25 Hz grid
    const double frames = (t[i] - t[i - 1]) * 25.0;
    EXPECT_GE(frames, 0.99);
    EXPECT_NEAR(frames, std::round(frames), 1e-3);
  }
}

TEST(IgtlUltrasound, ClosedSocketGivesAClearStopReason) {
  MCSCAN_REQUIRE_BACKEND("igtl");
  SimDvrk sim({"--no-ros"});
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto us = live::make_igtl_ultrasound(live::parse_igtl_address("127.0.0.1:" + std::to_string(sim.igtl_port())));
  live::UltrasoundFrame f;
  ASSERT_TRUE(us->grab(f)) << us->stop_reason();
  sim.child().write_line("close-igtl");
  bool ended = false;
  for (int i = 0; i < 50 && !ended; ++i) ended = !us->grab(f);
  EXPECT_TRUE(ended);
  EXPECT_NE(us->stop_reason().find("connection closed by the server"), std::string::npos) << us->stop_reason();
}

TEST(IgtlUltrasound, NoServerIsAClearError) {
  MCSCAN_REQUIRE_BACKEND("igtl");
  live::IgtlOptions o = live::parse_igtl_address("127.0.0.1:" + std::to_string(free_port()));
  o.connect_timeout_s = 0.3;
  try {
    live::make_igtl_ultrasound(o);
    FAIL() << "connected to nothing";
  } catch (const live::HardwareError& e) {
    EXPECT_NE(std::string(e.what()).find("cannot connect"), std::string::npos) << e.what();
  }
}

TEST(ReplayStereo, DeliversARecordingAtItsFrameRate) {
  TempDir dir;
  io::StereoCalibration c;
  c.image_size = cv::Size(64, 48);
  c.M1 = (cv::Mat_<double>(3, 3) << 80, 0, 32, 0, 80, 24, 0, 0, 1);
  c.M2 = c.M1.clone();
  c.D1 = cv::Mat::zeros(1, 5, CV_64F);
  c.D2 = c.D1.clone();
  c.R = cv::Mat::eye(3, 3, CV_64F);
  c.T = (cv::Mat_<double>(3, 1) << -5.0, 0, 0);
  io::RecordingWriterOptions wo;
  wo.dir = (dir / "rec").string();
  wo.fps = 20.0;
  wo.format = io::StreamFormat::Png;
  wo.grey = true;
  const int n = 10;
  {
    io::RecordingWriter w(wo, c);
    for (int i = 0; i < n; ++i) w.write(cv::Mat(48, 64, CV_8UC1, cv::Scalar(10 * i)), cv::Mat(48, 64, CV_8UC1, cv::Scalar(10 * i + 5)));
    w.finish();
  }
  auto cam = live::make_replay_stereo(wo.dir);
  EXPECT_DOUBLE_EQ(cam->fps(), 20.0);
  const auto t0 = std::chrono::steady_clock::now();
  live::StereoFrame f;
  for (int i = 0; i < n; ++i) {
    ASSERT_TRUE(cam->grab(f, true)) << cam->stop_reason();
    EXPECT_EQ(f.index, static_cast<std::size_t>(i));
    EXPECT_EQ(f.left.at<std::uint8_t>(0, 0), 10 * i);
    EXPECT_EQ(f.right.at<std::uint8_t>(0, 0), 10 * i + 5);
  }
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_GE(wall_s, (n - 1) / 20.0 - 0.01);  // paced: 9 periods of 50 ms
  EXPECT_LT(wall_s, (n - 1) / 20.0 + 0.4);
  EXPECT_FALSE(cam->grab(f, true));
  EXPECT_NE(cam->stop_reason().find("end of the recording"), std::string::npos);
}

// Capture from two "devices" (image sequences through OpenCV's VideoCapture, as a V4L2 device
// would be opened): frames in order, left and right from their own streams, end of stream reported.
TEST(CaptureStereo, TwoDevicesDeliverFramesInOrder) {
  TempDir dir;
  io::StereoCalibration c;
  c.image_size = cv::Size(64, 48);
  c.M1 = (cv::Mat_<double>(3, 3) << 80, 0, 32, 0, 80, 24, 0, 0, 1);
  c.M2 = c.M1.clone();
  c.D1 = cv::Mat::zeros(1, 5, CV_64F);
  c.D2 = c.D1.clone();
  c.R = cv::Mat::eye(3, 3, CV_64F);
  c.T = (cv::Mat_<double>(3, 1) << -5.0, 0, 0);
  io::RecordingWriterOptions wo;
  wo.dir = (dir / "rec").string();
  wo.format = io::StreamFormat::Png;
  const int n = 6;
  {
    io::RecordingWriter w(wo, c);
    for (int i = 0; i < n; ++i)
      w.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar::all(20 * i)), cv::Mat(48, 64, CV_8UC3, cv::Scalar::all(20 * i + 7)));
    w.finish();
  }
  live::CaptureOptions o;
  o.left = wo.dir + "/left/%06d.png";
  o.right = wo.dir + "/right/%06d.png";
  o.calibration_file = wo.dir + "/calibration.yaml";
  auto cam = live::make_capture_stereo(o);
  live::StereoFrame f;
  double last_t = -1e9;
  for (int i = 0; i < n; ++i) {
    ASSERT_TRUE(cam->grab(f, true)) << cam->stop_reason();
    EXPECT_EQ(f.left.at<cv::Vec3b>(0, 0)[0], 20 * i);
    EXPECT_EQ(f.right.at<cv::Vec3b>(0, 0)[0], 20 * i + 7);
    EXPECT_GE(f.t_s, last_t);
    last_t = f.t_s;
  }
  EXPECT_FALSE(cam->grab(f, true));
  EXPECT_NE(cam->stop_reason().find("ended"), std::string::npos) << cam->stop_reason();
}

TEST(HardwareOptions, BadValuesNameTheField) {
  live::CrtkOptions c;
  c.watchdog_s = 0;
  EXPECT_THROW(c.validate(), InvalidArgument);
  c = {};
  c.arm = "PSM1";
  EXPECT_THROW(c.validate(), InvalidArgument);
  EXPECT_THROW(live::parse_igtl_address("host:port"), InvalidArgument);
  EXPECT_EQ(live::parse_igtl_address("plus.local").port, 18944);
  EXPECT_EQ(live::parse_igtl_address("10.0.0.2:18945").host, "10.0.0.2");
  live::CaptureOptions cap;
  cap.left = "0";
  EXPECT_THROW(cap.validate(), InvalidArgument);  // no calibration file
}

}  // namespace
}  // namespace mcscan::test
