// Simulated dVRK PSM from the dVRK's own kinematics files: parsing, FK/IK, limits, servo lag.
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>

#include "mcscan/core/error.h"
#include "mcscan/sim/psm.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::sim;
using mcscan::test::IsNearPose;

namespace {

PsmKinematics psm() {
  return load_psm_kinematics(test::shared("data/dvrk/PSM.json").string(),
                             test::shared("data/dvrk/LARGE_NEEDLE_DRIVER_400006.json").string());
}

// Random configuration inside the limits with the tool well inserted past the RCM.
Eigen::VectorXd random_q(const PsmKinematics& k, std::mt19937& rng) {
  Eigen::VectorXd q(k.dof());
  for (int i = 0; i < k.dof(); ++i) {
    const auto& j = k.joints[static_cast<size_t>(i)];
    double lo = j.qmin, hi = j.qmax;
    if (j.type == JointType::Prismatic) lo = 60.0, hi = 220.0;
    else if (i == 3) lo = -3.0, hi = 3.0;  // roll
    else lo = 0.85 * j.qmin, hi = 0.85 * j.qmax;
    q[i] = std::uniform_real_distribution<double>(lo, hi)(rng);
  }
  return q;
}

Eigen::VectorXd working_q(const PsmKinematics& k) {
  Eigen::VectorXd q = Eigen::VectorXd::Zero(k.dof());
  q[0] = 0.1;
  q[1] = -0.2;
  q[2] = 120.0;
  q[4] = 0.2;
  return q;
}

}  // namespace

TEST(PsmKinematics, ParsesTheDvrkFiles) {
  const PsmKinematics k = psm();
  ASSERT_EQ(k.dof(), 6);
  EXPECT_EQ(k.joints[0].name, "yaw");
  EXPECT_EQ(k.joints[2].name, "insertion");
  EXPECT_EQ(k.joints[2].type, JointType::Prismatic);
  EXPECT_NEAR(k.joints[2].offset, -431.8, 1e-9);  // metres -> mm
  EXPECT_NEAR(k.joints[2].qmax, 240.0, 1e-9);
  EXPECT_NEAR(k.joints[3].d_mm, 416.2, 1e-9);
  EXPECT_NEAR(k.joints[5].a_mm, 9.1, 1e-9);
  EXPECT_NEAR(k.joints[0].qmax, 1.588, 1e-12);      // revolute stays in rad
  EXPECT_NEAR(k.tooltip_offset.linear()(0, 1), -1.0, 1e-12);
  EXPECT_NEAR(k.tooltip_offset.translation().norm(), 0.0, 1e-12);
}

TEST(PsmKinematics, StripsCommentsButNotStrings) {
  const std::string s = strip_json_comments("/* head */ {\"a\": \"x//y\", // tail\n \"b\": 2 /* c */}");
  const auto j = nlohmann::json::parse(s);
  EXPECT_EQ(j["a"].get<std::string>(), "x//y");
  EXPECT_EQ(j["b"].get<int>(), 2);
  EXPECT_THROW(strip_json_comments("{ /* open"), InvalidArgument);
}

TEST(PsmKinematics, BadFilesNameTheField) {
  test::TempDir dir;
  const auto arm = (dir / "arm.json").string();
  std::ofstream(arm) << "{ // c\n \"DH\": {\"convention\": \"modified\", \"joints\": [ {\"name\": \"yaw\", \"type\": "
                        "\"revolute\", \"alpha\": 1, \"A\": 0, \"theta\": 0, \"D\": 0, \"qmin\": -1} ]}}";
  try {
    load_psm_kinematics(arm, test::shared("data/dvrk/LARGE_NEEDLE_DRIVER_400006.json").string());
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("DH.joints[0].qmax"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("arm.json"));
  }
  EXPECT_THROW(load_psm_kinematics((dir / "none.json").string(), arm), FileError);
  std::ofstream(arm, std::ios::trunc) << "{ \"DH\": [1, 2 }";
  EXPECT_THROW(load_psm_kinematics(arm, arm), FileError);
  // A corrupt tool file: an unterminated comment is reported with the file's name (issue 15: it
  // said only "json: unterminated /* comment").
  const auto tool = (dir / "tool.json").string();
  std::ofstream(tool) << "{ /* broken\n";
  try {
    load_psm_kinematics(test::shared("data/dvrk/PSM.json").string(), tool);
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("tool.json"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("unterminated /* comment"));
  }
}

// The RCM is the chain's origin: the tool shaft (roll axis) passes through it for every q.
TEST(PsmKinematics, ShaftPassesThroughTheRcm) {
  const PsmKinematics k = psm();
  std::mt19937 rng(3);
  for (int t = 0; t < 100; ++t) {
    const Eigen::VectorXd q = random_q(k, rng);
    const auto f = k.frames(q);
    const Eigen::Vector3d p = f[3].translation(), z = f[3].linear().col(2);
    EXPECT_LT(p.cross(z).norm(), 1e-9);
    // Inserting further moves the wrist along the shaft, away from the RCM.
    Eigen::VectorXd q2 = q;
    q2[2] += 10.0;
    EXPECT_NEAR((k.frames(q2)[3].translation() - p).norm(), 10.0, 1e-9);
  }
}

TEST(PsmKinematics, JacobianMatchesFiniteDifferences) {
  const PsmKinematics k = psm();
  std::mt19937 rng(4);
  const Eigen::VectorXd q = random_q(k, rng);
  const Eigen::MatrixXd J = k.jacobian(q);
  const double h = 1e-6;
  for (int i = 0; i < k.dof(); ++i) {
    Eigen::VectorXd qp = q, qm = q;
    qp[i] += h;
    qm[i] -= h;
    const auto tp = k.forward(qp), tm = k.forward(qm);
    const Eigen::Vector3d dp = (tp.translation() - tm.translation()) / (2 * h);
    const Eigen::AngleAxisd aa(tp.linear() * tm.linear().transpose());
    const Eigen::Vector3d dr = aa.angle() * aa.axis() / (2 * h);
    EXPECT_LT((dp - J.block<3, 1>(0, i)).norm(), 1e-4) << "joint " << i;
    EXPECT_LT((dr - J.block<3, 1>(3, i)).norm(), 1e-6) << "joint " << i;
  }
}

TEST(PsmInverseKinematics, RoundTripsRandomReachablePoses) {
  const PsmKinematics k = psm();
  std::mt19937 rng(5);
  std::normal_distribution<double> n(0.0, 1.0);
  int converged = 0, iterations = 0;
  const int trials = 200;
  for (int t = 0; t < trials; ++t) {
    const Eigen::VectorXd q_true = random_q(k, rng);
    const auto goal = k.forward(q_true);
    // Seed: the true configuration perturbed (a servo step from nearby), or far away every 4th.
    Eigen::VectorXd seed = q_true;
    for (int i = 0; i < k.dof(); ++i) seed[i] += (i == 2 ? 10.0 : 0.15) * n(rng);
    if (t % 4 == 0) seed = k.mid_configuration();
    const IkResult r = inverse_kinematics(k, goal, k.clamp(seed));
    if (!r.converged) continue;
    ++converged;
    iterations += r.iterations;
    EXPECT_TRUE(k.within_limits(r.q));
    EXPECT_THAT(k.forward(r.q), IsNearPose(goal, 1e-5, 1e-3)) << r.message;
  }
  std::printf("IK: %d of %d converged, %.1f iterations on average\n", converged, trials,
              static_cast<double>(iterations) / std::max(converged, 1));
  EXPECT_GE(converged, trials * 97 / 100) << converged << " of " << trials;
}

TEST(PsmInverseKinematics, RespectsJointLimitsOnUnreachableGoals) {
  const PsmKinematics k = psm();
  const Eigen::VectorXd q0 = working_q(k);
  // Beyond the insertion limit along the shaft (240 mm): unreachable.
  Eigen::VectorXd q_far = q0;
  q_far[2] = 300.0;
  const auto goal = k.forward(q_far);
  const IkResult r = inverse_kinematics(k, goal, q0);
  EXPECT_FALSE(r.converged);
  EXPECT_THAT(r.message, ::testing::HasSubstr("not converged"));
  EXPECT_TRUE(k.within_limits(r.q));
  EXPECT_NEAR(r.q[2], 240.0, 1e-6);  // pinned at the limit, as close as it gets
  EXPECT_GT(r.position_error_mm, 50.0);
  EXPECT_THROW(inverse_kinematics(k, goal, Eigen::VectorXd::Zero(3)), InvalidArgument);
}

TEST(SimulatedPsm, FollowsServoCpWithLatencyAndFirstOrderLag) {
  const PsmKinematics k = psm();
  SimulatedPsmOptions o;
  o.latency_s = 0.003;
  o.bandwidth_hz = 10.0;
  o.noise_translation_mm = 0.0;
  o.noise_rotation_rad = 0.0;
  SimulatedPsm arm(k, o, working_q(k));
  const auto start = arm.true_cp();
  geometry::Isometry3d goal = start;
  goal.translation() += Eigen::Vector3d(2.0, -1.0, 1.5);  // 2.7 mm step
  const ServoResult s = arm.servo_cp(goal);
  ASSERT_TRUE(s.accepted) << s.message;
  arm.step(0.002);  // still within the latency: nothing moved
  EXPECT_LT(geometry::translation_error_mm(arm.true_cp(), start), 1e-9);
  arm.step(0.001 + 0.016);  // the goal arrives at 3 ms, then one time constant (1 / (2 pi 10 Hz))
  const double moved = geometry::translation_error_mm(arm.true_cp(), start);
  const double step = (goal.translation() - start.translation()).norm();
  EXPECT_NEAR(moved / step, 1.0 - std::exp(-1.0), 0.08);  // first-order response
  arm.step(0.2);                                           // > 10 time constants
  EXPECT_THAT(arm.true_cp(), IsNearPose(goal, 1e-4, 0.01));
  EXPECT_THAT(arm.setpoint_cp(), IsNearPose(goal, 1e-6, 1e-3));
  EXPECT_NEAR(arm.time_s(), 0.219, 1e-9);
  EXPECT_EQ(s.ik.converged, true);
}

TEST(SimulatedPsm, JointVelocityIsLimited) {
  const PsmKinematics k = psm();
  SimulatedPsmOptions o;
  o.noise_translation_mm = o.noise_rotation_rad = 0.0;
  SimulatedPsm arm(k, o, working_q(k));
  Eigen::VectorXd q_goal = working_q(k);
  q_goal[0] += 1.0;  // 1 rad yaw jump
  arm.servo_jp(q_goal);
  const double q0 = arm.measured_js()[0];
  arm.step(0.103);  // 3 ms latency + 100 ms of motion
  EXPECT_NEAR(arm.measured_js()[0] - q0, 1.5 * 0.1, 0.01);  // at max_joint_velocity 1.5 rad/s
  // Joint goals beyond the limits are clamped; the arm never leaves them.
  Eigen::VectorXd beyond = working_q(k);
  beyond[2] = 1000.0;
  arm.servo_jp(beyond);
  arm.step(5.0);
  EXPECT_TRUE(k.within_limits(arm.measured_js()));
  EXPECT_NEAR(arm.measured_js()[2], 240.0, 1e-6);
}

TEST(SimulatedPsm, RejectsUnreachableAndNonFiniteGoals) {
  const PsmKinematics k = psm();
  SimulatedPsm arm(k, SimulatedPsmOptions{}, working_q(k));
  Eigen::VectorXd q_far = working_q(k);
  q_far[2] = 300.0;
  const auto before = arm.setpoint_js();
  ServoResult r = arm.servo_cp(k.forward(q_far));
  EXPECT_FALSE(r.accepted);
  EXPECT_THAT(r.message, ::testing::HasSubstr("rejected"));
  // Just past the wrist-pitch limit (1 mrad): the closest reachable pose is accepted, at the limit.
  Eigen::VectorXd q_edge = working_q(k);
  q_edge[4] = k.joints[4].qmax + 0.001;
  const ServoResult edge = arm.servo_cp(k.forward(q_edge));
  EXPECT_TRUE(edge.accepted) << edge.message;
  EXPECT_TRUE(k.within_limits(arm.setpoint_js()));
  EXPECT_LE(edge.ik.rotation_error_rad, 0.002);
  arm.servo_jp(before);
  geometry::Isometry3d nan_goal = arm.true_cp();
  nan_goal.translation().x() = std::nan("");
  r = arm.servo_cp(nan_goal);
  EXPECT_FALSE(r.accepted);
  EXPECT_EQ(arm.setpoint_js(), before);  // holds the last accepted goal
  arm.step(0.1);
  EXPECT_TRUE(arm.measured_js().isApprox(before));
  EXPECT_THROW(arm.step(-1.0), InvalidArgument);
  Eigen::VectorXd outside = working_q(k);
  outside[1] = 2.0;
  EXPECT_THROW(SimulatedPsm(k, SimulatedPsmOptions{}, outside), InvalidArgument);
  SimulatedPsmOptions bad;
  bad.latency_s = -1;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

TEST(SimulatedPsm, MeasuredCpNoiseIsSeededWithTheConfiguredSpread) {
  const PsmKinematics k = psm();
  SimulatedPsmOptions o;
  o.noise_translation_mm = 0.1;
  o.noise_rotation_rad = 0.001;
  o.seed = 42;
  SimulatedPsm a(k, o, working_q(k)), b(k, o, working_q(k));
  double sum2 = 0.0, rot2 = 0.0;
  const int n = 2000;
  for (int i = 0; i < n; ++i) {
    a.step(0.001);
    b.step(0.001);
    EXPECT_TRUE(a.measured_cp().isApprox(b.measured_cp(), 0.0));
    const Eigen::Vector3d d = a.measured_cp().translation() - a.true_cp().translation();
    sum2 += d.squaredNorm();
    const double r = geometry::rotation_error_rad(a.measured_cp(), a.true_cp());
    rot2 += r * r;
  }
  EXPECT_NEAR(std::sqrt(sum2 / (3.0 * n)), 0.1, 0.01);
  EXPECT_NEAR(std::sqrt(rot2 / (3.0 * n)), 0.001, 0.0001);
}
