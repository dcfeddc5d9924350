// Marker tracking on real photos (ViSP's 6x6 dot grid) and on rendered markers with a known pose.
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "mcscan/core/error.h"
#include "mcscan/tracking/marker.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::tracking;
using mcscan::test::IsNearPose;

namespace {

const std::string kVispDir = "/usr/share/visp-images-data/ViSP-images/calibration/";

std::vector<cv::Mat> visp_images() {
  std::vector<cv::Mat> out;
  for (int k = 1; k <= 4; ++k) {
    cv::Mat im = cv::imread(kVispDir + "grid36-0" + std::to_string(k) + ".pgm", cv::IMREAD_GRAYSCALE);
    if (!im.empty()) out.push_back(im);
  }
  return out;
}

TrackerOptions visp_options() {
  TrackerOptions o;
  o.pattern = read_marker_pattern((test::source_dir() / "datasets/markers/visp_grid36.yaml").string());
  return o;
}

CameraIntrinsics endoscope_intrinsics() {  // 720x576 PAL endoscope-like camera
  CameraIntrinsics c;
  c.K = (cv::Mat_<double>(3, 3) << 780.0, 0.0, 362.0, 0.0, 780.0, 284.0, 0.0, 0.0, 1.0);
  c.D = (cv::Mat_<double>(1, 5) << -0.12, 0.05, 0.0, 0.0, 0.0);
  return c;
}

// Smooth random "tissue" texture, 720x576.
cv::Mat tissue_image(unsigned seed) {
  cv::Mat noise(576 / 8, 720 / 8, CV_32F);
  cv::RNG rng(seed);
  rng.fill(noise, cv::RNG::UNIFORM, 0.0, 1.0);
  cv::Mat big;
  cv::resize(noise, big, cv::Size(720, 576), 0, 0, cv::INTER_CUBIC);
  cv::GaussianBlur(big, big, cv::Size(0, 0), 3.0);
  cv::Mat out;
  big.convertTo(out, CV_8U, 90.0, 90.0);
  return out;
}

MarkerPattern probe_pattern() {
  return read_marker_pattern((test::source_dir() / "datasets/markers/probe_dots.yaml").string());
}

}  // namespace

TEST(MarkerPattern, ValidatesFields) {
  MarkerPattern p;
  EXPECT_NO_THROW(p.validate());
  p.rows = 1;
  try {
    p.validate();
    FAIL() << "expected InvalidArgument";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "rows");
  }
  p = MarkerPattern{};
  p.dot_diameter_mm = 40.0;  // > spacing: dots would touch
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = MarkerPattern{};
  p.spacing_mm = std::nan("");
  EXPECT_THROW(p.validate(), InvalidArgument);
}

TEST(MarkerPattern, ObjectPointsAreRightHandedAndSpaced) {
  const MarkerPattern p = probe_pattern();
  const auto pts = p.object_points();
  ASSERT_EQ(static_cast<int>(pts.size()), 15);
  EXPECT_FLOAT_EQ(pts[0].x, 0.0f);
  EXPECT_FLOAT_EQ(pts[1].x, 5.0f);              // 2 * spacing along a row
  EXPECT_FLOAT_EQ(pts[3].x, 2.5f);              // odd row shifted by spacing
  EXPECT_FLOAT_EQ(pts[3].y, -2.5f);             // rows go to -y
  const Eigen::Vector3d a(pts[1].x, pts[1].y, 0), b(pts[3].x - pts[0].x, pts[3].y, 0);
  EXPECT_LT(a.cross(b).z(), 0.0);               // row index direction is -y: x × (-y) = -z
}

TEST(MarkerPattern, YamlErrorsNameFileAndKey) {
  test::TempDir dir;
  const auto path = (dir / "bad.yaml").string();
  std::ofstream(path) << "rows: 6\ncols: 6\nkind: hexagonal\nspacing_mm: 3\ndot_diameter_mm: 1\n";
  try {
    read_marker_pattern(path);
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("kind"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("bad.yaml"));
  }
  std::ofstream(path, std::ios::trunc) << "rows: 6\ncols: 6\n";
  EXPECT_THROW(read_marker_pattern(path), FileError);
  EXPECT_THROW(read_marker_pattern((dir / "missing.yaml").string()), FileError);
}

// Real photos: calibrate the camera from the detected grids, then track each photo: sub-pixel RMS.
TEST(MarkerTrackerReal, ViSPGridCalibratesAndGivesSubPixelPoses) {
  const auto images = visp_images();
  ASSERT_EQ(images.size(), 4u) << "visp-images-data not installed in " << kVispDir;
  TrackerOptions opts = visp_options();
  opts.roi_margin = 0.25;  // the grid covers much of the photo
  const GridCalibration cal = calibrate_from_dot_grids(images, opts);
  ASSERT_EQ(cal.used.size(), 4u) << "grid not found in every photo";
  EXPECT_LT(cal.rms_px, 0.5);
  const double fx = cal.intrinsics.K.at<double>(0, 0);
  EXPECT_GT(fx, 300.0);
  EXPECT_LT(fx, 3000.0);
  std::printf("ViSP grid36 calibration: rms %.3f px, fx %.1f fy %.1f cx %.1f cy %.1f\n", cal.rms_px, fx,
              cal.intrinsics.K.at<double>(1, 1), cal.intrinsics.K.at<double>(0, 2), cal.intrinsics.K.at<double>(1, 2));

  for (size_t k = 0; k < images.size(); ++k) {
    MarkerTracker tracker(opts, cal.intrinsics);
    const MarkerDetection d = tracker.track(images[k]);
    ASSERT_TRUE(d.found) << "image " << k << ": " << d.message;
    EXPECT_LT(d.reprojection_rms_px, 1.0) << "image " << k;
    EXPECT_EQ(d.image_points.size(), 36u);
    // Printed side faces the camera: marker z points back towards the camera.
    EXPECT_LT(d.cam_from_marker.linear().col(2).z(), 0.0);
    // Marker between 10 cm and 2 m from the camera (a 17 cm grid filling part of a VGA image).
    EXPECT_GT(d.cam_from_marker.translation().z(), 100.0);
    EXPECT_LT(d.cam_from_marker.translation().z(), 2000.0);
    std::printf("grid36-0%zu: rms %.3f px, z %.1f mm\n", k + 1, d.reprojection_rms_px,
                d.cam_from_marker.translation().z());
    // Same ordering as calibrateCamera's pose (consistent dot ordering): poses agree.
    EXPECT_THAT(d.cam_from_marker, IsNearPose(cal.cam_from_marker[k], 0.01, 2.0));
    // Second frame: found inside the ROI, same pose.
    const MarkerDetection d2 = tracker.track(images[k]);
    ASSERT_TRUE(d2.found) << d2.message;
    EXPECT_TRUE(d2.used_roi);
    EXPECT_LT(d2.search_rect.area(), images[k].size().area());
    EXPECT_THAT(d2.cam_from_marker, IsNearPose(d.cam_from_marker, 5e-3, 0.5));
  }
}

TEST(MarkerTrackerReal, NotFoundOnBlankAndTissueImages) {
  const auto images = visp_images();
  ASSERT_FALSE(images.empty());
  const GridCalibration cal = calibrate_from_dot_grids(images, visp_options());
  MarkerTracker tracker(visp_options(), cal.intrinsics);
  const cv::Mat blank(480, 640, CV_8U, cv::Scalar(128));
  MarkerDetection d = tracker.track(blank);
  EXPECT_FALSE(d.found);
  EXPECT_THAT(d.message, ::testing::HasSubstr("not found"));
  d = tracker.track(tissue_image(3));
  EXPECT_FALSE(d.found);
  // Half of the real grid cropped away: not found either.
  cv::Mat half = images[0].clone();
  half(cv::Rect(0, 0, half.cols / 2, half.rows)).setTo(cv::Scalar(200));
  EXPECT_FALSE(tracker.track(half).found);
  // Losing the marker resets the ROI: the next frame searches the whole image and finds it.
  d = tracker.track(images[0]);
  ASSERT_TRUE(d.found);
  EXPECT_FALSE(d.used_roi);
}

TEST(MarkerTracker, RejectsBadImages) {
  MarkerTracker tracker(TrackerOptions{}, endoscope_intrinsics());
  EXPECT_THROW(tracker.track(cv::Mat()), InvalidArgument);
  EXPECT_THROW(tracker.track(cv::Mat(10, 10, CV_32F, cv::Scalar(0))), InvalidArgument);
  CameraIntrinsics bad = endoscope_intrinsics();
  bad.K.at<double>(0, 0) = -1;
  EXPECT_THROW(MarkerTracker(TrackerOptions{}, bad), InvalidArgument);
}

// Rendered probe marker over tissue at known poses: recovered within a fraction of a mm.
TEST(MarkerTracker, RecoversRenderedProbeMarkerPose) {
  TrackerOptions opts;
  opts.pattern = probe_pattern();
  const CameraIntrinsics cam = endoscope_intrinsics();
  MarkerTracker tracker(opts, cam);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int found = 0, roi = 0;
  for (int k = 0; k < 30; ++k) {
    // Facing the camera (marker z towards -cam z) with up to ~35 deg tilt, 70-110 mm away, in view.
    const Eigen::Vector3d rv = Eigen::Vector3d(M_PI, 0, 0) + 0.35 * Eigen::Vector3d(u(rng), u(rng), 0.5 * u(rng));
    const geometry::Isometry3d truth =
        geometry::make_isometry(rv, Eigen::Vector3d(14 * u(rng) - 6, 10 * u(rng) + 5, 90 + 20 * u(rng)));
    cv::Mat im = tissue_image(100 + static_cast<unsigned>(k));
    draw_marker(im, opts.pattern, cam, truth);
    const MarkerDetection d = tracker.track(im);
    ASSERT_TRUE(d.found) << "pose " << k << ": " << d.message;
    ++found;
    roi += d.used_roi ? 1 : 0;
    EXPECT_LT(d.reprojection_rms_px, 0.2);
    EXPECT_THAT(d.cam_from_marker, IsNearPose(truth, 0.01, 0.2)) << "pose " << k;
  }
  EXPECT_EQ(found, 30);
  (void)roi;  // poses jump between frames; the ROI is exercised on the real photos
}

// A marker cut by the image border is not reported (its cut dots would bias the pose); the same
// marker fully in view is.
TEST(MarkerTracker, MarkerCutByTheBorderIsRejected) {
  TrackerOptions opts;
  opts.pattern = probe_pattern();
  const CameraIntrinsics cam = endoscope_intrinsics();
  MarkerTracker tracker(opts, cam);
  const Eigen::Vector3d rv(M_PI, 0.1, 0.0);
  int cut = 0;
  for (double x = 20.0; x <= 40.0; x += 0.5) {  // slides out of the right border (u = 720)
    const auto truth = geometry::make_isometry(rv, Eigen::Vector3d(x, 0, 80));
    cv::Mat im = tissue_image(9);
    draw_marker(im, opts.pattern, cam, truth);
    const MarkerDetection d = tracker.track(im);
    if (d.found) {
      EXPECT_LT(d.reprojection_rms_px, 0.2) << "x " << x;
      EXPECT_THAT(d.cam_from_marker, IsNearPose(truth, 0.01, 0.2)) << "x " << x;
    } else {
      ++cut;
    }
  }
  EXPECT_GT(cut, 5);
  const auto inside = geometry::make_isometry(rv, Eigen::Vector3d(5, 0, 80));
  cv::Mat im = tissue_image(9);
  draw_marker(im, opts.pattern, cam, inside);
  EXPECT_TRUE(tracker.track(im).found);
}

// The ROI search gives the same dot centres as the whole-image search. (Regression: tissue cut by
// the ROI border formed large blobs at the higher thresholds that merged with a dot and moved its
// centre by about 6 px for a small, distant marker.)
TEST(MarkerTracker, RoiDetectionMatchesWholeImageDetection) {
  TrackerOptions opts;
  opts.pattern = probe_pattern();
  const CameraIntrinsics cam = endoscope_intrinsics();
  for (double z : {70.0, 90.0, 120.0, 150.0, 200.0}) {
    for (const int background : {140, 100}) {
      cv::Mat im(576, 720, CV_8U, cv::Scalar(background));
      const auto truth = geometry::make_isometry(Eigen::Vector3d(M_PI + 0.2, 0.1, 0), Eigen::Vector3d(0, 0, z));
      draw_marker(im, opts.pattern, cam, truth);
      MarkerTracker tracker(opts, cam);
      const MarkerDetection full = tracker.track(im);
      const MarkerDetection roi = tracker.track(im);
      ASSERT_TRUE(full.found && roi.found) << "z " << z << ": " << full.message << " / " << roi.message;
      ASSERT_FALSE(full.used_roi);
      ASSERT_TRUE(roi.used_roi);
      for (size_t k = 0; k < full.image_points.size(); ++k)
        EXPECT_LT(cv::norm(full.image_points[k] - roi.image_points[k]), 0.05) << "z " << z << " dot " << k;
      EXPECT_THAT(roi.cam_from_marker, IsNearPose(truth, 0.01, 0.2)) << "z " << z;
    }
  }
}

TEST(MarkerTracker, SmallMotionStaysInRoi) {
  TrackerOptions opts;
  opts.pattern = probe_pattern();
  const CameraIntrinsics cam = endoscope_intrinsics();
  MarkerTracker tracker(opts, cam);
  geometry::Isometry3d pose = geometry::make_isometry(Eigen::Vector3d(M_PI, 0.2, 0), Eigen::Vector3d(0, 0, 90));
  int in_roi = 0;
  for (int k = 0; k < 20; ++k) {
    pose.translation() += Eigen::Vector3d(0.4, 0.25, 0.1);  // breathing-like 1 cm/s at 25 Hz
    cv::Mat im = tissue_image(5);
    draw_marker(im, opts.pattern, cam, pose);
    const MarkerDetection d = tracker.track(im);
    ASSERT_TRUE(d.found) << d.message;
    EXPECT_THAT(d.cam_from_marker, IsNearPose(pose, 0.03, 1.0));
    in_roi += d.used_roi ? 1 : 0;
  }
  EXPECT_EQ(in_roi, 19);  // all but the first
}
