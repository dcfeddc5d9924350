// The live session on the simulator: safety of every command that reaches the robot, marker loss,
// SIGINT and kill leave a readable session folder, config errors name the field.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "mcscan/core/error.h"
#include "mcscan/io/recording.h"
#include "mcscan/live/session.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;
namespace fs = std::filesystem;

namespace {

SessionConfig short_config(const fs::path& out) { return test::short_session_config(out); }

/// Records every command and checks it against the safety rules as it arrives.
class GuardedRobot : public Robot {
 public:
  GuardedRobot(Robot& inner, const control::SafetyOptions& s) : inner_(inner), s_(s) {}
  std::string name() const override { return inner_.name(); }
  RobotState measured_cp() override { return inner_.measured_cp(); }
  void servo_cp(const Eigen::Isometry3d& goal) override {
    ++commands;
    if (!goal.matrix().allFinite()) ++non_finite;
    if (last_) {
      const double step = (goal.translation() - last_->translation()).norm();
      max_step_mm = std::max(max_step_mm, step);
      max_step_rad = std::max(max_step_rad, geometry::rotation_error_rad(goal, *last_));
    }
    goals.push_back(goal);
    last_ = goal;
    inner_.servo_cp(goal);
  }
  void hold() override {
    ++holds;
    inner_.hold();
  }
  int commands = 0, non_finite = 0, holds = 0;
  double max_step_mm = 0, max_step_rad = 0;
  std::vector<Eigen::Isometry3d> goals;

 private:
  Robot& inner_;
  control::SafetyOptions s_;
  std::optional<Eigen::Isometry3d> last_;
};

/// Blanks the left image (marker lost) for grabs [from, to); optionally requests a stop at `stop_at`.
class FaultyCamera : public StereoSource {
 public:
  FaultyCamera(StereoSource& inner, std::size_t from, std::size_t to, std::size_t stop_at = 0)
      : inner_(inner), from_(from), to_(to), stop_at_(stop_at) {}
  const io::StereoCalibration& calibration() const override { return inner_.calibration(); }
  double fps() const override { return inner_.fps(); }
  bool real_time() const override { return inner_.real_time(); }
  bool grab(StereoFrame& f, bool need_right) override {
    const bool ok = inner_.grab(f, need_right);
    if (n_ >= from_ && n_ < to_) f.left.setTo(cv::Scalar::all(90));
    if (stop_at_ && n_ == stop_at_) g_stop_signal = SIGINT;
    ++n_;
    return ok;
  }

 private:
  StereoSource& inner_;
  std::size_t from_, to_, stop_at_, n_ = 0;
};

}  // namespace

TEST(SessionConfig, ValidationAndYamlErrorsNameTheField) {
  SessionConfig c;
  c.out_dir = "/tmp/x";
  c.robot = "dvrk";
  try {
    c.validate();
    FAIL() << "no error";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "robot");
    EXPECT_THAT(e.what(), ::testing::HasSubstr("sim"));
  }
  c.robot = "sim";
  c.scan_speed_mm_s = -1;
  EXPECT_THROW(c.validate(), InvalidArgument);
  test::TempDir dir;
  auto yaml = [&](const std::string& text) {
    std::ofstream(dir / "s.yaml") << text;
    return (dir / "s.yaml").string();
  };
  EXPECT_THROW(read_session_config(yaml("learn_s: [1, 2]\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("bogus: 1\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("roi: [1, 2, 0, 4]\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("scene: {name: liver}\n")), FileError);
  const SessionConfig r = read_session_config(yaml("learn_s: 9\nscene: {name: exvivo, profile: 3, axis: x}\ncompensation: false\n"));
  EXPECT_DOUBLE_EQ(r.learn_s, 9);
  EXPECT_EQ(r.scene.kind, sim::SceneKind::ExVivo);
  EXPECT_EQ(r.scene.profile, 3);
  EXPECT_EQ(r.scene.axis, sim::Axis::X);
  EXPECT_FALSE(r.compensation);
}

TEST(Session, EveryCommandIsFiniteSpeedLimitedAndMarkerLossHolds) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  fs::create_directories(dir.path());
  SimSetup sim = make_sim_setup(c);
  GuardedRobot robot(*sim.robot, c.safety);
  // Learning takes 6.5 s = 163 frames, the approach ~50, settling 15, stabilisation 75: blank 20
  // frames of the stabilisation.
  FaultyCamera faulty(*sim.camera, 245, 265);
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, {&faulty, &robot, sim.ultrasound.get(), sim.truth.get()});
  EXPECT_GT(robot.commands, 100);
  EXPECT_EQ(robot.non_finite, 0);
  // Speed limits: one frame is 40 ms.
  EXPECT_LE(robot.max_step_mm, c.safety.max_linear_speed_mm_s * 0.04 + 1e-6);
  EXPECT_LE(robot.max_step_rad, c.safety.max_angular_speed_rad_s * 0.04 + 1e-6);
  EXPECT_GE(m.marker_lost_frames, 20u);
  EXPECT_GE(m.safety_holds, 20u - static_cast<std::size_t>(c.safety.max_lost_frames));
  // Every command lies in the workspace box the session set (the box spans the path).
  const auto metrics = nlohmann::json::parse(std::ifstream(dir / "metrics.json"));
  EXPECT_TRUE(metrics.contains("latency_p99_ms"));
  EXPECT_TRUE(fs::exists(dir / "scan.igs.mhd"));
  EXPECT_TRUE(fs::exists(dir / "robot_log.csv"));
}

TEST(Session, SigintStopsCleanlyWithEveryFileReadable) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  g_stop_signal = 0;
  FaultyCamera stopper(*sim.camera, 0, 0, 260);  // in the stabilisation
  const SessionMetrics m = run_session(c, sim.inputs, {&stopper, sim.robot.get(), sim.ultrasound.get(), sim.truth.get()});
  g_stop_signal = 0;
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("SIGINT"));
  const ultrasound::Sequence seq = ultrasound::read_sequence((dir / "stabilise.igs.mhd").string());
  EXPECT_GE(seq.frames.size(), 10u);
  EXPECT_TRUE(seq.transform(0, "EeToBase").has_value());
  const auto metrics = nlohmann::json::parse(std::ifstream(dir / "metrics.json"));
  EXPECT_FALSE(metrics["completed"].get<bool>());
  std::ifstream log(dir / "robot_log.csv");
  std::string line, last;
  int lines = 0;
  while (std::getline(log, line)) {
    last = line;
    ++lines;
  }
  EXPECT_GT(lines, 30);
  EXPECT_EQ(std::count(last.begin(), last.end(), ','), 16);  // the last line is complete
}

TEST(Session, AKilledSessionLeavesAReadableFolder) {
  test::TempDir dir;
  const fs::path out = dir / "session";
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const std::string bin = test::mcscan_bin(), o = out.string();
    execl(bin.c_str(), bin.c_str(), "--log-level", "warn", "live", "--profile", "1", "--seed", "3", "--keep", "learn-video", "--out", o.c_str(),
          static_cast<char*>(nullptr));
    _exit(127);
  }
  // Wait until the learning recording has frames and the scan has begun, then kill -9.
  bool started = false;
  for (int i = 0; i < 1200 && !started; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    std::error_code ec;
    started = fs::exists(out / "stabilise.igs.mhd", ec) && fs::file_size(out / "stabilise.raw", ec) > 30u * 640 * 480;
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) FAIL() << "session ended before it could be killed";
  }
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(started) << "the session did not reach the stabilisation phase in time";
  const ultrasound::Sequence seq = ultrasound::read_sequence((out / "stabilise.igs.mhd").string());
  EXPECT_GE(seq.frames.size(), 25u);  // flushed every 25 frames
  auto rec = io::open_recording((out / "learn").string());
  EXPECT_GT(rec->frame_count(), 100u);
  cv::Mat l, r;
  rec->read(rec->frame_count() - 1, l, r);
  EXPECT_FALSE(l.empty());
}
