// End to end through the real middleware: `mcscan live --robot crtk --camera ros --ultrasound igtl`
// against `mcscan serve sim-dvrk` on a real rosmaster and real TCP. The session sees only what a
// dVRK set-up gives it (topics, the IGTL stream and the files the served world wrote).
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>

#include "middleware.h"

using namespace mcscan;
using namespace mcscan::test;
namespace fs = std::filesystem;

// The safety limits are relaxed for a loaded test machine (the served camera renders on the same
// 2 cores): the watchdog to 0.5 s and the measurement skew to 0.5 s; the defaults are 50 / 100 ms.
TEST(LiveOnServedSimulator, ASessionOverCrtkRosAndIgtlCompletesAndHolds) {
  MCSCAN_REQUIRE_BACKEND("crtk");
  MCSCAN_REQUIRE_BACKEND("ros");
  MCSCAN_REQUIRE_BACKEND("igtl");
  MCSCAN_REQUIRE_MASTER();
  TempDir dir;
  const fs::path inputs = dir / "inputs";
  SimDvrk sim({"--inputs", inputs.string(), "--profile", "1", "--seed", "3", "--no-stdin"});
  ASSERT_TRUE(sim.ready()) << "the served simulator did not start";
  ASSERT_TRUE(fs::exists(inputs / "session_inputs.yaml"));
  // A short session: profile 1 (3 s breaths), the minimum learning, one stabilisation cycle.
  std::ofstream(inputs / "session.yaml") << "learn_s: 6.5\nstabilise_cycles: 1\nmax_scan_length_mm: 14\nscan_speed_mm_s: 6\n"
                                            "approach_s: 1\nsettle_s: 0.6\nsave_stereo_video: false\nsafety: {watchdog_s: 0.5, camera_timeout_s: 2, max_measurement_skew_s: 0.5}\n";
  // The inputs YAML (relative paths) merged with the session settings: both given as --config in turn
  // is not supported, so write one file.
  {
    std::ifstream a(inputs / "session_inputs.yaml"), b(inputs / "session.yaml");
    std::ofstream c(inputs / "all.yaml");
    c << a.rdbuf() << "\n" << b.rdbuf();
  }
  const fs::path out = dir / "session";
  Child live({mcscan_bin(), "--log-level", "warn", "live", "--config", (inputs / "all.yaml").string(), "--robot", "crtk", "--camera", "ros",
              "--ultrasound", "igtl", "--igtl", "127.0.0.1:" + std::to_string(sim.igtl_port()), "--segmentation", "auto", "--out",
              out.string()});
  const int status = live.wait(600.0);
  ASSERT_TRUE(fs::exists(out / "metrics.json")) << "exit " << status;
  const auto m = nlohmann::json::parse(std::ifstream(out / "metrics.json"));
  EXPECT_FALSE(m["ground_truth"].get<bool>());  // nothing of the simulator's truth reached it
  EXPECT_TRUE(m["completed"].get<bool>()) << m["stopped_reason"];
  std::printf("served session: NCC %s, location %s mm, diameter %s mm, latency p50 %s / p99 %s ms, real time %s\n",
              m["ncc_mean"].dump().c_str(), m["location_error_mm"].dump().c_str(), m["diameter_error_mm"].dump().c_str(),
              m["latency_p50_ms"].dump().c_str(), m["latency_p99_ms"].dump().c_str(), m["realtime_factor"].dump().c_str());
  EXPECT_EQ(status, 0);
  EXPECT_GT(m["us_frames"].get<int>(), 20);
  EXPECT_TRUE(fs::exists(out / "scan.igs.mhd"));
  // The arm was held at the end (the served arm logs every hold it receives).
  EXPECT_TRUE(sim.child().wait_line("hold received", 5.0).has_value());
}
