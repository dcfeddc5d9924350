// The CRTK robot back-end against `mcscan serve sim-dvrk` on a real rosmaster.
#include <gtest/gtest.h>

#include <atomic>
#include <algorithm>
#include <csignal>
#include <cstdio>

#include "mcscan/live/session_clock.h"
#include "middleware.h"

namespace mcscan::test {
namespace {

// Tests not about the watchdog relax it to 0.5 s: on the loaded CI machine a starved server can
// miss the default 50 ms (which then holds the arm, correctly, and fails an unrelated test).
live::CrtkOptions crtk() {
  live::CrtkOptions o;
  o.connect_timeout_s = 20.0;
  o.watchdog_s = 0.5;
  return o;
}

TEST(CrtkRobot, ReadsMeasuredCpInMillimetresOnTheSessionClock) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto robot = live::make_crtk_robot(crtk());
  EXPECT_EQ(robot->not_ready_reason(), "");
  const live::RobotState s = robot->measured_cp();
  ASSERT_TRUE(s.valid) << robot->stop_reason();
  // The PSM tool tip a few hundred mm from its base frame (mm, not m), a proper rotation.
  EXPECT_GT(s.base_from_ee.translation().norm(), 20.0);
  EXPECT_LT(s.base_from_ee.translation().norm(), 1000.0);
  EXPECT_NEAR(s.base_from_ee.linear().determinant(), 1.0, 1e-9);
  EXPECT_NEAR(s.t_s, live::session_now_s(), 0.1);
}

TEST(CrtkRobot, ServoCpMovesTheServedArm) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto robot = live::make_crtk_robot(crtk());
  ASSERT_EQ(robot->not_ready_reason(), "");
  const Eigen::Isometry3d start = robot->measured_cp().base_from_ee;
  Eigen::Isometry3d goal = start;
  goal.translation() += Eigen::Vector3d(3.0, -2.0, 2.0);  // 4.1 mm
  // Small steps at 100 Hz over 1 s, as the session sends them, then 0.5 s to settle.
  for (int i = 1; i <= 150; ++i) {
    Eigen::Isometry3d g = start;
    g.translation() += std::min(1.0, i / 100.0) * (goal.translation() - start.translation());
    robot->servo_cp(g);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  const live::RobotState s = robot->measured_cp();
  ASSERT_TRUE(s.valid) << robot->stop_reason();
  EXPECT_LT((s.base_from_ee.translation() - goal.translation()).norm(), 0.5)
      << "moved " << (s.base_from_ee.translation() - start.translation()).transpose();
  EXPECT_TRUE(sim.child().wait_line("servo_cp received", 1.0).has_value());
}

TEST(CrtkRobot, DryRunPublishesNothingOnServoCp) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  live::CrtkOptions o = crtk();
  o.dry_run = true;
  auto robot = live::make_crtk_robot(o);
  const Eigen::Isometry3d start = robot->measured_cp().base_from_ee;
  Eigen::Isometry3d goal = start;
  goal.translation().x() += 3.0;
  for (int i = 0; i < 50; ++i) {
    robot->servo_cp(goal);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_LT((robot->measured_cp().base_from_ee.translation() - start.translation()).norm(), 0.5);
  EXPECT_FALSE(sim.child().wait_line("servo_cp received", 0.3).has_value());
}

TEST(CrtkRobot, RefusesToStartUnlessEnabledAndHomed) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim({"--start-disabled"});
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto robot = live::make_crtk_robot(crtk());
  EXPECT_NE(robot->not_ready_reason().find("not ENABLED"), std::string::npos) << robot->not_ready_reason();
}

TEST(CrtkRobot, DroppedMeasuredCpHoldsWithin100ms) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  live::CrtkOptions o = crtk();
  o.watchdog_s = live::CrtkOptions{}.watchdog_s;  // the default, 50 ms
  auto robot = live::make_crtk_robot(o);
  ASSERT_TRUE(robot->measured_cp().valid) << robot->stop_reason();
  sim.child().write_line("drop-measured-cp");
  const auto fault = sim.child().wait_line("fault drop-measured-cp", 2.0);
  ASSERT_TRUE(fault.has_value()) << sim.child().log();
  const auto hold = sim.child().wait_line("hold received", 2.0);
  ASSERT_TRUE(hold.has_value()) << sim.child().log();
  const double latency_ms = 1000.0 * (event_time(*hold) - event_time(*fault));
  RecordProperty("hold_latency_ms", std::to_string(latency_ms));
  std::printf("measured_cp dropped -> hold received by the arm: %.1f ms (watchdog 50 ms)\n", latency_ms);
  EXPECT_LT(latency_ms, 100.0);
  EXPECT_GE(latency_ms, 40.0);  // the watchdog (50 ms) and not something else
  EXPECT_FALSE(robot->measured_cp().valid);
  EXPECT_NE(robot->stop_reason().find("measured_cp is"), std::string::npos) << robot->stop_reason();
}

TEST(CrtkRobot, DisabledArmStopsWithAReason) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto robot = live::make_crtk_robot(crtk());
  sim.child().write_line("disable-arm");
  ASSERT_TRUE(sim.child().wait_line("hold received", 2.0).has_value()) << sim.child().log();
  EXPECT_NE(robot->stop_reason().find("left ENABLED"), std::string::npos) << robot->stop_reason();
}

// The transport floor of the closed loop on the served simulator: a stereo pair's stamp to the
// servo_cp publish that answers it, with no processing in between (figures printed; docs/live.md).
TEST(CrtkRobot, CameraStampToServoCpLatency) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_BACKEND("ros");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  auto robot = live::make_crtk_robot(crtk());
  live::RosCameraOptions co;
  co.connect_timeout_s = 10.0;
  auto cam = live::make_ros_stereo(co);
  std::vector<double> ms;
  live::StereoFrame f;
  for (int i = 0; i < 55; ++i) {
    ASSERT_TRUE(cam->grab(f, true)) << cam->stop_reason();
    robot->servo_cp(robot->measured_cp().base_from_ee);
    if (i >= 5) ms.push_back(1000.0 * (live::session_now_s() - f.t_s));  // after the queued ones
  }
  std::sort(ms.begin(), ms.end());
  const double p50 = ms[ms.size() / 2], p99 = ms[ms.size() * 99 / 100], max = ms.back();
  std::printf("camera stamp -> servo_cp publish (stereo 720x576 bgr8 over ROS): p50 %.2f ms, p99 %.2f ms, max %.2f ms\n", p50, p99, max);
  RecordProperty("latency_p50_ms", std::to_string(p50));
  RecordProperty("latency_p99_ms", std::to_string(p99));
  EXPECT_GT(p50, 0.0);  // a stamp after its publish would be a clock mix-up
  // The served camera's own stamp -> publish delay (render time), included in the figures above.
  sim.child().stop(SIGINT, 10.0);
  if (const auto line = sim.child().wait_line("camera:", 1.0)) std::printf("%s\n", line->c_str());
}

// SIGINT -> hold, in a real process: this test binary re-run as a child (env MCSCAN_HW_CHILD)
// that servos the arm until SIGINT, then lets the back-end go (its destructor sends the hold).
std::atomic<bool> g_child_stop{false};
extern "C" void child_sigint(int) { g_child_stop = true; }

TEST(CrtkRobot, SigintChild) {
  if (!std::getenv("MCSCAN_HW_CHILD")) GTEST_SKIP() << "the child process of CrtkRobot.SigintEndsWithAHold";
  std::signal(SIGINT, child_sigint);
  auto robot = live::make_crtk_robot(crtk());
  while (!g_child_stop) {
    robot->servo_cp(robot->measured_cp().base_from_ee);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

TEST(CrtkRobot, SigintEndsWithAHold) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_MASTER();
  SimDvrk sim;
  ASSERT_TRUE(sim.ready()) << sim.child().log();
  const std::string self = std::filesystem::read_symlink("/proc/self/exe").string();
  Child client({self, "--gtest_filter=CrtkRobot.SigintChild"}, {"MCSCAN_HW_CHILD=1"});
  ASSERT_TRUE(sim.child().wait_line("servo_cp received", 30.0).has_value()) << sim.child().log();
  EXPECT_EQ(client.stop(SIGINT, 10.0), 0);
  EXPECT_TRUE(sim.child().wait_line("hold received", 2.0).has_value()) << sim.child().log();
}

}  // namespace
}  // namespace mcscan::test
