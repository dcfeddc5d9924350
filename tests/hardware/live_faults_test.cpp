// Faults through the whole chain: `mcscan live --robot crtk --camera ros --ultrasound igtl`
// against `mcscan serve sim-dvrk`, each fault injected by the server once the session records
// (stabilisation, the arm under visual servoing). Each must end in a hold the served arm receives
// within 100 ms of the fault's onset (both times stamped by the server, one clock), with the
// reason in metrics.json, a non-zero exit and a session folder whose sweep loads.
#include <cstdio>

#include "mcscan/io/recording.h"
#include "mcscan/ultrasound/sequence.h"
#include "served_session.h"

namespace mcscan::test {
namespace {

class LiveFaults : public ServedSession {
 protected:
  /// Serves, starts the session with `yaml`, waits for stabilisation frames, injects `fault`, and
  /// checks the hold after the server's `onset` line; returns the session's metrics.
  // A test whose limit is tighter than the relaxed ones may see the loaded machine starve that
  // very stream before the fault (the session then stops, correctly, while learning): it starts
  // again once, on a fresh world, and says so.
  nlohmann::json run_fault(const std::string& yaml, const std::string& fault, const std::string& onset, const char* limit) {
    for (int attempt = 0;; ++attempt) {
      serve();
      start_live(yaml);
      if (wait_recording("stabilise", 1, 90.0)) break;
      const int status = live().wait(1.0);
      const std::string why = fs::exists(out() / "metrics.json") ? metrics()["stopped_reason"].get<std::string>() : "";
      if (attempt == 1 || why.empty()) {
        ADD_FAILURE() << "the session did not reach stabilisation (exit " << status << ": " << why << "):\n" << sim().child().log();
        return {};
      }
      std::ifstream load("/proc/loadavg");
      std::string l1;
      load >> l1;
      std::printf("stopped before the fault (%s; load average %s): once more\n", why.c_str(), l1.c_str());
      next_attempt();
    }
    sim().child().write_line(fault);
    EXPECT_EQ(live().wait(60.0), 1) << "a session stopped by a fault exits with 1";
    // The arm stops for good within 100 ms of the onset: no servo_cp after the hold that stopped
    // it, so a frame in flight at the onset may move it only before then.
    const std::string server_log = stop_server();
    const StoppingHold hold = stopping_hold(server_log, onset);
    std::printf("%s -> the arm stopped for good by a hold %.1f ms after the onset (%s; %d resume(s) by frames in flight)\n",
                fault.c_str(), hold.ms, limit, hold.resumes);
    RecordProperty("hold_ms", std::to_string(hold.ms));
    EXPECT_GE(hold.ms, 0.0) << "no fault onset or no hold in the server's log:\n" << server_log;
    EXPECT_LT(hold.ms, 100.0) << server_log;
    EXPECT_TRUE(fs::exists(out() / "metrics.json"));
    const nlohmann::json m = metrics();
    EXPECT_FALSE(m["completed"].get<bool>());
    // The recorded frames load (the sweep was closed with its header).
    const ultrasound::Sequence s = ultrasound::read_sequence((out() / "stabilise.igs.mhd").string());
    EXPECT_GT(s.frames.size(), 0u);
    EXPECT_EQ(s.frames.size(), m["us_frames"].get<std::size_t>());
    return m;
  }
};

TEST_F(LiveFaults, DroppedMeasuredCpHolds) {
  // The watchdog at 80 ms rather than the default 50 ms: on the loaded test machine the served
  // arm's 200 Hz stream has gaps of ~50 ms (CrtkRobot.DroppedMeasuredCpHoldsWithin100ms measures
  // the default on its own: 51.8 ms).
  const auto m = run_fault(safety(0.08), "drop-measured-cp", "fault drop-measured-cp", "watchdog 80 ms");
  if (m.is_null()) return;
  EXPECT_NE(m["stopped_reason"].get<std::string>().find("measured_cp is"), std::string::npos) << m["stopped_reason"];
}

TEST_F(LiveFaults, DisabledArmHolds) {
  const auto m = run_fault(safety(), "disable-arm", "fault disable-arm", "operating_state");
  if (m.is_null()) return;
  EXPECT_NE(m["stopped_reason"].get<std::string>().find("left ENABLED"), std::string::npos) << m["stopped_reason"];
}

TEST_F(LiveFaults, ClosedIgtlSocketHolds) {
  const auto m = run_fault(safety(), "close-igtl", "igtl client closed", "next camera frame");
  if (m.is_null()) return;
  EXPECT_NE(m["stopped_reason"].get<std::string>().find("ultrasound: OpenIGTLink"), std::string::npos) << m["stopped_reason"];
}

// A frame later than safety.camera_hold_s after the last pair's arrival holds the arm (resumed if
// frames return). The stall begins when the next frame is due, one period after the last one was
// published, so the hold lands camera_hold_s - 40 ms + the last frame's transport + the hold's
// after the onset: 81.8-93.3 ms with the default 80 ms at load 6-8; the test sets 50 ms, which a
// 25 Hz endoscope on its own machine keeps. The session stops at camera_timeout_s (0.5 s here).
TEST_F(LiveFaults, StalledCameraHolds) {
  const auto m = run_fault(safety(0.5, 0.5, 0.05), "stall-camera", "camera stalled", "camera_hold_s 0.05 s");
  if (m.is_null()) return;
  EXPECT_NE(m["stopped_reason"].get<std::string>().find("the camera stalled"), std::string::npos) << m["stopped_reason"];
  EXPECT_GE(m["camera_holds"].get<int>(), 1);
}

TEST_F(LiveFaults, SigintDuringTheScanHoldsAndExitsNonZero) {
  serve({"--no-stdin"});
  start_live(safety(), /*save_stereo_video=*/true);
  ASSERT_TRUE(wait_recording("scan", 1, 90.0)) << "the session did not reach the scan:\n" << sim().child().log();
  EXPECT_EQ(live().stop(SIGINT, 30.0), 1);
  EXPECT_TRUE(sim().child().wait_line("hold received", 5.0).has_value()) << sim().child().log();
  // Nothing moves the arm after the last hold (a late frame's hold before the signal may resume).
  const std::string server_log = stop_server();
  EXPECT_EQ(server_log.find("servo_cp received after a hold", server_log.rfind("hold received")), std::string::npos) << server_log;
  const auto m = metrics();
  EXPECT_FALSE(m["completed"].get<bool>());
  EXPECT_EQ(m["stopped_reason"].get<std::string>(), "interrupted (SIGINT) during the scan");
  EXPECT_GT(ultrasound::read_sequence((out() / "scan.igs.mhd").string()).frames.size(), 0u);
  // The learning phase's stereo video loads: every frame of the 6.5 s at 25 Hz that it saw.
  const auto rec = io::open_recording((out() / "learn").string());
  EXPECT_GT(rec->frame_count(), 100u);
}

TEST_F(LiveFaults, ArmNotEnabledRefusesToStartAndPublishesNothing) {
  serve({"--start-disabled", "--no-stdin"});
  start_live(safety());
  EXPECT_EQ(live().wait(60.0), 1);
  EXPECT_NE(live().log().find("session folder"), std::string::npos) << live().log();
  const auto m = metrics();
  EXPECT_FALSE(m["completed"].get<bool>());
  const std::string why = m["stopped_reason"].get<std::string>();
  EXPECT_NE(why.find("refused to start"), std::string::npos) << why;
  EXPECT_NE(why.find("not ENABLED"), std::string::npos) << why;
  const std::string server_log = stop_server();
  EXPECT_EQ(server_log.find("servo_cp received"), std::string::npos) << server_log;
  EXPECT_EQ(server_log.find("hold received"), std::string::npos) << server_log;
}

}  // namespace
}  // namespace mcscan::test
