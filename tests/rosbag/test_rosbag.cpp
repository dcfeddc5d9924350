// ROS bags in: a simulated stereo recording and a tracked ultrasound sequence written as the bags a
// dVRK user records (rosbag C++ API), read by fit-motion, the replay camera, segment's and mesh's
// reader, with the same results as the recording folder / sequence file.
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bag_writer.h"
#include "mcscan/core/error.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/rosbag/bag.h"
#include "mcscan_test.h"

namespace mcscan::test {
namespace {

struct CliRun {
  int status = -1;
  std::string out;
};

CliRun run(const std::string& args) {
  CliRun r;
  const std::string cmd = mcscan_bin() + " " + args + " 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  char buf[4096];
  while (std::size_t n = std::fread(buf, 1, sizeof buf, p)) r.out.append(buf, n);
  const int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

nlohmann::json read_json(const std::filesystem::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

// One simulated recording (8 s, profile 1: tau 3 s), shared by the tests.
class StereoBag : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir;
    const CliRun r = run("simulate recording --seconds 8 --profile 1 --format png --out " + (*dir_ / "rec").string());
    ASSERT_EQ(r.status, 0) << r.out;
    auto rec = io::open_recording((*dir_ / "rec").string());
    StereoBagOptions o;
    o.encoding = "rgb8";
    write_stereo_bag((*dir_ / "run.bag").string(), *rec, o);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::string rec() { return (*dir_ / "rec").string(); }
  static std::string bag() { return (*dir_ / "run.bag").string(); }
  static TempDir* dir_;
};
TempDir* StereoBag::dir_ = nullptr;

TEST_F(StereoBag, OpensWithTheRecordingsFramesCalibrationAndRate) {
  ASSERT_TRUE(rosbag::is_bag(bag()));
  EXPECT_FALSE(rosbag::is_bag(rec()));
  auto folder = io::open_recording(rec());
  auto b = rosbag::open_stereo_input(bag());  // the dVRK default topics
  ASSERT_EQ(b->frame_count(), folder->frame_count());
  // Exactly the folder's 25 Hz (from whole-nanosecond stamps; epoch seconds as doubles gave
  // 24.9999999, and learn_s 6.5 s became 162 frames instead of 163 in live).
  EXPECT_EQ(b->fps(), folder->fps());
  const auto& cb = b->calibration();
  const auto& cf = folder->calibration();
  EXPECT_EQ(cb.image_size, cf.image_size);
  EXPECT_LT(cv::norm(cb.M1, cf.M1, cv::NORM_INF), 1e-9);
  EXPECT_LT(cv::norm(cb.M2, cf.M2, cv::NORM_INF), 1e-9);
  EXPECT_LT(cv::norm(cb.D1, cf.D1, cv::NORM_INF), 1e-12);
  EXPECT_LT(cv::norm(cb.R, cf.R, cv::NORM_INF), 1e-9);
  EXPECT_LT(cv::norm(cb.T, cf.T, cv::NORM_INF), 1e-6);  // mm
  for (std::size_t i : {std::size_t{0}, b->frame_count() / 2, b->frame_count() - 1}) {
    cv::Mat l1, r1, l2, r2;
    folder->read(i, l1, r1);
    b->read(i, l2, r2);
    EXPECT_EQ(cv::norm(l1, l2, cv::NORM_INF), 0.0) << "frame " << i;  // rgb8 back to BGR, lossless
    EXPECT_EQ(cv::norm(r1, r2, cv::NORM_INF), 0.0) << "frame " << i;
  }
}

TEST_F(StereoBag, FitMotionGivesTheRecordingsResult) {
  const std::string out = (*dir_ / "fit").string();
  std::filesystem::create_directories(out);
  const CliRun a = run("fit-motion " + rec() + " --window all --quiet --json " + out + "/rec.json");
  const CliRun b = run("fit-motion " + bag() + " --window all --quiet --json " + out + "/bag.json");
  ASSERT_EQ(a.status, 0) << a.out;
  ASSERT_EQ(b.status, 0) << b.out;
  const auto ja = read_json(out + "/rec.json"), jb = read_json(out + "/bag.json");
  EXPECT_EQ(ja["frames"], jb["frames"]);
  EXPECT_EQ(ja["n"], jb["n"]);
  EXPECT_EQ(ja["roi"], jb["roi"]);
  for (const char* k : {"tau_frames", "b_mm", "z0_mm", "phi_rad", "rms_residual_mm", "r_squared", "explained_variance"})
    EXPECT_NEAR(ja[k].get<double>(), jb[k].get<double>(), 1e-6) << k;
  EXPECT_NEAR(ja["tau_s"].get<double>(), jb["tau_s"].get<double>(), 1e-6);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(ja["direction_cam"][i].get<double>(), jb["direction_cam"][i].get<double>(), 1e-9);
  // The simulated profile 1: tau 75 frames (3 s), b 3 mm.
  EXPECT_NEAR(jb["tau_frames"].get<double>(), 75.0, 2.0);
}

TEST_F(StereoBag, ReplayCameraDeliversTheRecordingsFrames) {
  auto folder = live::make_replay_stereo(rec());
  auto b = live::make_replay_stereo(bag());
  EXPECT_NEAR(b->fps(), folder->fps(), 1e-6);
  EXPECT_LT(cv::norm(b->calibration().M1, folder->calibration().M1, cv::NORM_INF), 1e-9);
  for (int i = 0; i < 5; ++i) {
    live::StereoFrame ff, fb;
    ASSERT_TRUE(folder->grab(ff, true)) << folder->stop_reason();
    ASSERT_TRUE(b->grab(fb, true)) << b->stop_reason();
    EXPECT_EQ(fb.index, ff.index);
    EXPECT_EQ(cv::norm(ff.left, fb.left, cv::NORM_INF), 0.0);
    EXPECT_EQ(cv::norm(ff.right, fb.right, cv::NORM_INF), 0.0);
  }
}

TEST_F(StereoBag, MissingTopicExitsTwoNamingItAndListingTheBagsTopics) {
  const CliRun r = run("fit-motion " + bag() + " --left /ecm/left/image_raw --quiet");
  EXPECT_EQ(r.status, 2) << r.out;
  EXPECT_NE(r.out.find("/ecm/left/image_raw"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("/jhu_daVinci/left/image_raw (sensor_msgs/Image)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("/jhu_daVinci/right/camera_info (sensor_msgs/CameraInfo)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("--left"), std::string::npos) << r.out;
  // A topic of another type, and a missing camera_info.
  const CliRun t = run("fit-motion " + bag() + " --left /rosout_note --quiet");
  EXPECT_EQ(t.status, 2) << t.out;
  EXPECT_NE(t.out.find("std_msgs/String"), std::string::npos) << t.out;
  const CliRun c = run("fit-motion " + bag() + " --camera-info /nope/camera_info --quiet");
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_NE(c.out.find("/nope/camera_info"), std::string::npos) << c.out;
}

TEST_F(StereoBag, CompressedAndUnpairedImages) {
  // PNG-compressed images, right eye 15 ms late (a looser pairing tolerance), two extra right frames.
  auto folder = io::open_recording(rec());
  StereoBagOptions o;
  o.compressed = true;
  o.right_delay_s = 0.015;
  o.right_first = false;
  o.extra_right_frames = 2;
  o.left = "/ecm/left/image_rect";
  o.right = "/ecm/right/image_rect";
  o.left_info = "/ecm/left/camera_info";
  o.right_info = "/ecm/right/camera_info";
  const std::string path = (*dir_ / "compressed.bag").string();
  write_stereo_bag(path, *folder, o);
  rosbag::StereoTopics t;
  t.left = o.left;
  t.right = o.right;
  // 15 ms is beyond a quarter frame (10 ms at 25 Hz): no pair at the default tolerance.
  EXPECT_THROW(rosbag::open_stereo_bag(path, t), FileError);
  t.max_pair_gap_s = 0.02;
  auto b = rosbag::open_stereo_bag(path, t);
  ASSERT_EQ(b->frame_count(), folder->frame_count());
  cv::Mat l1, r1, l2, r2;
  folder->read(7, l1, r1);
  b->read(7, l2, r2);
  EXPECT_EQ(cv::norm(l1, l2, cv::NORM_INF), 0.0);  // PNG: lossless
  EXPECT_EQ(cv::norm(r1, r2, cv::NORM_INF), 0.0);
}

TEST(UltrasoundBag, ReadsTheSequencesImagesAndPosesBackInMillimetres) {
  TempDir dir;
  const std::string mha = (dir / "us.igs.mha").string();
  const CliRun r = run("simulate ultrasound --seconds 2 --out " + mha);
  ASSERT_EQ(r.status, 0) << r.out;
  const auto seq = ultrasound::read_sequence(mha);
  ASSERT_GT(seq.frames.size(), 10u);
  const std::string bag = (dir / "us.bag").string();
  write_ultrasound_bag(bag, seq, "MarkerToCamera", "/ultrasound/image_raw", "/PSM1/probe/measured_cp");
  rosbag::UltrasoundTopics t;
  t.pose = "/PSM1/probe/measured_cp";
  t.spacing_mm_x = seq.spacing_mm.x();
  t.spacing_mm_y = seq.spacing_mm.y();
  const auto b = rosbag::read_ultrasound_input(bag, t);
  ASSERT_EQ(b.frames.size(), seq.frames.size());
  EXPECT_EQ(b.width, seq.width);
  EXPECT_EQ(b.height, seq.height);
  for (std::size_t i = 0; i < seq.frames.size(); ++i) {
    EXPECT_EQ(cv::norm(b.frames[i].image, seq.frames[i].image, cv::NORM_INF), 0.0) << i;
    const auto pb = b.transform(i, "MarkerToCamera"), ps = seq.transform(i, "MarkerToCamera");
    ASSERT_TRUE(pb && ps) << i;
    EXPECT_LT((*pb - *ps).cwiseAbs().maxCoeff(), 1e-6) << i;  // mm (m on the wire)
  }
  // Segmenting the bag gives the sequence file's contours.
  const CliRun a = run("segment " + mha + " --out " + (dir / "a.json").string());
  const CliRun c = run("segment " + bag + " --out " + (dir / "b.json").string());
  EXPECT_EQ(a.status, c.status) << a.out << c.out;
  if (a.status == 0) {
    auto ja = read_json(dir / "a.json"), jc = read_json(dir / "b.json");
    ASSERT_EQ(ja["frames"].size(), jc["frames"].size());
    for (std::size_t i = 0; i < ja["frames"].size(); ++i) EXPECT_EQ(ja["frames"][i]["points_px"], jc["frames"][i]["points_px"]) << i;
  }
  // Missing topic: exit 2, the topic and the bag's topics named.
  const CliRun m = run("segment " + bag + " --image-topic /us/missing --out " + (dir / "m.json").string());
  EXPECT_EQ(m.status, 2) << m.out;
  EXPECT_NE(m.out.find("/us/missing"), std::string::npos) << m.out;
  EXPECT_NE(m.out.find("/PSM1/probe/measured_cp (geometry_msgs/PoseStamped)"), std::string::npos) << m.out;
}

}  // namespace
}  // namespace mcscan::test
