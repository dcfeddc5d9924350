#pragma once
// The fixture of the tests that run `mcscan live --robot crtk --camera ros --ultrasound igtl`
// against `mcscan serve sim-dvrk` (a rosmaster on a free port, real TCP): the served world writes
// the session inputs, the session YAML is the short test session plus the test's safety limits,
// and the served arm's event lines (fault onset, every hold, servo_cp after a hold) time the hold.
#include <fstream>
#include <sstream>
#include <nlohmann/json.hpp>

#include "middleware.h"

namespace mcscan::test {

namespace fs = std::filesystem;

class ServedSession : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!live::hardware_backend_built("crtk") || !live::hardware_backend_built("ros") || !live::hardware_backend_built("igtl"))
      GTEST_SKIP() << "the crtk, ros and igtl back-ends are not all built (ROS 1 / OpenIGTLink not found at configure time)";
    std::string why;
    if (!start_master(why)) GTEST_SKIP() << why;
  }

  /// Starts the served world (profile 1, seed 3, its inputs written beside the session).
  void serve(std::vector<std::string> extra = {}) {
    std::vector<std::string> a{"--inputs", inputs().string(), "--profile", "1", "--seed", "3"};
    a.insert(a.end(), extra.begin(), extra.end());
    sim_ = std::make_unique<SimDvrk>(a);
    ASSERT_TRUE(sim_->ready()) << "the served simulator did not start:\n" << sim_->child().log();
  }

  /// The short session (tests/live/short_session.h's figures) with `yaml` appended (e.g. the
  /// safety limits), then `mcscan live` on it in the background.
  void start_live(const std::string& yaml, bool save_stereo_video = false, std::vector<std::string> extra = {}) {
    {
      std::ifstream in(inputs() / "session_inputs.yaml");
      std::ofstream c(inputs() / "all.yaml");
      c << in.rdbuf() << "\nlearn_s: 6.5\nstabilise_cycles: 1\nmax_scan_length_mm: 18\nscan_speed_mm_s: 6\napproach_s: 1\n"
        << "settle_s: 0.6\nsave_stereo_video: " << (save_stereo_video ? "true" : "false") << "\n" << yaml << "\n";
    }
    std::vector<std::string> a{mcscan_bin(), "--log-level", "warn", "live", "--config", (inputs() / "all.yaml").string(),
                               "--robot", "crtk", "--camera", "ros", "--ultrasound", "igtl",
                               "--igtl", "127.0.0.1:" + std::to_string(sim_->igtl_port()), "--segmentation", "auto",
                               "--out", out().string()};
    a.insert(a.end(), extra.begin(), extra.end());
    live_ = std::make_unique<Child>(a);
  }

  /// Waits until the session has written `min_bytes` of the named sweep ("stabilise", "scan");
  /// false at the timeout or when the session ended first.
  bool wait_recording(const std::string& sweep, std::uintmax_t min_bytes, double timeout_s) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    const fs::path raw = out() / (sweep + ".raw");
    while (std::chrono::steady_clock::now() < until && live_->running()) {
      std::error_code ec;
      if (fs::file_size(raw, ec) >= min_bytes && !ec) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  /// The hold that stopped the arm after a fault, from the served arm's log (`server_log`, all of
  /// it): the first hold after the onset line (containing `onset`) that no servo_cp followed.
  /// A frame still in flight at the onset may be servoed after an earlier hold (a late frame
  /// resumes the arm); `resumes` counts those. `ms` < 0 when either line is missing.
  struct StoppingHold {
    double ms = -1;
    int resumes = 0;
  };
  static StoppingHold stopping_hold(const std::string& server_log, const std::string& onset) {
    StoppingHold r;
    std::istringstream lines(server_log);
    std::string line;
    double onset_s = -1, hold_s = -1;
    while (std::getline(lines, line)) {
      if (line.rfind("sim-dvrk: ", 0) != 0) continue;
      if (onset_s < 0) {
        if (line.find(onset) != std::string::npos) onset_s = event_time(line);
        continue;
      }
      if (line.find("servo_cp received after a hold") != std::string::npos) ++r.resumes, hold_s = -1;
      else if (line.find("hold received") != std::string::npos && hold_s < 0) hold_s = event_time(line);
    }
    if (onset_s >= 0 && hold_s >= 0) r.ms = 1000.0 * (hold_s - onset_s);
    return r;
  }

  /// Stops the server and returns its remaining log (servo_cp after a hold shows there).
  std::string stop_server() {
    sim_->child().stop(SIGINT, 10.0);
    (void)sim_->child().wait_line("\x01never\x01", 0.5);
    return sim_->child().log();
  }

  nlohmann::json metrics() const { return nlohmann::json::parse(std::ifstream(out() / "metrics.json")); }

  /// A fresh world and session folder (a test that starts again after a starved start).
  void next_attempt() {
    live_.reset();
    sim_.reset();
    ++attempt_;
  }
  fs::path inputs() const { return dir_ / ("inputs" + std::to_string(attempt_)); }
  fs::path out() const { return dir_ / ("session" + std::to_string(attempt_)); }
  Child& live() { return *live_; }
  SimDvrk& sim() { return *sim_; }

  // The safety limits relaxed for the loaded test machine (the served camera renders on the same
  // 2 cores), except the one a test is about; the defaults are 50 ms / 0.5 s / 100 ms.
  static std::string safety(double watchdog_s = 0.5, double camera_timeout_s = 2.0, double camera_hold_s = 0.08) {
    return "safety: {watchdog_s: " + std::to_string(watchdog_s) + ", camera_timeout_s: " + std::to_string(camera_timeout_s) +
           ", camera_hold_s: " + std::to_string(camera_hold_s) + ", max_measurement_skew_s: 0.5}";
  }

 private:
  TempDir dir_;
  std::unique_ptr<SimDvrk> sim_;
  std::unique_ptr<Child> live_;
  int attempt_ = 0;
};

}  // namespace mcscan::test
