// Visual servoing (Eq. (2)-(4)) and the safety filter.
#include <cmath>
#include <deque>
#include <random>

#include "mcscan/control/safety.h"
#include "mcscan/control/visual_servo.h"
#include "mcscan/core/error.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::control;
using geometry::Isometry3d;
using mcscan::test::IsNearPose;

namespace {

// Camera above the PSM's workspace looking down -z of the base (x right, y down, z forward).
Isometry3d base_from_cam() {
  Isometry3d t = Isometry3d::Identity();
  t.linear() << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  t.translation() = Eigen::Vector3d(30.0, 0.0, -20.0);
  return geometry::orthonormalized(geometry::make_isometry(Eigen::Vector3d(0.05, -0.1, 0.02), Eigen::Vector3d::Zero()) * t);
}
Isometry3d ee_from_marker() { return geometry::make_isometry(Eigen::Vector3d(0.1, 0.2, 0.3), Eigen::Vector3d(5, 0, 12)); }
Isometry3d marker_from_transducer() {
  return geometry::make_isometry(Eigen::Vector3d(0.0, 0.4, -0.2), Eigen::Vector3d(0, -6, -20));
}

CompensationModel model(int profile) {
  CompensationModel m;
  m.model = motion::paper_profile(profile);
  m.model.phi_rad = 0.3;
  m.direction_cam = Eigen::Vector3d(0.3, 0.8, 0.5).normalized();
  return m;
}

ServoOptions servo_options(bool compensation) {
  ServoOptions o;
  o.ee_from_marker = ee_from_marker();
  o.marker_from_transducer = marker_from_transducer();
  o.compensation = compensation;
  o.gain = 1.0;
  o.rotation_gain = 1.0;
  o.max_step_mm = 10.0;
  o.max_step_rad = 0.2;
  return o;
}

// Kinematic loop with a perfect robot (reaches the goal by the next frame) and a perfect camera:
// max distance between the marker and the planned goal carried by the tissue, over 300 frames.
double perfect_loop_error(bool compensation, int profile) {
  const CompensationModel m = model(profile);
  const VisualServo servo(servo_options(compensation), compensation ? std::optional(m) : std::nullopt);
  const Isometry3d cam_from_base = base_from_cam().inverse();
  const Isometry3d goal_ref = geometry::make_isometry(Eigen::Vector3d(M_PI, 0.1, 0.0), Eigen::Vector3d(2, 4, 95));
  Isometry3d base_from_ee = base_from_cam() * goal_ref * ee_from_marker().inverse();
  double worst = 0.0;
  for (int t = 0; t < 300; ++t) {
    ServoInput in;
    in.base_from_ee = base_from_ee;
    in.cam_from_marker = cam_from_base * base_from_ee * ee_from_marker();
    in.cam_from_marker_goal = goal_ref;
    in.t_frames = t;
    const Eigen::Vector3d x = m.tissue_offset_in_cam(t) - m.tissue_offset_in_cam(0);
    const Isometry3d carried = geometry::make_translation(x) * goal_ref;
    worst = std::max(worst, geometry::translation_error_mm(in.cam_from_marker, carried));
    EXPECT_LT(geometry::rotation_error_rad(in.cam_from_marker, carried), 1e-9);
    base_from_ee = servo.compute(in).base_from_ee_goal;  // perfect robot
  }
  return worst;
}

}  // namespace

TEST(CompensationModel, TissueOffsetIsModelAlongThePcaDirection) {
  const CompensationModel m = model(3);
  for (double t : {0.0, 10.0, 33.3, 124.0}) {
    const Eigen::Vector3d x = m.tissue_offset_in_cam(t);
    EXPECT_NEAR(x.dot(m.direction_cam), m.model.at_frame(t), 1e-12);
    EXPECT_NEAR(x.cross(m.direction_cam).norm(), 0.0, 1e-12);
  }
  CompensationModel bad = m;
  bad.direction_cam = Eigen::Vector3d(1, 1, 0);
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

// Eq. (4) moves the marker by exactly dx in the camera frame, without rotating it.
TEST(VisualServo, CompensationTermIsTheSurfaceMotionInTheMarkerFrame) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int k = 0; k < 50; ++k) {
    const Isometry3d cam_from_marker =
        geometry::make_isometry(Eigen::Vector3d(n(rng), n(rng), n(rng)), Eigen::Vector3d(n(rng), n(rng), 90 + n(rng)));
    const Isometry3d m_from_d = geometry::make_isometry(Eigen::Vector3d(n(rng), n(rng), n(rng)), 10 * Eigen::Vector3d(n(rng), n(rng), n(rng)));
    const Eigen::Vector3d dx(n(rng), n(rng), n(rng));
    const Isometry3d comp = compensation_term(cam_from_marker, m_from_d, dx);
    EXPECT_LT(Eigen::AngleAxisd(comp.linear()).angle(), 1e-9);
    EXPECT_THAT(Isometry3d(cam_from_marker * comp), IsNearPose(Isometry3d(geometry::make_translation(dx) * cam_from_marker), 1e-9, 1e-9));
  }
}

// A tissue moving with a known model is followed exactly with a perfect model (and robot).
TEST(VisualServo, PerfectModelFollowsTheTissueExactly) {
  for (int profile : {1, 2, 3}) {
    const double with = perfect_loop_error(true, profile);
    const double without = perfect_loop_error(false, profile);
    EXPECT_LT(with, 1e-9) << "profile " << profile;
    // Without compensation the marker stays on the reference plan while the tissue moves.
    EXPECT_GT(without, 0.5 * motion::paper_profile(profile).b_mm) << "profile " << profile;
  }
}

// The online phase update (§2.1) swaps the model during the scan: a drifted phase leaves a residual
// error that disappears once the corrected model is set.
TEST(VisualServo, SetModelAppliesTheOnlinePhaseUpdate) {
  const CompensationModel truth = model(2);
  CompensationModel drifted = truth;
  drifted.model.phi_rad += 0.25;
  VisualServo servo(servo_options(true), drifted);
  const Isometry3d cam_from_base = base_from_cam().inverse();
  const Isometry3d goal_ref = geometry::make_isometry(Eigen::Vector3d(M_PI, 0.1, 0.0), Eigen::Vector3d(2, 4, 95));
  // The plan was made at frame 0 with the tissue at truth's x_0; the goal is carried by truth.
  Isometry3d base_from_ee = base_from_cam() * goal_ref * ee_from_marker().inverse();
  double worst_before = 0.0, worst_after = 0.0;
  for (int t = 0; t < 400; ++t) {
    if (t == 200) servo.set_model(truth.model);
    ServoInput in;
    in.base_from_ee = base_from_ee;
    in.cam_from_marker = cam_from_base * base_from_ee * ee_from_marker();
    // The camera sees the marker on the true tissue: the plan is carried by the true motion.
    const Eigen::Vector3d x = truth.tissue_offset_in_cam(t) - truth.tissue_offset_in_cam(0);
    in.cam_from_marker_goal = goal_ref;
    in.t_frames = t;
    const double err = geometry::translation_error_mm(in.cam_from_marker, Isometry3d(geometry::make_translation(x) * goal_ref));
    if (t > 10 && t < 200) worst_before = std::max(worst_before, err);
    if (t > 201) worst_after = std::max(worst_after, err);
    base_from_ee = servo.compute(in).base_from_ee_goal;
  }
  EXPECT_GT(worst_before, 0.5);
  EXPECT_LT(worst_after, 1e-9);
  EXPECT_THROW(servo.set_model(motion::BreathingModel{0, 1, 0.5, 0, 3, 25}), InvalidArgument);  // tau <= 1
  VisualServo no_comp(servo_options(false), std::nullopt);
  EXPECT_THROW(no_comp.set_model(truth.model), InvalidArgument);
}

// Issue 13: a measured tissue displacement (and dx) given with the input replaces the model's: a
// wrong model (phase 0.25 rad off) is followed exactly when the measurement carries the goal, and
// non-finite overrides are refused.
TEST(VisualServo, MeasuredTissueDisplacementCarriesTheGoalInsteadOfTheModel) {
  const CompensationModel truth = model(2);
  CompensationModel drifted = truth;
  drifted.model.phi_rad += 0.25;
  const VisualServo servo(servo_options(true), drifted);
  const Isometry3d cam_from_base = base_from_cam().inverse();
  const Isometry3d goal_ref = geometry::make_isometry(Eigen::Vector3d(M_PI, 0.1, 0.0), Eigen::Vector3d(2, 4, 95));
  for (const bool measured : {false, true}) {
    Isometry3d base_from_ee = base_from_cam() * goal_ref * ee_from_marker().inverse();
    double worst = 0.0;
    for (int t = 0; t < 300; ++t) {
      ServoInput in;
      in.base_from_ee = base_from_ee;
      in.cam_from_marker = cam_from_base * base_from_ee * ee_from_marker();
      in.cam_from_marker_goal = goal_ref;
      in.t_frames = t;
      const Eigen::Vector3d x = truth.tissue_offset_in_cam(t) - truth.tissue_offset_in_cam(0);
      if (measured) {
        in.tissue_now_cam = x;
        in.dx_cam = truth.tissue_offset_in_cam(t + 1.0) - truth.tissue_offset_in_cam(t);
      }
      const ServoOutput out = servo.compute(in);
      worst = std::max(worst, geometry::translation_error_mm(in.cam_from_marker, Isometry3d(geometry::make_translation(x) * goal_ref)));
      if (measured) {
        EXPECT_LT((out.dx_cam - *in.dx_cam).norm(), 1e-12);
      }
      base_from_ee = out.base_from_ee_goal;  // perfect robot
    }
    if (measured) {
      EXPECT_LT(worst, 1e-9);
    } else {
      EXPECT_GT(worst, 0.5);
    }
  }
  ServoInput bad;
  bad.cam_from_marker_goal = goal_ref;
  bad.tissue_now_cam = Eigen::Vector3d(NAN, 0, 0);
  EXPECT_THROW(servo.compute(bad), InvalidArgument);
  bad.tissue_now_cam.reset();
  bad.dx_cam = Eigen::Vector3d(0, INFINITY, 0);
  EXPECT_THROW(servo.compute(bad), InvalidArgument);
}

TEST(VisualServo, ScanTermConvergesWithGainAndIsClamped) {
  ServoOptions o = servo_options(false);
  o.gain = 0.5;
  o.max_step_mm = 1.0;
  const VisualServo servo(o, std::nullopt);
  const Isometry3d cam_from_base = base_from_cam().inverse();
  const Isometry3d goal = geometry::make_isometry(Eigen::Vector3d(M_PI, 0.0, 0.1), Eigen::Vector3d(0, 0, 90));
  Isometry3d base_from_ee = base_from_cam() * geometry::make_translation(Eigen::Vector3d(4, -3, 0)) * goal * ee_from_marker().inverse();
  double previous = 1e9;
  int clamped = 0;
  for (int k = 0; k < 30; ++k) {
    ServoInput in;
    in.base_from_ee = base_from_ee;
    in.cam_from_marker = cam_from_base * base_from_ee * ee_from_marker();
    in.cam_from_marker_goal = goal;
    const ServoOutput out = servo.compute(in);
    EXPECT_LE(out.scan_error_mm, previous + 1e-12);
    EXPECT_LE(out.marker_from_marker_goal_scan.translation().norm(), 1.0 + 1e-12);
    clamped += out.step_clamped ? 1 : 0;
    previous = out.scan_error_mm;
    base_from_ee = out.base_from_ee_goal;
  }
  EXPECT_GE(clamped, 3);       // 5 mm away: the first steps hit max_step_mm
  EXPECT_LT(previous, 1e-3);   // then geometric convergence at gain 0.5
  EXPECT_THROW(VisualServo(servo_options(true), std::nullopt), InvalidArgument);
  ServoOptions bad = servo_options(false);
  bad.gain = 0.0;
  EXPECT_THROW(bad.validate(), InvalidArgument);
  bad = servo_options(false);
  bad.rotation_gain = 1.5;
  EXPECT_THROW(bad.validate(), InvalidArgument);
  ServoInput nan_in;
  nan_in.cam_from_marker.translation().x() = NAN;
  EXPECT_THROW(servo.compute(nan_in), InvalidArgument);
}

// Translation and rotation gains act separately on the scan term (marker frame).
TEST(VisualServo, SeparateTranslationAndRotationGains) {
  ServoOptions o = servo_options(false);
  o.gain = 0.5;
  o.rotation_gain = 0.25;
  const VisualServo servo(o, std::nullopt);
  ServoInput in;
  in.cam_from_marker = geometry::make_isometry(Eigen::Vector3d(M_PI, 0, 0), Eigen::Vector3d(0, 0, 90));
  const Isometry3d rel = geometry::make_isometry(Eigen::Vector3d(0, 0.04, 0), Eigen::Vector3d(0.8, -0.4, 0.2));
  in.cam_from_marker_goal = in.cam_from_marker * rel;
  const ServoOutput out = servo.compute(in);
  EXPECT_NEAR((out.marker_from_marker_goal_scan.translation() - 0.5 * rel.translation()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(Eigen::AngleAxisd(out.marker_from_marker_goal_scan.linear()).angle(), 0.01, 1e-12);
  EXPECT_NEAR(out.scan_error_rad, 0.04, 1e-12);
  EXPECT_FALSE(out.step_clamped);
}

// Closed loop at 25 Hz with a lagging robot (3 ms latency, 10 Hz first-order Cartesian bandwidth
// at a 1 kHz servo rate, measured_cp noise; the control suite links only the control module, so the
// plant is modelled here the way sim::SimulatedPsm follows servo_cp) and noisy tracking:
// compensation reduces the error of the planned pose on the moving tissue.
namespace {
struct LaggingRobot {
  Isometry3d pose, goal;
  std::deque<std::pair<double, Isometry3d>> pending;
  double t = 0.0;
  void servo_cp(const Isometry3d& g) { pending.emplace_back(t + 0.003, g); }
  void step(double dt) {
    for (int k = 0; k < static_cast<int>(std::lround(dt / 0.001)); ++k) {
      t += 0.001;
      while (!pending.empty() && pending.front().first <= t + 1e-12) goal = pending.front().second, pending.pop_front();
      pose = geometry::interpolate(pose, goal, 2.0 * M_PI * 10.0 * 0.001);
    }
  }
};
}  // namespace

TEST(VisualServo, ClosedLoopWithLaggingRobotAndNoise) {
  auto run = [&](bool compensation) {
    LaggingRobot arm;
    arm.pose = arm.goal = geometry::make_isometry(Eigen::Vector3d(M_PI, 0, 0), Eigen::Vector3d(10, 5, -120));
    const CompensationModel m = model(3);  // tau 125 frames, b 5 mm
    ServoOptions so = servo_options(compensation);
    so.gain = 0.6;
    so.rotation_gain = 0.6;
    so.lookahead_frames = 1.0 + (0.003 + 1.0 / (2 * M_PI * 10.0)) * 25.0;
    const VisualServo servo(so, compensation ? std::optional(m) : std::nullopt);
    SafetyFilter safety(SafetyOptions{});
    const Isometry3d cam_from_base = base_from_cam().inverse();
    const Isometry3d goal_ref =
        geometry::make_translation(Eigen::Vector3d(1.0, -1.0, 0.5)) * cam_from_base * arm.pose * ee_from_marker();
    std::mt19937 rng(2);
    std::normal_distribution<double> noise(0.0, 0.05);  // tracking and robot noise (mm)
    double sum2 = 0.0;
    int n = 0;
    for (int f = 0; f < 500; ++f) {
      const double t_s = f / 25.0;
      ServoInput in;
      in.base_from_ee = geometry::make_translation(Eigen::Vector3d(noise(rng), noise(rng), noise(rng))) * arm.pose;
      in.cam_from_marker = geometry::make_translation(Eigen::Vector3d(noise(rng), noise(rng), noise(rng))) *
                           cam_from_base * arm.pose * ee_from_marker();
      in.cam_from_marker_goal = goal_ref;
      in.t_frames = f;
      const Eigen::Vector3d x = m.tissue_offset_in_cam(f) - m.tissue_offset_in_cam(0);
      const double err =
          ((cam_from_base * arm.pose * ee_from_marker()).translation() - (x + goal_ref.translation())).norm();
      if (f >= 125) sum2 += err * err, ++n;
      const ServoOutput out = servo.compute(in);
      SafetyInput s;
      s.base_from_ee_goal = out.base_from_ee_goal;
      s.base_from_ee = in.base_from_ee;
      s.now_s = t_s;
      s.measurement_time_s = t_s;
      const SafetyDecision d = safety.filter(s);
      EXPECT_NE(d.action, SafetyAction::Hold) << d.message;
      if (d.send) arm.servo_cp(d.command);
      arm.step(1.0 / 25.0);
    }
    return std::sqrt(sum2 / n);
  };
  const double rms_with = run(true), rms_without = run(false);
  std::printf("closed loop, profile 3: tracking RMS %.3f mm with compensation, %.3f mm without\n", rms_with,
              rms_without);
  EXPECT_LT(rms_with, 0.5);
  EXPECT_GT(rms_without, 3.0 * rms_with);
}

// ----------------------------------------------------------------------------------------------
namespace {
Isometry3d tool_pose(double x, double y, double z) {
  Isometry3d t = Isometry3d::Identity();
  t.linear() = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();
  t.translation() = Eigen::Vector3d(x, y, z);
  return t;
}
SafetyInput input(const Isometry3d& goal, const Isometry3d& measured, double now) {
  SafetyInput in;
  in.base_from_ee_goal = goal;
  in.base_from_ee = measured;
  in.now_s = now;
  in.measurement_time_s = now;
  return in;
}
}  // namespace

TEST(SafetyFilter, PassesSmallCommands) {
  SafetyFilter f(SafetyOptions{});
  const auto d = f.filter(input(tool_pose(0, 0, -100.5), tool_pose(0, 0, -100), 0.0));
  EXPECT_EQ(d.action, SafetyAction::Pass);
  EXPECT_TRUE(d.send);
  EXPECT_EQ(d.message, "ok");
  EXPECT_THAT(d.command, IsNearPose(tool_pose(0, 0, -100.5), 1e-12, 1e-12));
}

TEST(SafetyFilter, ClampsToTheWorkspaceBox) {
  SafetyOptions o;
  o.max_linear_speed_mm_s = 1e6;
  SafetyFilter f(o);
  const auto d = f.filter(input(tool_pose(150, -20, -10), tool_pose(90, -20, -30), 0.0));
  EXPECT_EQ(d.action, SafetyAction::Clamped);
  EXPECT_TRUE(d.workspace_clamped);
  EXPECT_NEAR(d.command.translation().x(), 100.0, 1e-12);
  EXPECT_NEAR(d.command.translation().z(), -20.0, 1e-12);
  EXPECT_NEAR(d.command.translation().y(), -20.0, 1e-12);
}

TEST(SafetyFilter, LimitsLinearAndAngularSpeed) {
  SafetyFilter f(SafetyOptions{});  // 40 mm/s, 0.8 rad/s
  EXPECT_EQ(f.filter(input(tool_pose(0, 0, -100), tool_pose(0, 0, -100), 0.0)).action, SafetyAction::Pass);
  // 20 mm in 40 ms (500 mm/s): clamped to 1.6 mm.
  auto d = f.filter(input(tool_pose(20, 0, -100), tool_pose(0, 0, -100), 0.04));
  EXPECT_TRUE(d.linear_speed_clamped);
  EXPECT_NEAR(d.command.translation().x(), 1.6, 1e-9);
  // 0.5 rad in 40 ms: clamped to 0.032 rad about the same axis.
  Isometry3d turned = d.command;
  turned.linear() = Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitZ()).toRotationMatrix() * turned.linear();
  const Isometry3d before = d.command;
  d = f.filter(input(turned, before, 0.08));
  EXPECT_TRUE(d.angular_speed_clamped);
  EXPECT_NEAR(geometry::rotation_error_rad(d.command, before), 0.032, 1e-9);
  // A stalled loop (10 s gap) cannot release a big jump: dt is capped at max_step_interval_s.
  d = f.filter(input(tool_pose(50, 0, -100), d.command, 10.08));
  EXPECT_TRUE(d.linear_speed_clamped);
  EXPECT_LE((d.command.translation() - before.translation()).norm(), 40.0 * 0.1 + 1e-9);
}

TEST(SafetyFilter, NonFiniteGoalsNeverReachTheRobot) {
  SafetyFilter f(SafetyOptions{});
  const Isometry3d measured = tool_pose(1, 2, -100);
  ASSERT_TRUE(f.filter(input(measured, measured, 0.0)).send);
  for (double bad : {std::nan(""), HUGE_VAL, -HUGE_VAL}) {
    Isometry3d goal = measured;
    goal.translation().y() = bad;
    auto d = f.filter(input(goal, measured, 0.04));
    EXPECT_EQ(d.action, SafetyAction::Hold);
    EXPECT_TRUE(d.non_finite);
    EXPECT_TRUE(geometry::is_finite(d.command));
    EXPECT_THAT(d.command, IsNearPose(measured, 1e-12, 1e-12));  // holds the last command
    goal = measured;
    goal.linear()(1, 1) = bad;
    d = f.filter(input(goal, measured, 0.08));
    EXPECT_TRUE(d.non_finite);
    EXPECT_TRUE(geometry::is_finite(d.command));
  }
  // Non-finite time is rejected too; with nothing finite at all nothing is sent.
  SafetyFilter fresh(SafetyOptions{});
  Isometry3d nan_pose = measured;
  nan_pose.translation().x() = NAN;
  auto d = fresh.filter(input(nan_pose, nan_pose, 0.0));
  EXPECT_FALSE(d.send);
  d = fresh.filter(input(measured, measured, NAN));
  EXPECT_EQ(d.action, SafetyAction::Hold);
}

TEST(SafetyFilter, HoldsWhenTheMarkerIsLostTooLong) {
  SafetyOptions o;
  o.max_lost_frames = 3;
  SafetyFilter f(o);
  const Isometry3d p0 = tool_pose(0, 0, -100);
  ASSERT_EQ(f.filter(input(p0, p0, 0.0)).action, SafetyAction::Pass);
  for (int k = 1; k <= 5; ++k) {
    SafetyInput in = input(tool_pose(0.1 * k, 0, -100), p0, 0.04 * k);
    in.marker_found = false;
    const auto d = f.filter(in);
    EXPECT_EQ(f.lost_frames(), k);
    if (k <= 3) {
      EXPECT_NE(d.action, SafetyAction::Hold) << "frame " << k;  // compensation may continue briefly
    } else {
      EXPECT_EQ(d.action, SafetyAction::Hold) << "frame " << k;
      EXPECT_TRUE(d.marker_lost);
      EXPECT_THAT(d.message, ::testing::HasSubstr("marker lost"));
      EXPECT_NEAR(d.command.translation().x(), 0.3, 1e-12);  // the last passed command
    }
  }
  // Seen again: moves on.
  const auto d = f.filter(input(tool_pose(0.4, 0, -100), p0, 0.24));
  EXPECT_EQ(f.lost_frames(), 0);
  EXPECT_EQ(d.action, SafetyAction::Pass);
}

TEST(SafetyFilter, WatchdogHoldsOnStaleMeasurements) {
  SafetyFilter f(SafetyOptions{});  // 30 ms
  const Isometry3d p0 = tool_pose(0, 0, -100);
  ASSERT_EQ(f.filter(input(p0, p0, 0.0)).action, SafetyAction::Pass);
  SafetyInput in = input(tool_pose(0.5, 0, -100), p0, 0.04);
  in.measurement_time_s = 0.04 - 0.029;
  EXPECT_EQ(f.filter(in).action, SafetyAction::Pass);
  in = input(tool_pose(1.0, 0, -100), p0, 0.08);
  in.measurement_time_s = 0.08 - 0.031;
  const auto d = f.filter(in);
  EXPECT_EQ(d.action, SafetyAction::Hold);
  EXPECT_TRUE(d.stale);
  EXPECT_NEAR(d.command.translation().x(), 0.5, 1e-12);
  SafetyOptions bad;
  bad.watchdog_s = 0;
  EXPECT_THROW(SafetyFilter{bad}, InvalidArgument);
  bad = SafetyOptions{};
  bad.workspace_max_mm.x() = -200;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}
