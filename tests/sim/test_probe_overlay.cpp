// The probe overlay and the marker tracker agree: the pose tracked on a rendered frame is the
// pose the probe was drawn at.
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cstring>
#include <optional>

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

// Shading only some rects (set_shade_rects): the surface outside is still traced every frame, so
// inside the rects the images (with the probe drawn and pressed in) are the bytes of a whole-image
// render at every frame, whatever rects earlier frames shaded; the rest is black until complete(),
// which gives the whole render's bytes; fewer pixels are shaded, none marched for it.
TEST(ProbeOverlay, ShadedRectsGiveTheBytesOfTheWholeRenderAndCompleteGivesTheRest) {
  sim::SceneOptions so;
  so.image_noise_sigma = 2.0;
  const sim::Scene scene(so);
  const io::StereoCalibration calib = sim::make_endoscope_calibration(sim::EndoscopeOptions{});
  const ultrasound::LinearProbe probe;
  for (const sim::ColorMode colour : {sim::ColorMode::Bgr, sim::ColorMode::Grey}) {
    sim::RenderOptions ro;
    ro.color = colour;
    ro.threads = colour == sim::ColorMode::Bgr ? 1 : 3;
    sim::StereoRenderer whole(scene, calib, ro), part(scene, calib, ro);
    sim::ProbeOverlay ow(calib, probe_pattern(), probe), op(calib, probe_pattern(), probe);
    whole.set_overlay(ow.overlay());
    part.set_clipped_overlay(op.clipped_overlay());
    whole.set_indenter(ow.indenter(scene));
    part.set_indenter(op.indenter(scene));
    for (sim::ProbeOverlay* o : {&ow, &op}) o->set_visible(true);
    const std::vector<std::optional<std::vector<cv::Rect>>> shades = {
        std::nullopt, std::vector<cv::Rect>{cv::Rect(300, 200, 150, 120)}, std::vector<cv::Rect>{},
        std::vector<cv::Rect>{cv::Rect(250, 180, 200, 160), cv::Rect(20, 30, 100, 64)}, std::vector<cv::Rect>{cv::Rect(0, 0, 720, 40)},
        std::vector<cv::Rect>{cv::Rect(310, 210, 150, 120)}};
    for (int t = 0; t < 12; ++t) {
      const Eigen::Isometry3d pose = transducer_on_surface(scene, 0.3 * t - 1.0, 0.1 * t, 0.2) *
                                     Eigen::Translation3d(0, 0, 1.5 + 0.2 * t);  // pressed 1.5-3.7 mm
      ow.set_pose(pose);
      op.set_pose(pose);
      const auto& shade = shades[static_cast<std::size_t>(t) % shades.size()];
      part.set_shade_rects(0, shade);
      cv::Mat lw, lp, rw, rp;
      if (t % 4 == 0) {  // stereo frames too (the right eye shades all)
        whole.render(4.0 * t, lw, rw);
        part.render(4.0 * t, lp, rp);
        ASSERT_EQ(cv::norm(rw, rp, cv::NORM_INF), 0.0) << "right, frame " << t;
      } else {
        whole.render_left(4.0 * t, lw);
        part.render_left(4.0 * t, lp);
      }
      // The same rays marched and refined as the whole render (the same histories).
      EXPECT_EQ(part.stats().full_marches, whole.stats().full_marches) << "frame " << t;
      EXPECT_EQ(part.stats().newton_rays, whole.stats().newton_rays) << "frame " << t;
      const cv::Mat dw = whole.depth(0), dp = part.depth(0);
      for (int y = 0; y < dw.rows; ++y) ASSERT_EQ(std::memcmp(dw.ptr(y), dp.ptr(y), dw.cols * 4), 0) << "depth row " << y << ", frame " << t;
      if (t == 0 || !shade) {
        EXPECT_TRUE(part.shaded_all(0));
        ASSERT_EQ(cv::norm(lw, lp, cv::NORM_INF), 0.0) << "frame " << t;
        continue;
      }
      EXPECT_FALSE(part.shaded_all(0)) << "frame " << t;
      cv::Mat in(lp.size(), CV_8U, cv::Scalar(0));
      for (const cv::Rect& r : *shade) {
        // Grown to 16-pixel rows and columns.
        const cv::Rect g(r.x / 16 * 16, r.y / 16 * 16, (r.br().x + 15) / 16 * 16 - r.x / 16 * 16, (r.br().y + 15) / 16 * 16 - r.y / 16 * 16);
        in(g & cv::Rect(0, 0, 720, 576)).setTo(255);
        EXPECT_TRUE(part.shaded(0, r));
      }
      EXPECT_FALSE(part.shaded(0, cv::Rect(600, 500, 20, 20)));
      cv::Mat diff;
      cv::absdiff(lw, lp, diff);
      if (diff.channels() == 3) cv::cvtColor(diff, diff, cv::COLOR_BGR2GRAY);
      EXPECT_EQ(cv::countNonZero(diff & in), 0) << "inside the shaded rects, frame " << t;
      cv::Mat grey_p = lp.clone();
      if (grey_p.channels() == 3) cv::cvtColor(grey_p, grey_p, cv::COLOR_BGR2GRAY);
      EXPECT_EQ(cv::countNonZero(grey_p & ~in), 0) << "black outside, frame " << t;
      part.complete(0, lp);
      EXPECT_TRUE(part.shaded_all(0));
      ASSERT_EQ(cv::norm(lw, lp, cv::NORM_INF), 0.0) << "completed, frame " << t;
    }
  }
}
