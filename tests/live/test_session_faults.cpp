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
