// End to end through the real middleware: `mcscan live --robot crtk --camera ros --ultrasound igtl`
// against `mcscan serve sim-dvrk` on a real rosmaster and real TCP. The session sees only what a
// dVRK set-up gives it (topics, the IGTL stream and the files the served world wrote).
#include <cstdio>

#include "served_session.h"

namespace mcscan::test {
namespace {

using LiveOnServedSimulator = ServedSession;

TEST_F(LiveOnServedSimulator, ASessionOverCrtkRosAndIgtlCompletesAndHolds) {
  serve({"--no-stdin"});
  ASSERT_TRUE(fs::exists(inputs() / "session_inputs.yaml"));
  start_live(safety());
  const int status = live().wait(600.0);
  ASSERT_TRUE(fs::exists(out() / "metrics.json")) << "exit " << status;
  const auto m = metrics();
  EXPECT_FALSE(m["ground_truth"].get<bool>());  // nothing of the simulator's truth reached it
  EXPECT_TRUE(m["completed"].get<bool>()) << m["stopped_reason"];
  std::printf("served session: NCC %s, location %s mm, diameter %s mm, cycle latency p50 %s / p99 %s ms, "
              "camera stamp -> servo_cp p50 %s / p99 %s ms (of which the pair in the back-end -> servo_cp p50 %s / p99 %s ms), "
              "real time %s\n",
              m["ncc_mean"].dump().c_str(), m["location_error_mm"].dump().c_str(), m["diameter_error_mm"].dump().c_str(),
              m["latency_p50_ms"].dump().c_str(), m["latency_p99_ms"].dump().c_str(), m["stamp_to_servo_p50_ms"].dump().c_str(),
              m["stamp_to_servo_p99_ms"].dump().c_str(), m["arrival_to_servo_p50_ms"].dump().c_str(),
              m["arrival_to_servo_p99_ms"].dump().c_str(), m["realtime_factor"].dump().c_str());
  EXPECT_EQ(status, 0);
  EXPECT_GT(m["us_frames"].get<int>(), 20);
  // The closed-loop targets the in-process session meets (issue 12): through the middleware too.
  // (NCC without compensation and the stamp -> servo_cp p99 <= 15 ms need an idle machine:
  // scripts/served-session runs that pair at full length and checks them.)
  // NCC depends on the compensation keeping up: on a machine too loaded to deliver the camera in
  // time (stamp -> servo_cp p50 above 1.5 frame periods; 105 ms gave NCC 0.89, 136 ms 0.81; 40-46 ms
  // gave 0.94-0.95) it is reported, not checked.
  if (m["stamp_to_servo_p50_ms"].get<double>() <= 60.0)
    EXPECT_GE(m["ncc_mean"].get<double>(), 0.9);
  else
    std::printf("NCC not checked: the camera reaches the session %.0f ms after its stamp (p50)\n", m["stamp_to_servo_p50_ms"].get<double>());
  EXPECT_LE(m["location_error_mm"].get<double>(), 1.5);
  EXPECT_LE(m["diameter_error_mm"].get<double>(), 0.5);
  EXPECT_TRUE(fs::exists(out() / "scan.igs.mhd"));
  // Camera stamp -> servo_cp publish on the wall clock: after the processing, never before the stamp.
  EXPECT_GE(m["stamp_to_servo_p50_ms"].get<double>(), m["latency_p50_ms"].get<double>() - 0.5);
  // ... and its share after the pair arrived is a part of it, not more.
  EXPECT_LE(m["arrival_to_servo_p50_ms"].get<double>(), m["stamp_to_servo_p50_ms"].get<double>() + 0.5);
  EXPECT_GE(m["arrival_to_servo_p50_ms"].get<double>(), m["latency_p50_ms"].get<double>() - 0.5);
  // The arm was held at the end (the served arm logs every hold it receives).
  EXPECT_TRUE(sim().child().wait_line("hold received", 5.0).has_value());
  // The served camera's own stamp -> publish delay, part of the figure above.
  const std::string log = stop_server();
  if (const auto at = log.find("camera:"); at != std::string::npos) std::printf("served %s\n", log.substr(at, log.find('\n', at) - at).c_str());
}

}  // namespace
}  // namespace mcscan::test
