// `mcscan live --camera replay` on a ROS bag and on the recording folder it was written from: the
// same session (learned model, plan). The replay camera cannot react to the arm, so the session
// is a dry run (`--dry-run`: learn, plan and track, nothing on servo_cp); its arm and scanner are
// the served simulator (`mcscan serve sim-dvrk` on a rosmaster), as a user without a dVRK runs it.
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "../hardware/middleware.h"
#include "bag_writer.h"
#include "mcscan/io/recording.h"

namespace mcscan::test {
namespace {

namespace fs = std::filesystem;

struct CmdRun {
  int status = -1;
  std::string out;
};

CmdRun run_mcscan(const std::string& args) {
  CmdRun r;
  FILE* p = popen((mcscan_bin() + " " + args + " 2>&1").c_str(), "r");
  char buf[4096];
  while (std::size_t n = std::fread(buf, 1, sizeof buf, p)) r.out.append(buf, n);
  const int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

nlohmann::json read_json(const fs::path& p) { return nlohmann::json::parse(std::ifstream(p)); }

// Every number of `a` and `b` (same shape) within `tol`; strings and bools equal; `skip` keys ignored.
void expect_close(const nlohmann::json& a, const nlohmann::json& b, double tol, const std::string& where,
                  const std::vector<std::string>& skip = {}) {
  if (a.is_number() && b.is_number()) {
    EXPECT_NEAR(a.get<double>(), b.get<double>(), tol) << where;
  } else if (a.is_object() && b.is_object()) {
    for (auto it = a.begin(); it != a.end(); ++it) {
      if (std::find(skip.begin(), skip.end(), it.key()) != skip.end()) continue;
      ASSERT_TRUE(b.contains(it.key())) << where << "." << it.key();
      expect_close(it.value(), b[it.key()], tol, where + "." + it.key(), skip);
    }
    EXPECT_EQ(a.size(), b.size()) << where;
  } else if (a.is_array() && b.is_array()) {
    ASSERT_EQ(a.size(), b.size()) << where;
    for (std::size_t i = 0; i < a.size(); ++i) expect_close(a[i], b[i], tol, where + "[" + std::to_string(i) + "]", skip);
  } else {
    EXPECT_EQ(a, b) << where;
  }
}

TEST(ReplaySession, ABagAndItsRecordingFolderLearnAndPlanTheSame) {
  for (const char* b : {"crtk", "igtl"})
    if (!live::hardware_backend_built(b)) GTEST_SKIP() << "back-end '" << b << "' not built (ROS 1 / OpenIGTLink not found at configure time)";
  std::string why;
  if (!start_master(why)) GTEST_SKIP() << why;
  TempDir dir;
  // The served world's scene (profile 1: 3 s cycles, seed 3) before the probe enters the view:
  // 9 s, enough for the short learning (6.5 s, two cycles) and the plan.
  const CmdRun sim = run_mcscan("simulate recording --seconds 9 --profile 1 --seed 3 --format png --out " + (dir / "rec").string());
  ASSERT_EQ(sim.status, 0) << sim.out;
  {
    auto rec = io::open_recording((dir / "rec").string());
    write_stereo_bag((dir / "run.bag").string(), *rec);  // bgr8, camera_info, the arm's poses, right eye 2 ms late
  }
  SimDvrk served({"--inputs", (dir / "inputs").string(), "--profile", "1", "--seed", "3", "--no-stdin"});
  ASSERT_TRUE(served.ready()) << "the served simulator did not start:\n" << served.child().log();
  // The served set-up's inputs without its calibration: the replay brings its own (the bag's
  // camera_info, the folder's recording.yaml).
  {
    std::ifstream in(dir / "inputs" / "session_inputs.yaml");
    std::ofstream c(dir / "inputs" / "replay.yaml");
    for (std::string line; std::getline(in, line);)
      if (line.rfind("calibration:", 0) != 0) c << line << "\n";
    c << "learn_s: 6.5\nlearn_cycles: 2\napproach_s: 1\nsettle_s: 0.6\nstabilise_cycles: 1\nmax_scan_length_mm: 18\n"
      << "safety: {watchdog_s: 0.5, camera_timeout_s: 2, max_measurement_skew_s: 0.5}\n";
  }
  auto session = [&](const std::string& name, const fs::path& replay) {
    const CmdRun r = run_mcscan("--log-level warn live --config " + (dir / "inputs" / "replay.yaml").string() +
                             " --robot crtk --camera replay --replay " + replay.string() + " --ultrasound igtl --igtl 127.0.0.1:" +
                             std::to_string(served.igtl_port()) + " --segmentation auto --dry-run --out " + (dir / name).string());
    std::printf("live --replay %s: exit %d, %s\n", replay.filename().c_str(), r.status,
                fs::exists(dir / name / "metrics.json") ? read_json(dir / name / "metrics.json")["stopped_reason"].dump().c_str() : "no metrics.json");
    return r;
  };
  const CmdRun a = session("from_folder", dir / "rec");
  const CmdRun b = session("from_bag", dir / "run.bag");
  ASSERT_TRUE(fs::exists(dir / "from_folder" / "model.json")) << a.out;
  ASSERT_TRUE(fs::exists(dir / "from_bag" / "model.json")) << b.out;
  // The learned model: the recording's profile 1 (tau 75 frames, b 3 mm), the same from both.
  const auto ma = read_json(dir / "from_folder" / "model.json"), mb = read_json(dir / "from_bag" / "model.json");
  EXPECT_TRUE(mb["converged"].get<bool>()) << mb["message"];
  EXPECT_EQ(ma["frames"], mb["frames"]);
  EXPECT_EQ(ma["roi"], mb["roi"]);
  EXPECT_NEAR(mb["fps"].get<double>(), 25.0, 1e-6);
  for (const char* k : {"tau_frames", "b_mm", "z0_mm", "phi_rad", "rms_residual_mm"}) EXPECT_NEAR(ma[k].get<double>(), mb[k].get<double>(), 1e-4) << k;
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(ma["direction_cam"][i].get<double>(), mb["direction_cam"][i].get<double>(), 1e-6);
  std::printf("learned from the folder / the bag: %s / %s frames, tau %.6f / %.6f frames, b %.6f / %.6f mm\n", ma["frames"].dump().c_str(),
              mb["frames"].dump().c_str(), ma["tau_frames"].get<double>(), mb["tau_frames"].get<double>(), ma["b_mm"].get<double>(),
              mb["b_mm"].get<double>());
  EXPECT_NEAR(mb["tau_frames"].get<double>(), 75.0, 2.0);
  EXPECT_NEAR(mb["b_mm"].get<double>(), 3.0, 0.3);
  // The plan on the reference image: the same waypoints (mm) from both.
  ASSERT_TRUE(fs::exists(dir / "from_folder" / "plan.json")) << a.out;
  ASSERT_TRUE(fs::exists(dir / "from_bag" / "plan.json")) << b.out;
  const auto pa = read_json(dir / "from_folder" / "plan.json"), pb = read_json(dir / "from_bag" / "plan.json");
  expect_close(pa, pb, 1e-3, "plan");
  std::printf("plan: %zu waypoints, %.2f mm from both\n", pb["waypoints"].size(), pb["path_length_mm"].get<double>());
  // Both dry runs end alike (the probe never enters a recording made before it did).
  EXPECT_EQ(a.status, b.status) << a.out << "\n" << b.out;
  const auto xa = read_json(dir / "from_folder" / "metrics.json"), xb = read_json(dir / "from_bag" / "metrics.json");
  EXPECT_FALSE(xa["ground_truth"].get<bool>());
  EXPECT_EQ(xa["completed"], xb["completed"]);
}

}  // namespace
}  // namespace mcscan::test
