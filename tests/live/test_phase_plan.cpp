// The plan phase (live/src/phase_plan.cpp) on a simulated scene: the learned motion and the
// reference pair from the session's own learn phase, the plan checked against the CT tumour.
#include <algorithm>

#include "mcscan/live/phases.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;

namespace {

/// The CT tumour's elevation span [lo, hi] (mm) in a waypoint's transducer frame, at the tissue
/// position of the reference image the plan was made on.
std::pair<double, double> elevation_span(const planning::Waypoint& w, const SessionInputs& in, const motion::MotionFit& mf) {
  const Eigen::Vector3d shift = (mf.fit.model.at_frame(0.0) - mf.fit.model.z0_mm) * mf.pca.direction_cam;
  const Eigen::Isometry3d d_from_cam = w.cam_from_transducer_goal.inverse();
  double lo = 1e18, hi = -1e18;
  for (const auto& v : in.ct_in_cam->vertices) {
    const double e = (d_from_cam * (v + shift)).y();
    lo = std::min(lo, e), hi = std::max(hi, e);
  }
  return {lo, hi};
}

}  // namespace

// phantom2, motion along y (evaluation/paper.yaml's t2-phantom2-p1-y): the region lies on the
// dome's upper slope, where the marker leaves the image top near the line's upper end and, at the
// hover pose, already inside the tumour. The plan used to start there (waypoints 14-30 of 30:
// the sweep began inside the tumour, location error 3.1 mm); it must start beyond the tumour
// and cross it (the line from its lower end, 0-24 of 30), saying what it leaves out (the last
// 1 mm of the margin beyond the tumour).
TEST(PlanPhase, ThePhantom2AxisYSweepStartsBeforeTheTumourAndCrossesIt) {
  test::TempDir dir;
  SessionConfig c = test::short_session_config(dir.path(), 40.0);  // the default length
  c.scene.variant = 2;
  c.scene.profile = 1;
  c.scene.seed = 1;
  c.scene.axis = sim::Axis::Y;
  c.learn_s = 12.0;
  SimSetup sim = make_sim_setup(c);
  ASSERT_TRUE(sim.inputs.ct_in_cam.has_value());
  SessionMetrics m;
  SessionContext ctx{c, sim.inputs, sim.backends(/*with_truth=*/false), dir.path(), m};
  ctx.fps = sim.camera->fps();
  const LearnResult learned = learn_motion(ctx);
  ASSERT_FALSE(learned.stop.has_value()) << learned.stop->reason;
  const PlanResult r = plan_scan(ctx, learned);
  ASSERT_FALSE(r.stop.has_value()) << r.stop->reason;
  const auto& w = r.plan.waypoints;
  ASSERT_GE(w.size(), 2u);

  // The first image plane lies wholly before the tumour (the sweep starts outside it) ...
  const auto [lo0, hi0] = elevation_span(w.front(), sim.inputs, learned.fit);
  EXPECT_TRUE(lo0 > 0.0 || hi0 < 0.0) << "the sweep starts inside the tumour: its elevation span at the first waypoint is ["
                                       << lo0 << ", " << hi0 << "] mm";
  // ... and the sweep crosses at least 85 % of its extent along the line (the tumour's middle
  // waypoint's frame: planes within 5 deg of parallel).
  const planning::Waypoint& mid = w[w.size() / 2];
  const auto [lo, hi] = elevation_span(mid, sim.inputs, learned.fit);
  const Eigen::Isometry3d mid_from_cam = mid.cam_from_transducer_goal.inverse();
  const double y0 = (mid_from_cam * w.front().cam_from_transducer_goal.translation()).y();
  const double y1 = (mid_from_cam * w.back().cam_from_transducer_goal.translation()).y();
  const double covered = std::max(0.0, std::min(std::max(y0, y1), hi) - std::max(std::min(y0, y1), lo));
  EXPECT_GE(covered / (hi - lo), 0.85) << "swept " << covered << " of the tumour's " << hi - lo << " mm along the line";

  // What the plan leaves out of the tumour-crossing path is measured, in the metrics, and warned
  // about when it is more than a quarter millimetre.
  EXPECT_GT(r.tumour_crossing_mm, 12.0);  // the tumour is 11.5 mm across, plus 1 mm each side
  EXPECT_LT(r.tumour_dropped_mm, 1.5);  // 2.0 with the +-b in-view test alone
  EXPECT_DOUBLE_EQ(m.plan_tumour_crossing_mm, r.tumour_crossing_mm);
  EXPECT_DOUBLE_EQ(m.plan_tumour_dropped_mm, r.tumour_dropped_mm);
  const bool warned = std::any_of(m.warnings.begin(), m.warnings.end(),
                                  [](const std::string& s) { return s.find("tumour-crossing path") != std::string::npos; });
  EXPECT_EQ(warned, r.tumour_dropped_mm > 0.25);
}
