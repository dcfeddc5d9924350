// Fault tests of the session (issue 15): stop signals at every phase (SIGINT after the scan,
// SIGHUP), a disk that fills during `live`, absurd safety limits, a lookahead worse than none.
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <climits>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "mcscan/core/error.h"
#include "mcscan/live/session.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/live/supervisor.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;
namespace fs = std::filesystem;

namespace {

nlohmann::json metrics_of(const fs::path& dir) { return nlohmann::json::parse(std::ifstream(dir / "metrics.json")); }

/// Raises `sig` (through the installed handlers) the first time the session holds the arm: the
/// end of the scan in a session without faults.
class SignalOnHold : public Robot {
 public:
  SignalOnHold(Robot& inner, int sig) : inner_(inner), sig_(sig) {}
  std::string name() const override { return inner_.name(); }
  RobotState measured_cp() override { return inner_.measured_cp(); }
  RobotState measured_cp_near(double t_s) override { return inner_.measured_cp_near(t_s); }
  void servo_cp(const Eigen::Isometry3d& g) override {
    ++commands;
    inner_.servo_cp(g);
  }
  void hold() override {
    if (holds++ == 0) ::raise(sig_);
    inner_.hold();
  }
  int commands = 0, holds = 0;

 private:
  Robot& inner_;
  int sig_;
};

/// Starts `mcscan live` (profile 1) into `out` in a child; `before_exec` runs in the child.
template <class F>
pid_t start_live(const fs::path& out, F before_exec) {
  const pid_t pid = fork();
  if (pid == 0) {
    before_exec();
    if (FILE* quiet = std::freopen("/dev/null", "w", stdout); !quiet) _exit(126);  // the metrics JSON
    const std::string bin = test::mcscan_bin(), o = out.string();
    execl(bin.c_str(), bin.c_str(), "--log-level", "warn", "live", "--profile", "1", "--seed", "3", "--out", o.c_str(),
          static_cast<char*>(nullptr));
    _exit(127);
  }
  return pid;
}

int wait_exit_code(pid_t pid) {
  int status = 0;
  waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

}  // namespace

TEST(SessionFaults, SigintAfterTheScanStopsThePostProcessingAndIsNotCompleted) {
  test::TempDir dir;
  SessionConfig c = test::short_session_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  SignalOnHold robot(*sim.robot, SIGINT);
  g_stop_signal = 0;
  SessionMetrics m;
  {
    const StopSignals signals;  // as `mcscan live` installs them
    m = run_session(c, sim.inputs, {sim.camera.get(), &robot, sim.ultrasound.get(), sim.truth.get()});
  }
  g_stop_signal = 0;
  EXPECT_GT(robot.commands, 100);  // the scan ran
  EXPECT_GE(robot.holds, 1);
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("SIGINT"));
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("after the scan"));
  const auto j = metrics_of(dir.path());
  EXPECT_FALSE(j["completed"].get<bool>());
  EXPECT_THAT(j["stopped_reason"].get<std::string>(), ::testing::HasSubstr("SIGINT"));
  EXPECT_TRUE(fs::exists(dir / "scan.igs.mhd"));       // what was recorded is kept
  EXPECT_FALSE(fs::exists(dir / "tumour.stl"));        // no reconstruction after the stop
}

TEST(SessionFaults, SighupHoldsAndWritesTheReasonWithExitCode1) {
  test::TempDir dir;
  const fs::path out = dir / "s";
  const pid_t pid = start_live(out, [] {});
  ASSERT_GE(pid, 0);
  for (int i = 0; i < 400 && !fs::exists(out / "inputs" / "session_inputs.yaml"); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  kill(pid, SIGHUP);
  EXPECT_EQ(wait_exit_code(pid), 1);
  const auto j = metrics_of(out);
  EXPECT_FALSE(j["completed"].get<bool>());
  EXPECT_THAT(j["stopped_reason"].get<std::string>(), ::testing::HasSubstr("SIGHUP"));
}

// A full disk, as a file size limit (RLIMIT_FSIZE with SIGXFSZ ignored: every write beyond it
// fails with EFBIG, as with ENOSPC; no root or mount needed): the session stops with the file
// named, metrics.json says so, the exit code is 1 and nothing claims to be complete.
TEST(SessionFaults, ADiskFullDuringLiveStopsNamingTheFile) {
  test::TempDir dir;
  const fs::path out = dir / "s";
  const pid_t pid = start_live(out, [] {
    ::signal(SIGXFSZ, SIG_IGN);
    const rlimit lim{8u << 20, 8u << 20};  // 8 MiB: the stabilise sweep (~300 KB a frame) passes it
    setrlimit(RLIMIT_FSIZE, &lim);
  });
  ASSERT_GE(pid, 0);
  EXPECT_EQ(wait_exit_code(pid), 1);
  ASSERT_TRUE(fs::exists(out / "metrics.json"));
  const auto j = metrics_of(out);
  EXPECT_FALSE(j["completed"].get<bool>());
  const std::string why = j["stopped_reason"].get<std::string>();
  EXPECT_THAT(why, ::testing::HasSubstr("stabilise.raw: write failed"));
  EXPECT_FALSE(fs::exists(out / "model.json") && fs::file_size(out / "model.json") == 0);
}

TEST(SessionFaults, AbsurdLimitsAreRefusedNamingTheFieldAndTheRange) {
  test::TempDir dir;
  const struct {
    const char* yaml;
    const char* message;
  } cases[] = {
      {"safety: {max_linear_speed_mm_s: 1e12}\n", "safety.max_linear_speed_mm_s: must be in (0"},
      {"safety: {max_angular_speed_rad_s: 1e12}\n", "safety.max_angular_speed_rad_s: must be in (0"},
      {"safety: {watchdog_s: 1e9}\n", "safety.watchdog_s: must be in [0.001"},
      {"safety: {watchdog_s: 1e-6}\n", "safety.watchdog_s: must be in [0.001"},  // it never fired: now refused
      {"scene: {profil: 2}\n", "unknown key 'scene.profil' (valid: name, profile"},
      {"safety: {max_lost_frames: 2147483647}\n", "safety.max_lost_frames: must be in [0, 250]"},
      {"safety: {marker_lost_stop_s: 1e9}\n", "safety.marker_lost_stop_s: must be in [0.04"},
      {"safety: {camera_timeout_s: .nan}\n", "safety.camera_timeout_s: must be in [0.04"},
      {"safety: {max_servo_error_mm: -1}\n", "safety.max_servo_error_mm: must be in (0"},
      {"lookahead_frames: 1e3\n", "lookahead_frames: must be in [0"},
      {"scan_speed_mm_s: 1e12\n", "scan_speed_mm_s: must be in (0"},
  };
  for (const auto& c : cases) {
    std::ofstream(dir / "s.yaml") << c.yaml;
    try {
      read_session_config((dir / "s.yaml").string());
      ADD_FAILURE() << "accepted: " << c.yaml;
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr(c.message)) << c.yaml;
      EXPECT_THAT(e.what(), ::testing::HasSubstr("s.yaml")) << c.yaml;
    }
  }
}

TEST(SessionFaults, ALookaheadFarBeyondTheLatencyIsFlaggedInTheMetrics) {
  for (const double lookahead : {1.5, 8.0}) {
    test::TempDir dir;
    SessionConfig c = test::short_session_config(dir.path());
    c.lookahead_frames = lookahead;
    g_stop_signal = SIGINT;  // stop at the first learning frame: the settings are checked before
    const SessionMetrics m = run_session(c);
    g_stop_signal = 0;
    EXPECT_FALSE(m.completed);
    const auto j = metrics_of(dir.path());
    const std::string warnings = j["warnings"].dump();
    if (lookahead > 6) {
      EXPECT_THAT(warnings, ::testing::HasSubstr("lookahead_frames")) << warnings;
      EXPECT_THAT(warnings, ::testing::HasSubstr("worse than none")) << warnings;
    } else {
      EXPECT_THAT(warnings, ::testing::Not(::testing::HasSubstr("lookahead_frames"))) << warnings;
    }
  }
}

namespace {

/// Passes the simulator's frames on, as a camera on the wall clock would; at grab `at` the frame
/// arrives `stall_s` of real time late (a stalled camera driver).
class StallingCamera : public StereoSource {
 public:
  StallingCamera(StereoSource& inner, std::size_t at, double stall_s) : inner_(inner), at_(at), stall_s_(stall_s) {}
  const io::StereoCalibration& calibration() const override { return inner_.calibration(); }
  double fps() const override { return inner_.fps(); }
  bool real_time() const override { return true; }
  bool grab(StereoFrame& f, bool need_right) override {
    if (n_++ == at_) std::this_thread::sleep_for(std::chrono::duration<double>(stall_s_));
    return inner_.grab(f, need_right);
  }

 private:
  StereoSource& inner_;
  std::size_t at_, n_ = 0;
  double stall_s_;
};

class HoldCounter : public Robot {
 public:
  explicit HoldCounter(Robot& inner) : inner_(inner) {}
  std::string name() const override { return inner_.name(); }
  RobotState measured_cp() override { return inner_.measured_cp(); }
  RobotState measured_cp_near(double t_s) override { return inner_.measured_cp_near(t_s); }
  void servo_cp(const Eigen::Isometry3d& g) override { inner_.servo_cp(g); }
  void hold() override {
    ++holds;
    inner_.hold();
  }
  int holds = 0;

 private:
  Robot& inner_;
};

}  // namespace

// Issue 15: the watchdog compared simulator timestamps and never fired. The camera watchdog is
// on the wall clock: a frame that arrives 0.6 s of real time late (its simulator stamp is on
// time) holds the arm and stops the session, naming the limit.
TEST(SessionFaults, ACameraFrameLateOnTheWallClockHoldsAndStops) {
  test::TempDir dir;
  SessionConfig c = test::short_session_config(dir.path());
  c.supervisor.camera_timeout_s = 0.3;
  SimSetup sim = make_sim_setup(c);
  StallingCamera camera(*sim.camera, 260, 0.6);  // in the stabilisation (learning waits out gaps)
  HoldCounter robot(*sim.robot);
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, {&camera, &robot, sim.ultrasound.get(), sim.truth.get()});
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("camera stalled: no frame for 0.6"));
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("safety.camera_timeout_s = 0.300 s"));
  EXPECT_GE(robot.holds, 1);
  const auto j = metrics_of(dir.path());
  EXPECT_FALSE(j["completed"].get<bool>());
  EXPECT_THAT(j["stopped_reason"].get<std::string>(), ::testing::HasSubstr("camera stalled"));
}

// The same stall within the limit is waited out: the watchdog measures the gap, it does not
// fire on every slow frame.
TEST(SessionFaults, AWallClockGapWithinTheCameraTimeoutIsWaitedOut) {
  struct Slow : StereoSource {
    double fps() const override { return 25.0; }
    const io::StereoCalibration& calibration() const override { return calib; }
    bool grab(StereoFrame& f, bool) override {
      std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
      f.left = cv::Mat(8, 8, CV_8UC1, cv::Scalar(1));
      return true;
    }
    io::StereoCalibration calib;
    double delay_s = 0.0;
  } cam;
  StereoFrame f;
  cam.delay_s = 0.05;
  EXPECT_EQ(grab_with_timeout(cam, f, false, 0.2), "");
  cam.delay_s = 0.25;
  EXPECT_THAT(grab_with_timeout(cam, f, false, 0.2), ::testing::HasSubstr("camera stalled: no frame for 0.2"));
}

// "Tracking error estimate out of bounds -> stop": the tracked marker farther from its goal than
// safety.max_servo_error_mm during the stabilisation holds and stops naming the limit.
TEST(SessionFaults, ATrackingErrorOutOfBoundsHoldsAndStops) {
  test::TempDir dir;
  SessionConfig c = test::short_session_config(dir.path());
  c.supervisor.max_servo_error_mm = 0.001;  // far below what the servo achieves
  SimSetup sim = make_sim_setup(c);
  HoldCounter robot(*sim.robot);
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, {sim.camera.get(), &robot, sim.ultrasound.get(), sim.truth.get()});
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("out of bounds (limit safety.max_servo_error_mm = 0.001 mm)"));
  EXPECT_GE(robot.holds, 1);
  // Stopped in the stabilisation, at its first servoed frame: the scan sweep has no frames.
  EXPECT_TRUE(ultrasound::read_sequence((dir / "scan.igs.mhd").string()).frames.empty());
  EXPECT_FALSE(metrics_of(dir.path())["completed"].get<bool>());
}

// Issue 15: `live --out` into a finished (or killed) session mixed two sessions' files. A
// non-empty folder is refused, naming --overwrite, and left as it was; --overwrite clears it
// first, so nothing of the old session remains beside the new one.
TEST(SessionFaults, ANonEmptySessionFolderIsRefusedUnlessOverwriteClearsIt) {
  test::TempDir dir;
  std::ofstream(dir / "scan.igs.mhd") << "an old session's scan";
  fs::create_directories(dir / "learn");
  std::ofstream(dir / "learn" / "recording.yaml") << "frame_count: 3\n";
  SessionConfig c = test::short_session_config(dir.path());
  try {
    run_session(c);
    ADD_FAILURE() << "a non-empty folder was accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("is not empty"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("--overwrite"));
  }
  EXPECT_EQ(test::slurp(dir / "scan.igs.mhd"), "an old session's scan");
  EXPECT_FALSE(fs::exists(dir / "metrics.json"));
  c.overwrite = true;
  g_stop_signal = SIGINT;  // stop at the first learning frame
  const SessionMetrics m = run_session(c);
  g_stop_signal = 0;
  EXPECT_FALSE(m.completed);
  EXPECT_FALSE(fs::exists(dir / "learn" / "recording.yaml"));
  EXPECT_TRUE(!fs::exists(dir / "scan.igs.mhd") || test::slurp(dir / "scan.igs.mhd") != "an old session's scan");
  EXPECT_TRUE(fs::exists(dir / "metrics.json"));
}

// Issue 15 as found: with an 8 mm / 3 deg hand-eye error the marker was lost at the first settle
// frame and the arm "held" through stabilise and scan for ~15 s, the session ending only at the
// reconstruction ("segmentation found the tumour in only 0 frames"). The approach now servoes on
// the tracked marker, so that error no longer loses it (by hand, the default session with 8 mm /
// 3 deg and with 25 mm / 10 deg: completed, 0 frames lost, location error 0.012 / 0.010 mm); a
// marker lost longer than safety.marker_lost_stop_s stops the session
// (Supervisor.AMarkerLostLongerThanTheLimitStopsTheSession).
TEST(SessionFaults, AnEightMillimetreHandEyeErrorNoLongerLosesTheMarker) {
  test::TempDir dir;
  SessionConfig c = test::short_session_config(dir.path());
  c.hand_eye_error_mm = 8.0;
  c.hand_eye_error_deg = 3.0;
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c);
  EXPECT_TRUE(m.completed) << m.stopped_reason;
  EXPECT_LE(m.marker_lost_frames, 5u);
  EXPECT_GE(m.tracking_error_mm_rms, 0.0);
  EXPECT_LT(m.tracking_error_mm_rms, 2.0);
  EXPECT_GT(ultrasound::read_sequence((dir / "scan.igs.mhd").string()).frames.size(), 10u);
}
