// simulate_recording: files, bit-exact round trip through the loader, byte-identical reruns,
// ground truth that obeys the profile.
#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/recording.h"
#include "mcscan/sim/recording.h"
#include "mcscan_test.h"

namespace fs = std::filesystem;

namespace mcscan::sim {
namespace {

using io::StreamFormat;

using test::slurp;

SimulatedRecordingOptions small_recording(const fs::path& dir, StreamFormat format, std::size_t frames = 8) {
  SimulatedRecordingOptions o;
  o.scene.profile = 1;
  o.scene.seed = 5;
  o.endoscope.width = 240;
  o.endoscope.height = 192;
  o.endoscope.focal_px = 260;
  o.seconds = static_cast<double>(frames) / 25.0;
  o.format = format;
  o.out_dir = dir.string();
  return o;
}

TEST(SimulatedRecording, RoundTripsBitExactlyThroughTheLoader) {
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir tmp;
    const auto opts = small_recording(tmp.path(), format);
    const SimulatedRecordingResult res = simulate_recording(opts);
    EXPECT_EQ(res.frames, 8u);
    auto rec = io::open_recording(tmp.path().string());
    ASSERT_EQ(rec->frame_count(), 8u);
    EXPECT_DOUBLE_EQ(rec->fps(), 25.0);
    EXPECT_EQ(rec->calibration().image_size, cv::Size(240, 192));
    ASSERT_TRUE(rec->ground_truth_path().has_value());
    // Frames are exactly what the renderer makes.
    const Scene scene(opts.scene);
    const io::StereoCalibration calib = make_endoscope_calibration(opts.endoscope);
    EXPECT_EQ(cv::norm(calib.M2, rec->calibration().M2, cv::NORM_INF), 0.0);
    StereoRenderer renderer(scene, calib);
    cv::Mat l, r, el, er;
    std::vector<cv::Mat> lefts;
    for (std::size_t i = 0; i < 8; ++i) {
      renderer.render(static_cast<double>(i), el, er);
      rec->read(i, l, r);
      lefts.push_back(l.clone());
      ASSERT_EQ(l.type(), CV_8UC3);
      EXPECT_EQ(cv::norm(l, el, cv::NORM_INF), 0.0) << io::to_string(format) << " frame " << i;
      EXPECT_EQ(cv::norm(r, er, cv::NORM_INF), 0.0) << io::to_string(format) << " frame " << i;
    }
    // Random access after sequential reading.
    cv::Mat l3, r3;
    rec->read(3, l3, r3);
    EXPECT_EQ(cv::norm(l3, lefts[3], cv::NORM_INF), 0.0);
    rec->read(1, l3, r3);
    EXPECT_EQ(cv::norm(l3, lefts[1], cv::NORM_INF), 0.0);
    EXPECT_THROW(rec->read(8, l, r), FileError);

    // Ground truth: the profile, and P_t - P_0 per frame.
    const GroundTruth gt = read_ground_truth(*rec->ground_truth_path());
    EXPECT_DOUBLE_EQ(gt.model.tau_frames, 75.0);
    EXPECT_DOUBLE_EQ(gt.model.b_mm, 3.0);
    EXPECT_EQ(gt.axis, Axis::Z);
    ASSERT_EQ(gt.displacement_in_cam.size(), 8u);
    for (std::size_t i = 0; i < 8; ++i)
      EXPECT_THAT(gt.displacement_in_cam[i], test::IsNearVector(scene.displacement_in_cam(static_cast<double>(i)), 1e-8));
    EXPECT_THAT(gt.direction_in_cam, test::IsNearVector(scene.direction_in_cam(), 1e-11));
    EXPECT_EQ(gt.tumours.size(), scene.tumours().size());
  }
}

TEST(SimulatedRecording, SameSeedGivesByteIdenticalFiles) {
  test::TempDir a, b;
  simulate_recording(small_recording(a.path(), StreamFormat::Video, 6));
  simulate_recording(small_recording(b.path(), StreamFormat::Video, 6));
  std::size_t files = 0;
  for (const auto& e : fs::recursive_directory_iterator(a.path())) {
    if (!e.is_regular_file()) continue;
    const fs::path rel = fs::relative(e.path(), a.path());
    ASSERT_TRUE(fs::exists(b.path() / rel)) << rel;
    EXPECT_EQ(slurp(e.path()), slurp(b.path() / rel)) << rel << " differs";
    ++files;
  }
  EXPECT_EQ(files, 6u);  // recording.yaml calibration.yaml left.avi right.avi ground_truth.{yaml,csv}
}

}  // namespace
}  // namespace mcscan::sim

namespace mcscan::sim {
namespace {

TEST(SimulatedRecording, GroundTruthObeysTheProfileOverTwelveSeconds) {
  // The CSV of a 12 s profile-2 recording: tau 125 frames, b 3 mm along direction_cam.
  test::TempDir tmp;
  const Scene scene([] {
    SceneOptions o;
    o.profile = 2;
    o.axis = Axis::Y;
    o.seed = 11;
    return o;
  }());
  write_ground_truth(tmp.path().string(), scene, 300);
  const GroundTruth gt = read_ground_truth((tmp / "ground_truth.yaml").string());
  EXPECT_DOUBLE_EQ(gt.model.tau_frames, 125.0);
  EXPECT_DOUBLE_EQ(gt.model.tau_s(), 5.0);
  EXPECT_DOUBLE_EQ(gt.model.b_mm, 3.0);
  EXPECT_EQ(gt.model.n, 3);
  EXPECT_EQ(gt.axis, Axis::Y);
  ASSERT_EQ(gt.displacement_in_cam.size(), 300u);
  // Project on the direction: Eq. (1) minus its value at frame 0, to the CSV's 1e-9 mm.
  double lo = 1e9, hi = -1e9;
  for (std::size_t i = 0; i < 300; ++i) {
    const double z = gt.displacement_in_cam[i].dot(gt.direction_in_cam);
    EXPECT_NEAR(z, gt.model.at_frame(i) - gt.model.at_frame(0), 1e-8);
    EXPECT_NEAR(gt.displacement_in_cam[i].cross(gt.direction_in_cam).norm(), 0.0, 1e-8);
    EXPECT_NEAR(gt.t_s[i], i / 25.0, 1e-9);
    lo = std::min(lo, z);
    hi = std::max(hi, z);
  }
  EXPECT_NEAR(hi - lo, 3.0, 0.01);  // 12 s covers two full cycles
  ASSERT_GE(gt.exhale_frames.size(), 2u);
  EXPECT_NEAR(gt.exhale_frames[1] - gt.exhale_frames[0], 125.0, 1e-9);
  EXPECT_NEAR(gt.cam_from_surface_ref.translation().z(), scene.cam_from_surface_ref().translation().z(), 1e-9);
  // Bad ground truth files name the key.
  std::string y = slurp(tmp / "ground_truth.yaml");
  y.replace(y.find("b_mm:"), 5, "x_mm:");
  std::ofstream(tmp / "bad.yaml") << y;
  try {
    read_ground_truth((tmp / "bad.yaml").string());
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("'b_mm'"));
  }
}

TEST(SimulatedRecording, OptionsValidate) {
  SimulatedRecordingOptions o;
  o.out_dir = "/tmp/x";
  o.seconds = 0;
  try {
    o.validate();
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "seconds");
  }
  o.seconds = 1;
  o.out_dir.clear();
  EXPECT_THROW(o.validate(), InvalidArgument);
}

TEST(SimulatedRecording, CommandLine) {
  const std::string bin = test::mcscan_bin();
  if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built";
  test::TempDir tmp;
  const std::string out = (tmp / "rec").string();
  const std::string cmd = bin + " simulate recording --scene phantom2 --profile 3 --axis x --seconds 0.2 --seed 4 --out " +
                          out + " --format png --noise 1 --jitter 0.05 --deformation 0.5 > /dev/null 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  auto rec = io::open_recording(out);
  EXPECT_EQ(rec->frame_count(), 5u);
  EXPECT_EQ(rec->calibration().image_size, cv::Size(720, 576));
  const GroundTruth gt = read_ground_truth(*rec->ground_truth_path());
  EXPECT_EQ(gt.scene, "phantom2");
  EXPECT_DOUBLE_EQ(gt.model.b_mm, 5.0);
  EXPECT_EQ(gt.axis, Axis::X);
  EXPECT_DOUBLE_EQ(gt.period_jitter, 0.05);
  EXPECT_DOUBLE_EQ(gt.deformation_mm, 0.5);
  // A non-empty folder is refused and a bad option is a usage error (both exit 2: bad input).
  EXPECT_EQ(WEXITSTATUS(std::system(cmd.c_str())), 2);
  const std::string bad = bin + " simulate recording --scene liver --out " + out + "2 > /dev/null 2>&1";
  EXPECT_EQ(WEXITSTATUS(std::system(bad.c_str())), 2);
}

}  // namespace
}  // namespace mcscan::sim
