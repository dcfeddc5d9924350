// The probe overlay and the marker tracker agree: the pose tracked on a rendered frame is the
// pose the probe was drawn at.
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/sim/probe_overlay.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan/tracking/marker.h"
#include "mcscan_test.h"

using namespace mcscan;

namespace {
tracking::MarkerPattern probe_pattern() {
  return tracking::read_marker_pattern((test::source_dir() / "datasets/markers/probe_dots.yaml").string());
}

Eigen::Isometry3d transducer_on_surface(const sim::Scene& scene, double x, double y, double yaw) {
  const Eigen::Vector3d n = scene.surface_normal(x, y);
  Eigen::Vector3d xa = Eigen::Vector3d(std::cos(yaw), std::sin(yaw), 0);
  const Eigen::Vector3d z = -n;
  xa = (xa - xa.dot(z) * z).normalized();
  Eigen::Isometry3d surface_from_transducer = Eigen::Isometry3d::Identity();
  surface_from_transducer.linear() << xa, z.cross(xa), z;
  surface_from_transducer.translation() = scene.surface_point(x, y);
  return scene.cam_from_surface(0.0) * surface_from_transducer;
}
}  // namespace

TEST(ProbeOverlay, TrackedMarkerPoseMatchesTheDrawnPoseInBothEyes) {
  sim::SceneOptions so;
  so.image_noise_sigma = 2.0;
  const sim::Scene scene(so);
  const io::StereoCalibration calib = sim::make_endoscope_calibration(sim::EndoscopeOptions{});
  sim::StereoRenderer renderer(scene, calib);
  const ultrasound::LinearProbe probe;
  sim::ProbeOverlay overlay(calib, probe_pattern(), probe);
  renderer.set_overlay(overlay.overlay());

  tracking::TrackerOptions topt;
  topt.pattern = probe_pattern();
  tracking::MarkerTracker left_tracker(topt, {calib.M1, calib.D1});
  tracking::MarkerTracker right_tracker(topt, {calib.M2, calib.D2});
  Eigen::Isometry3d right_from_left = Eigen::Isometry3d::Identity();
  for (int i = 0; i < 3; ++i) {
    right_from_left.translation()[i] = calib.T.at<double>(i);
    for (int j = 0; j < 3; ++j) right_from_left.linear()(i, j) = calib.R.at<double>(i, j);
  }

  int checked = 0;
  for (const auto& [x, y, yaw] : std::vector<std::tuple<double, double, double>>{{0, 0, 0.2}, {-8, 5, -0.4}, {6, -6, 1.2}}) {
    overlay.set_pose(transducer_on_surface(scene, x, y, yaw));
    overlay.set_visible(true);
    cv::Mat left, right;
    renderer.render(0.0, left, right);
    if (std::getenv("MCSCAN_DUMP")) cv::imwrite("/tmp/probe_" + std::to_string(checked) + ".png", left);
    left_tracker.reset();
    right_tracker.reset();
    const tracking::MarkerDetection dl = left_tracker.track(left);
    ASSERT_TRUE(dl.found) << dl.message << " at " << x << "," << y;
    EXPECT_LT(dl.reprojection_rms_px, 0.5);
    EXPECT_THAT(dl.cam_from_marker, test::IsNearPose(overlay.cam_from_marker(), 0.6 * M_PI / 180, 0.35));
    const tracking::MarkerDetection dr = right_tracker.track(right);
    ASSERT_TRUE(dr.found) << dr.message;
    EXPECT_THAT(dr.cam_from_marker, test::IsNearPose(Eigen::Isometry3d(right_from_left * overlay.cam_from_marker()), 0.6 * M_PI / 180, 0.35));
    ++checked;
  }
  EXPECT_EQ(checked, 3);

  // Hidden probe: the marker is not found.
  overlay.set_visible(false);
  left_tracker.reset();
  cv::Mat left, right;
  renderer.render(0.0, left, right);
  EXPECT_FALSE(left_tracker.track(left).found);
}

TEST(ProbeOverlay, TheProbeOccludesTheTissue) {
  const sim::Scene scene(sim::SceneOptions{});
  const io::StereoCalibration calib = sim::make_endoscope_calibration(sim::EndoscopeOptions{});
  sim::StereoRenderer renderer(scene, calib);
  const ultrasound::LinearProbe probe;
  sim::ProbeOverlay overlay(calib, probe_pattern(), probe);
  renderer.set_overlay(overlay.overlay());
  cv::Mat bare, with, r;
  renderer.render(0.0, bare, r);
  overlay.set_pose(transducer_on_surface(scene, 0, 0, 0));
  overlay.set_visible(true);
  renderer.render(0.0, with, r);
  cv::Mat diff;
  cv::absdiff(bare, with, diff);
  cv::cvtColor(diff, diff, cv::COLOR_BGR2GRAY);
  const int changed = cv::countNonZero(diff > 30);
  EXPECT_GT(changed, 2000);                     // the probe covers a good part of the view
  EXPECT_LT(changed, bare.rows * bare.cols / 2);  // but not everything
}

// Drawing only the probe's projected bounding box with the dots looked up by plate cell gives
// the same bytes as visiting every pixel and testing every dot, in both eyes, colour and grey,
// including poses where the probe leaves the image, and over three threads.
TEST(ProbeOverlay, BoundingBoxAndDotCellsGiveTheBytesOfTheFullImageReference) {
  sim::SceneOptions so;
  so.image_noise_sigma = 2.0;
  const sim::Scene scene(so);
  const io::StereoCalibration calib = sim::make_endoscope_calibration(sim::EndoscopeOptions{});
  const ultrasound::LinearProbe probe;
  sim::ProbeOverlay fast(calib, probe_pattern(), probe), reference(calib, probe_pattern(), probe),
      threaded(calib, probe_pattern(), probe);
  reference.set_reference_mode(true);
  threaded.set_threads(3);
  EXPECT_THROW(threaded.set_threads(0), InvalidArgument);
  sim::RenderOptions grey;
  grey.color = sim::ColorMode::Grey;
  int compared = 0, drawn = 0;
  for (const sim::RenderOptions& ro : {sim::RenderOptions{}, grey}) {
    sim::StereoRenderer renderer(scene, calib, ro);
    cv::Mat left, right;
    renderer.render(0.0, left, right);
    for (const auto& [x, y, yaw, lift] : std::vector<std::tuple<double, double, double, double>>{
             {0, 0, 0.2, 0}, {-8, 5, -0.4, 0}, {6, -6, 1.2, 5}, {30, 0, 0.7, 0}, {-5, 24, 2.5, 12}}) {
      Eigen::Isometry3d pose = transducer_on_surface(scene, x, y, yaw);
      pose.translation() -= lift * pose.linear().col(2);  // back along the beam
      for (sim::ProbeOverlay* o : {&fast, &reference, &threaded}) {
        o->set_pose(pose);
        o->set_visible(true);
      }
      for (int eye = 0; eye < 2; ++eye) {
        const cv::Mat& base = eye == 0 ? left : right;
        cv::Mat a = base.clone(), b = base.clone(), c = base.clone();
        fast.draw(eye, a, renderer.depth(eye));
        reference.draw(eye, b, renderer.depth(eye));
        threaded.draw(eye, c, renderer.depth(eye));
        EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0) << "pose " << x << "," << y << " eye " << eye;
        EXPECT_EQ(cv::norm(c, b, cv::NORM_INF), 0.0) << "threads, pose " << x << "," << y << " eye " << eye;
        if (cv::norm(a, base, cv::NORM_INF) > 0) ++drawn;
        ++compared;
      }
    }
  }
  EXPECT_EQ(compared, 20);
  EXPECT_GE(drawn, 16);  // the probe is drawn in most of them
}
