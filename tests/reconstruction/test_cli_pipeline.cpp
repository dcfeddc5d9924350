// mcscan segment -> mesh -> compare on the real Prostate10 TRUS sweep, and bad input at the CLI.
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/reconstruction/mesh.h"
#include "mcscan_test.h"

namespace mcscan::reconstruction {
namespace {

int run(const std::string& args) {
  return WEXITSTATUS(std::system((test::mcscan_bin() + " " + args + " >/dev/null 2>&1").c_str()));
}

// Runs mcscan; returns its exit code and (in *out) what it printed.
int run(const std::string& args, const test::TempDir& dir, std::string* out) {
  const std::string log = (dir / "run.log").string();
  const int rc = WEXITSTATUS(std::system((test::mcscan_bin() + " " + args + " >" + log + " 2>&1").c_str()));
  std::ifstream in(log);
  *out = std::string(std::istreambuf_iterator<char>(in), {});
  return rc;
}

TEST(CliPipeline, SegmentMeshCompareOnProstate10) {
  test::TempDir dir;
  const std::string video = test::shared("data/plus/Prostate10_video.igs.mhd").string();
  const std::string tracker = test::shared("data/plus/Prostate10_tracker.igs.mha").string();
  const std::string contours = (dir / "c.json").string(), overlay = (dir / "o.png").string();
  // The default method (sweep) seeded at the gland's centre on the middle frame, as docs/reconstruction.md.
  ASSERT_EQ(run("segment " + video + " --seed-frame 5 --seed 367,240 --out " + contours + " --overlay " + overlay), 0);
  EXPECT_TRUE(std::filesystem::file_size(overlay) > 10000);
  const auto c = nlohmann::json::parse(std::ifstream(contours));
  EXPECT_EQ(c["frames"].size(), 10u);
  std::ofstream((dir / "probe.yaml").string()) << "spacing_mm: [0.3, 0.3]\n";
  const std::string common = "mesh " + video + " --poses " + tracker + " --pose-transform ToolToTracker --contours " +
                             contours + " --probe " + (dir / "probe.yaml").string();
  ASSERT_EQ(run(common + " --out " + (dir / "loft.stl").string() + " --json " + (dir / "loft.json").string()), 0);
  ASSERT_EQ(run(common + " --method wrap --out " + (dir / "wrap.ply").string()), 0);
  const auto m = nlohmann::json::parse(std::ifstream((dir / "loft.json").string()));
  EXPECT_TRUE(m["closed"].get<bool>());
  EXPECT_EQ(m["slices"].get<int>(), 9);
  EXPECT_GT(m["volume_mm3"].get<double>(), 15000.0);
  EXPECT_LT(m["volume_mm3"].get<double>(), 70000.0);  // the whole gland (both lobes): 49 400 mm^3
  // Loft and wrap of the same contours agree closely.
  ASSERT_EQ(run("compare " + (dir / "wrap.ply").string() + " --ct " + (dir / "loft.stl").string() + " --json " +
                (dir / "cmp.json").string()),
            0);
  const auto r = nlohmann::json::parse(std::ifstream((dir / "cmp.json").string()));
  EXPECT_LT(r["location_error_mm"].get<double>(), 1.0);
  EXPECT_LT(r["diameter_error_mm"].get<double>(), 2.0);
  EXPECT_GT(r["dice"].get<double>(), 0.9);

  // Bad input: every one a clear error, never a crash; 2 for a bad option value or a missing
  // input file, 1 for malformed input data (README "Exit codes").
  EXPECT_EQ(run("mesh " + video + " --poses " + tracker + " --pose-transform NoSuchTransform --contours " + contours +
                " --out " + (dir / "x.stl").string()),
            2);
  EXPECT_EQ(run(common + " --out " + (dir / "x.xyz").string()), 2);  // unknown mesh extension
  std::ofstream((dir / "bad.json").string()) << R"({"format":"mcscan-contours","version":1,"frames":[{"frame":0,"points_px":[[1,1],[2,2]]}]})";
  EXPECT_EQ(run("mesh " + video + " --contours " + (dir / "bad.json").string() + " --out " + (dir / "x.stl").string()), 1);
  EXPECT_EQ(run("segment " + video + " --seed 9999,1 --out " + (dir / "x.json").string()), 2);
  EXPECT_EQ(run("segment " + video + " --method masks " + (dir / "nowhere").string() + " --out " + (dir / "x.json").string()), 2);
  EXPECT_EQ(run("segment " + video + " --method fancy --out " + (dir / "x.json").string()), 2);
  EXPECT_EQ(run("segment " + (dir / "missing.mha").string() + " --out " + (dir / "x.json").string()), 2);
  // Issue 15: an unknown --reference is refused naming the option, the value and the transforms
  // the pose file has (it was blamed on the pose transform); an alpha that would need a 10^12
  // wrap grid is refused naming the cap (it took 1.8 GB).
  std::string out;
  EXPECT_EQ(run(common + " --reference NopeToTracker --out " + (dir / "x.stl").string(), dir, &out), 2);
  EXPECT_THAT(out, ::testing::HasSubstr("--reference: no frame of " + tracker + " has the transform 'NopeToTracker'; "
                                        "its transforms: ToolToTracker"));
  EXPECT_EQ(run(common + " --method wrap --alpha 1e-4 --out " + (dir / "x.stl").string(), dir, &out), 2);  // a bad option value
  EXPECT_THAT(out, ::testing::HasSubstr("MCSCAN_MAX_WRAP_RESOLUTION"));
  EXPECT_FALSE(std::filesystem::exists(dir / "x.stl"));
}

}  // namespace
}  // namespace mcscan::reconstruction
