// Hand-eye calibration: exact recovery, noise bounds, degenerate sets, files, the CLI end to end.
#include "mcscan/calibration/hand_eye.h"

#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <random>

#include "mcscan/calibration/hand_eye_dataset.h"
#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan_test.h"

namespace {

using mcscan::geometry::make_isometry;
using mcscan::test::IsNearPose;
using namespace mcscan;
using Eigen::Isometry3d;
using Eigen::Vector3d;

constexpr double kDeg = M_PI / 180.0;

tracking::MarkerPattern probe_pattern() { return tracking::read_marker_pattern(data_path("markers/probe_dots.yaml")); }

tracking::CameraIntrinsics endoscope() {
  tracking::CameraIntrinsics in;
  in.K = (cv::Mat_<double>(3, 3) << 780, 0, 362, 0, 781, 290, 0, 0, 1);
  in.D = (cv::Mat_<double>(1, 5) << -0.10, 0.05, 0.0005, -0.0003, 0.0);
  return in;
}

// A set-up like the simulator's: camera above the arm, marker on the probe's back.
const Isometry3d kBaseFromCam = make_isometry(Vector3d(2.6, 0.3, -0.4), Vector3d(40.0, -120.0, 60.0));
const Isometry3d kEeFromMarker = make_isometry(Vector3d(M_PI, 0.0, 0.05), Vector3d(6.25, 5.0, 22.0));

// cam_from_marker with the printed side towards the camera (marker z towards it), then rotated by
// `rotation` (angle-axis, camera frame) about the marker origin.
Isometry3d facing(const Vector3d& rotation, const Vector3d& t) {
  return make_isometry(rotation, t) * make_isometry(Vector3d(M_PI, 0, 0), Vector3d::Zero());
}

// Marker poses facing the camera 35-50 mm away, tilted up to 35 deg about random axes.
std::vector<Isometry3d> marker_views(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Isometry3d> out;
  for (int i = 0; i < n; ++i) {
    const Vector3d axis(u(rng), u(rng), 0.6 * u(rng));
    const double angle = (10.0 + 25.0 * std::abs(u(rng))) * kDeg;
    out.push_back(facing(angle * axis.normalized(), Vector3d(-6 + 4 * u(rng), -5 + 4 * u(rng), 42 + 7 * u(rng))));
  }
  return out;
}

Isometry3d base_from_ee_for(const Isometry3d& cam_from_marker) {
  return kBaseFromCam * cam_from_marker * kEeFromMarker.inverse();
}

std::vector<cv::Point2f> project(const tracking::MarkerPattern& p, const tracking::CameraIntrinsics& in,
                                 const Isometry3d& cam_from_marker) {
  cv::Mat r, rvec;
  const Eigen::Matrix3d re = cam_from_marker.linear();
  cv::eigen2cv(re, r);
  cv::Rodrigues(r, rvec);
  const Vector3d t = cam_from_marker.translation();
  const cv::Mat tvec = (cv::Mat_<double>(3, 1) << t.x(), t.y(), t.z());
  std::vector<cv::Point2f> px;
  cv::projectPoints(p.object_points(), rvec, tvec, in.K, in.D, px);
  return px;
}

// Observations from exact projections (plus optional Gaussian pixel noise), PnP as the tracker does.
std::vector<calibration::HandEyeObservation> observations(const std::vector<Isometry3d>& cam_from_marker,
                                                          double noise_px, unsigned seed) {
  const auto p = probe_pattern();
  const auto in = endoscope();
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<calibration::HandEyeObservation> obs;
  for (std::size_t i = 0; i < cam_from_marker.size(); ++i) {
    calibration::HandEyeObservation o;
    o.name = "view" + std::to_string(i);
    o.base_from_ee = base_from_ee_for(cam_from_marker[i]);
    o.dots_px = project(p, in, cam_from_marker[i]);
    for (auto& d : o.dots_px) d += cv::Point2f(static_cast<float>(noise_px * g(rng)), static_cast<float>(noise_px * g(rng)));
    cv::Mat rvec, tvec, r;
    cv::solvePnP(p.object_points(), o.dots_px, in.K, in.D, rvec, tvec, false, cv::SOLVEPNP_IPPE);
    cv::Rodrigues(rvec, r);
    Eigen::Matrix3d re;
    cv::cv2eigen(r, re);
    o.cam_from_marker.linear() = re;
    o.cam_from_marker.translation() = Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
    obs.push_back(o);
  }
  return obs;
}

int exit_code(const std::string& cmd) {
  const int s = std::system(cmd.c_str());
  return WIFEXITED(s) ? WEXITSTATUS(s) : -1;
}

TEST(HandEye, RecoversTheExactTransformsFromNoiseFreeDots) {
  const auto obs = observations(marker_views(8, 1), 0.0, 1);
  const auto r = calibration::solve_hand_eye(obs, probe_pattern(), endoscope());
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_TRUE(r.converged);
  EXPECT_THAT(r.base_from_cam, IsNearPose(kBaseFromCam, 1e-7, 1e-5));
  EXPECT_THAT(r.ee_from_marker, IsNearPose(kEeFromMarker, 1e-7, 1e-5));
  EXPECT_LT(r.reprojection_rms_px, 1e-4);
  EXPECT_LT(r.loop_translation_rms_mm, 1e-3);
  EXPECT_LT(r.loop_rotation_rms_deg, 1e-3);
  EXPECT_EQ(r.poses_used, 8);
  EXPECT_EQ(r.per_pose.size(), 8u);
}

TEST(HandEye, RecoversTheTransformsFromRenderedMarkerImages) {
  // The marker drawn into images and found by the tracker (dot centroids, solvePnP) as on real data.
  const auto p = probe_pattern();
  const auto in = endoscope();
  std::vector<calibration::HandEyePair> pairs;
  for (const auto& cam_from_marker : marker_views(8, 2)) {
    cv::Mat image(576, 720, CV_8UC1, cv::Scalar(90));
    tracking::draw_marker(image, p, in, cam_from_marker, 1.5);
    pairs.push_back({"img", image, base_from_ee_for(cam_from_marker)});
  }
  tracking::TrackerOptions topts;
  topts.pattern = p;
  const auto r = calibration::calibrate_hand_eye(pairs, topts, in);
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_TRUE(r.not_found.empty());
  EXPECT_THAT(r.base_from_cam, IsNearPose(kBaseFromCam, 0.1 * kDeg, 0.1));
  EXPECT_THAT(r.ee_from_marker, IsNearPose(kEeFromMarker, 0.1 * kDeg, 0.1));
  EXPECT_LT(r.reprojection_rms_px, 0.1);
}

TEST(HandEye, ErrorStaysWithinBoundsUnderPixelNoiseAndRefinementHelps) {
  const auto obs = observations(marker_views(15, 3), 0.5, 3);
  const auto r = calibration::solve_hand_eye(obs, probe_pattern(), endoscope());
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_THAT(r.base_from_cam, IsNearPose(kBaseFromCam, 0.5 * kDeg, 0.5));
  EXPECT_THAT(r.ee_from_marker, IsNearPose(kEeFromMarker, 0.5 * kDeg, 0.5));
  // 0.5 px per axis: about 0.5 * sqrt(2) = 0.71 px per dot, a little less after fitting 12 parameters.
  EXPECT_GT(r.reprojection_rms_px, 0.5);
  EXPECT_LT(r.reprojection_rms_px, 0.85);
  EXPECT_LE(r.reprojection_rms_px, r.initial_reprojection_rms_px);
  const double err_refined = geometry::translation_error_mm(r.base_from_cam, kBaseFromCam);
  const double err_initial = geometry::translation_error_mm(r.base_from_cam_initial, kBaseFromCam);
  EXPECT_LT(err_refined, err_initial);
  EXPECT_GT(r.loop_translation_rms_mm, 0.0);
}

TEST(HandEye, RefusesTooFewPoses) {
  const auto r = calibration::solve_hand_eye(observations(marker_views(4, 4), 0.0, 4), probe_pattern(), endoscope());
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.message, ::testing::HasSubstr("too few poses: 4"));
}

TEST(HandEye, RefusesRotationsAboutOneAxis) {
  // The probe only rolled about the camera's optical axis (and moved): the axis is unobservable.
  std::vector<Isometry3d> views;
  for (int i = 0; i < 8; ++i)
    views.push_back(facing(Vector3d(0, 0, (-40 + 12 * i) * kDeg), Vector3d(-6 + i, -4 - 0.5 * i, 40 + i)));
  const auto r = calibration::solve_hand_eye(observations(views, 0.0, 5), probe_pattern(), endoscope());
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.message, ::testing::HasSubstr("rotations all about one axis"));
  EXPECT_LT(r.axis_spread_deg, 1.0);
}

TEST(HandEye, RefusesTooLittleRotation) {
  std::vector<Isometry3d> views;
  for (int i = 0; i < 8; ++i)
    views.push_back(facing(Vector3d(0.01 * (i % 3), 0.01 * (i % 2), 0.0), Vector3d(-8 + 2 * i, -3 - i, 38 + i)));
  const auto r = calibration::solve_hand_eye(observations(views, 0.0, 6), probe_pattern(), endoscope());
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.message, ::testing::HasSubstr("rotation spread too small"));
}

TEST(HandEye, RefusesWhenTheMarkerIsNotFoundInEnoughImages) {
  const auto p = probe_pattern();
  const auto in = endoscope();
  std::vector<calibration::HandEyePair> pairs;
  int k = 0;
  for (const auto& v : marker_views(6, 7)) {
    cv::Mat image(576, 720, CV_8UC1, cv::Scalar(90));
    if (k++ < 2) tracking::draw_marker(image, p, in, v, 1.5);  // only two images show it
    pairs.push_back({"img" + std::to_string(k), image, base_from_ee_for(v)});
  }
  tracking::TrackerOptions topts;
  topts.pattern = p;
  const auto r = calibration::calibrate_hand_eye(pairs, topts, in);
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.message, ::testing::HasSubstr("marker found in 2 of 6 images"));
  EXPECT_EQ(r.not_found.size(), 4u);
}

TEST(HandEye, InconsistentPairsAreNotOk) {
  auto obs = observations(marker_views(8, 8), 0.0, 8);
  std::swap(obs[1].base_from_ee, obs[5].base_from_ee);  // two measured_cp attached to the wrong images
  const auto r = calibration::solve_hand_eye(obs, probe_pattern(), endoscope());
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.message, ::testing::HasSubstr("inconsistent"));
  EXPECT_GT(r.reprojection_rms_px, 8.0);
}

TEST(HandEye, SettingsAreValidated) {
  calibration::HandEyeSettings s;
  s.min_poses = 2;
  EXPECT_THROW(s.validate(), InvalidArgument);
  s = {};
  s.max_reprojection_rms_px = 0;
  EXPECT_THROW(s.validate(), InvalidArgument);
  auto obs = observations(marker_views(5, 9), 0.0, 9);
  obs[0].dots_px.pop_back();
  EXPECT_THROW(calibration::solve_hand_eye(obs, probe_pattern(), endoscope()), InvalidArgument);
}

TEST(HandEye, RotationSpreadMeasuresTheAngleBetweenTwoAxes) {
  const std::vector<Isometry3d> poses = {Isometry3d::Identity(), make_isometry(Vector3d(0.3, 0, 0), Vector3d::Zero()),
                                         make_isometry(Vector3d(0, 0.3, 0), Vector3d::Zero())};
  const auto s = calibration::rotation_spread(poses, 1.0);
  EXPECT_NEAR(s.max_rotation_deg, 0.3 * std::sqrt(2.0) / kDeg, 0.5);
  EXPECT_GT(s.axis_spread_deg, 45.0);
}

TEST(HandEye, FileRoundTrip) {
  const auto r = calibration::solve_hand_eye(observations(marker_views(6, 10), 0.3, 10), probe_pattern(), endoscope());
  ASSERT_TRUE(r.ok) << r.message;
  test::TempDir tmp;
  const std::string path = (tmp / "hand_eye.yaml").string();
  io::write_hand_eye(path, r.to_file("test: 6 poses"));
  const io::HandEyeCalibration c = io::read_hand_eye(path);
  EXPECT_THAT(c.base_from_cam, IsNearPose(r.base_from_cam, 1e-8, 1e-6));
  ASSERT_TRUE(c.ee_from_marker.has_value());
  EXPECT_THAT(*c.ee_from_marker, IsNearPose(r.ee_from_marker, 1e-8, 1e-6));
  EXPECT_NEAR(c.residuals.reprojection_px, r.reprojection_rms_px, 1e-6);
  EXPECT_NEAR(c.residuals.translation_mm, r.loop_translation_rms_mm, 1e-6);
  EXPECT_EQ(c.residuals.poses, 6);
  EXPECT_EQ(c.source, "test: 6 poses");
  const auto e = calibration::error_against(c, r.to_file(""));
  EXPECT_LT(e.base_from_cam_mm, 1e-6);
}

TEST(HandEyeDataset, PosesRoundTripAndErrorsNameTheLine) {
  test::TempDir tmp;
  const std::vector<calibration::HandEyeDatasetEntry> entries = {{"left/000000.png", base_from_ee_for(marker_views(1, 1)[0])},
                                                                 {"left/000001.png", Isometry3d::Identity()}};
  calibration::write_hand_eye_poses(tmp.path().string(), entries);
  const auto back = calibration::read_hand_eye_poses(tmp.path().string());
  ASSERT_EQ(back.size(), 2u);
  EXPECT_EQ(back[0].image, "left/000000.png");
  EXPECT_THAT(back[0].base_from_ee, IsNearPose(entries[0].base_from_ee, 1e-8, 1e-6));
  EXPECT_THROW(calibration::load_hand_eye_pairs(tmp.path().string(), back), FileError);  // no images
  {
    std::ofstream f(tmp / "poses.csv");
    f << "image,measured_cp\na.png,1 0 0 0 0 1 0 0 0 0 1\n";
  }
  try {
    calibration::read_hand_eye_poses(tmp.path().string());
    FAIL() << "expected FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("line 2 (a.png)"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("16 numbers"));
  }
  EXPECT_THROW(calibration::write_hand_eye_poses(tmp.path().string(), {{"a,b.png", Isometry3d::Identity()}}), InvalidArgument);
}

TEST(HandEyeCli, SimulateThenCalibrateRecoversTheTruth) {
  const std::string bin = test::mcscan_bin();
  if (!std::filesystem::exists(bin)) GTEST_SKIP() << "mcscan not built at " << bin;
  test::TempDir tmp;
  const std::string dir = (tmp / "pairs").string(), out = (tmp / "hand_eye.yaml").string(),
                    log = (tmp / "log.txt").string();
  ASSERT_EQ(exit_code("'" + bin + "' --log-level error simulate hand-eye --out '" + dir +
                      "' --poses 6 --seed 2 --noise-px 0.3 > '" + log + "'"),
            0);
  ASSERT_TRUE(std::filesystem::exists(std::filesystem::path(dir) / "left/000005.png"));
  ASSERT_EQ(calibration::read_hand_eye_poses(dir).size(), 6u);
  const std::string calibrate = "'" + bin + "' --log-level error calibrate hand-eye '" + dir + "' ";
  ASSERT_EQ(exit_code(calibrate + "--truth '" + dir + "/ground_truth.yaml' --out '" + out + "' > '" + log + "'"), 0);
  std::ifstream in(log);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_THAT(text, ::testing::HasSubstr("error vs truth: base_from_cam"));
  const io::HandEyeCalibration got = io::read_hand_eye(out), truth = io::read_hand_eye(dir + "/ground_truth.yaml");
  EXPECT_THAT(got.base_from_cam, IsNearPose(truth.base_from_cam, 0.5 * kDeg, 1.0));
  ASSERT_TRUE(got.ee_from_marker && truth.ee_from_marker);
  EXPECT_THAT(*got.ee_from_marker, IsNearPose(*truth.ee_from_marker, 0.5 * kDeg, 1.0));
  EXPECT_EQ(got.residuals.poses, 6);
  EXPECT_GT(got.residuals.reprojection_px, 0.1);  // the 0.3 px dot noise is seen
  EXPECT_LT(got.residuals.reprojection_px, 0.8);

  // Exit 3 (a result not usable) with the reason on a degenerate set, 2 on bad options / missing files.
  const std::string quiet = " > /dev/null 2>&1";
  EXPECT_EQ(exit_code(calibrate + "--max-poses 4" + quiet), 3);
  EXPECT_EQ(exit_code("'" + bin + "' simulate hand-eye --out '" + dir + "' --poses 2" + quiet), 2);  // not empty
  EXPECT_EQ(exit_code(calibrate + "--min-poses 2" + quiet), 2);
  EXPECT_EQ(exit_code("'" + bin + "' calibrate hand-eye '" + (tmp / "absent").string() + "'" + quiet), 2);
  std::filesystem::remove(std::filesystem::path(dir) / "left/000003.png");
  EXPECT_EQ(exit_code(calibrate + quiet), 2);
}

}  // namespace
