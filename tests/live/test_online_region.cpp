// The online-update region on rendered frames of the simulator driven by a real breathing trace:
// its measured displacement along the direction against the true tissue's, on clean and on
// realistic video (highlights, blur, JPEG, illumination drift, swelling).
#include <cstdio>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/live/phases.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/motion/online_update.h"
#include "mcscan/planning/lift.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;

namespace {

struct RegionFigures {
  double rms_mm = 0, scale = 0;
  int frames = 0, measured = 0;
};

UpdateRegion region_at(const cv::Rect& rect, const cv::Mat& ref_grey, const cv::Mat& pts, const io::StereoCalibration& calib) {
  UpdateRegion u;
  u.rect = rect;
  std::vector<cv::Point2f> corners, rays;
  cv::Mat mask = cv::Mat::zeros(ref_grey.size(), CV_8U);
  mask(u.rect).setTo(255);
  cv::goodFeaturesToTrack(ref_grey, corners, 60, 0.01, 8, mask);
  cv::undistortPoints(corners, rays, calib.M1, calib.D1);
  for (std::size_t k = 0; k < corners.size(); ++k) {
    const cv::Vec3d p = pts.at<cv::Vec3d>(cvRound(corners[k].y), cvRound(corners[k].x));
    if (!std::isfinite(p[2])) continue;
    u.ref_px.push_back(corners[k]);
    u.ref_cam.emplace_back(float(rays[k].x * p[2]), float(rays[k].y * p[2]), float(p[2]));
  }
  return u;
}

/// Renders the LAC-trace world at every 5th frame over 8 s and measures 64 px regions as the
/// session does: three fixed ones, or the one the session chooses (choose_update_region, the
/// probe out of view).
std::vector<RegionFigures> measure_regions(bool realistic, bool chosen) {
  test::TempDir dir;
  SessionConfig c = test::lac_trace_session_config(dir.path());
  if (realistic) {  // evaluation/real_breathing.yaml's realistic video
    c.scene.image_noise_sigma = 3;
    c.scene.specular = 0.5;
    c.scene.motion_blur = 0.5;
    c.scene.motion_blur_samples = 3;
    c.scene.jpeg_quality = 75;
    c.scene.illumination_drift = 0.1;
    c.scene.deformation_mm = 0.3;
  }
  SimSetup sim = make_sim_setup(c);
  SimWorld& world = *sim.world;
  const io::StereoCalibration& calib = world.calibration();
  const sim::Scene& scene = world.scene();
  const Eigen::Vector3d dir_cam = scene.direction_in_cam();
  const Eigen::Isometry3d parked = world.cam_from_transducer_true();
  StereoFrame f0;
  world.render_at(0.0, parked, f0, true);
  const cv::Mat ref_grey = grey_of(f0.left);
  std::vector<UpdateRegion> regions;
  if (chosen) {
    LearnResult learned;
    learned.ref_left = f0.left;
    learned.ref_right = f0.right;
    learned.fit.fit.model = scene.truth();
    int peak = 0;
    for (int k = 1; k <= 200; ++k)
      if (scene.displacement_in_cam(k).norm() > scene.displacement_in_cam(peak).norm()) peak = k;
    StereoFrame fp;
    world.render_at(peak, parked, fp, false);
    learned.peak_left = fp.left;
    learned.peak_mm = scene.displacement_in_cam(peak).norm();
    planning::ScanPlan plan;  // one waypoint, the probe far outside the view
    planning::Waypoint w;
    w.p_in_cam = Eigen::Vector3d(300, 0, 80);
    w.cam_from_transducer_goal.translation() = w.p_in_cam;
    plan.waypoints.push_back(w);
    SessionMetrics metrics;
    SessionContext ctx{c, sim.inputs, sim.backends(), dir.path(), metrics};
    regions.push_back(choose_update_region(ctx, learned, plan));
    EXPECT_TRUE(regions.back().ok()) << regions.back().message;
  } else {
    const cv::Mat pts = planning::points_in_cam(calib, f0.left, f0.right, cv::Rect(0, 8, f0.left.cols, f0.left.rows - 16));
    for (const cv::Rect& r : {cv::Rect(300, 100, 64, 64), cv::Rect(300, 300, 64, 64), cv::Rect(500, 300, 64, 64)})
      regions.push_back(region_at(r, ref_grey, pts, calib));
  }
  struct Tracked {
    std::optional<RegionTracker> tracker;
    std::optional<motion::OnlinePhaseUpdater> updater;
    double z = 0, e2 = 0, mt = 0, tt = 0;
    RegionFigures fig;
  };
  std::vector<Tracked> tracked(regions.size());
  for (std::size_t i = 0; i < regions.size(); ++i) {
    EXPECT_TRUE(regions[i].ok()) << i;
    tracked[i].tracker.emplace(regions[i], ref_grey, calib, dir_cam);
    tracked[i].updater.emplace(scene.truth(), dir_cam, cv::Matx33d(calib.M1), calib.D1);
  }
  for (int k = 5; k <= 200; k += 5) {
    StereoFrame f;
    world.render_at(k, parked, f, false);
    const cv::Mat grey = grey_of(f.left);
    const double truth = dir_cam.dot(scene.displacement_in_cam(k));
    for (Tracked& r : tracked) {
      ++r.fig.frames;
      const RegionTracker::Tracked t = r.tracker->track(grey, r.z);
      if (t.image_px.size() < 6) continue;
      const motion::RegionPose pose = r.updater->add_frame(k, t.image_px, t.reference_cam);
      if (!pose.found) continue;
      ++r.fig.measured;
      r.z = pose.z_mm;
      r.e2 += (pose.z_mm - truth) * (pose.z_mm - truth), r.mt += pose.z_mm * truth, r.tt += truth * truth;
    }
  }
  std::vector<RegionFigures> out;
  for (std::size_t i = 0; i < tracked.size(); ++i) {
    Tracked& r = tracked[i];
    r.fig.rms_mm = std::sqrt(r.e2 / std::max(1, r.fig.measured));
    r.fig.scale = r.mt / r.tt;
    std::printf("%s video, region %d,%d: z error %.3f mm RMS, scale %.3f, %d of %d frames measured\n", realistic ? "realistic" : "clean",
                regions[i].rect.x, regions[i].rect.y, r.fig.rms_mm, r.fig.scale, r.fig.measured, r.fig.frames);
    out.push_back(r.fig);
  }
  return out;
}

}  // namespace

// The session's region measured 1.17 times the tissue's motion (a 6-DOF PnP of the small flat
// region projected on the direction: 0.4-1.6 times on these regions); along the direction it is
// the tissue's (the stereo depth of the reference points is the limit, 1-3 %).
TEST(OnlineRegion, MeasuresTheTissueDisplacementAlongTheDirectionOnRenderedFrames) {
  for (const RegionFigures& f : measure_regions(/*realistic=*/false, /*chosen=*/false)) {
    EXPECT_EQ(f.measured, f.frames);
    EXPECT_LT(f.rms_mm, 0.06);
    EXPECT_NEAR(f.scale, 1.0, 0.04);
  }
}

// With the endoscope's nuisances the session's region is chosen clear of highlights (which slide
// over the tissue and spoil the tracking of a region they touch: 11 and 18 of 40 frames measured
// on two of the fixed regions), the tracker drops the points a highlight or blur spoils and the
// consensus the rest that disagree: every frame is measured, to a few hundredths of a millimetre.
TEST(OnlineRegion, MeasuresTheTissueOnRealisticVideo) {
  const std::vector<RegionFigures> f = measure_regions(/*realistic=*/true, /*chosen=*/true);
  ASSERT_EQ(f.size(), 1u);
  EXPECT_GE(f[0].measured, f[0].frames - 1);
  EXPECT_LT(f[0].rms_mm, 0.08);
  EXPECT_NEAR(f[0].scale, 1.0, 0.05);
}

TEST(OnlineRegion, TrackerNeedsARegion) {
  UpdateRegion u;
  io::StereoCalibration calib;
  EXPECT_THROW(RegionTracker(u, cv::Mat::zeros(10, 10, CV_8U), calib, Eigen::Vector3d::UnitZ()), InvalidArgument);
}
