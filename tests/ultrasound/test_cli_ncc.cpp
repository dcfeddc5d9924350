// mcscan ncc on every real PLUS file (the executable CTest points MCSCAN_BIN at).
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

using mcscan::test::shared;

TEST(CliNcc, RunsOnEveryRealFile) {
  const std::string bin = mcscan::test::mcscan_bin();
  if (!std::filesystem::exists(bin)) GTEST_SKIP() << "mcscan not built at " << bin;
  mcscan::test::TempDir tmp;
  for (const char* f : {"NwirePhantomFreehandCropped.igs.mha", "SpinePhantomFreehand.igs.mha", "Prostate10_video.igs.mhd",
                        "Prostate10_tracker.igs.mha", "BkCurvilinearScanConvertedData.igs.mha"}) {
    SCOPED_TRACE(f);
    const std::string seq = shared(std::string("data/plus/") + f).string();
    const std::string json = (tmp / "out.json").string(), csv = (tmp / "out.csv").string(), png = (tmp / "out.png").string();
    const std::string cmd = "'" + bin + "' --log-level error ncc '" + seq + "' --json '" + json + "' --csv '" + csv +
                            "' --plot '" + png + "' > '" + (tmp / "stdout.txt").string() + "'";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    std::ifstream in(json);
    const auto j = nlohmann::json::parse(in);
    const auto s = mcscan::ultrasound::read_sequence(seq);
    EXPECT_EQ(j["frames"].size(), s.frames.size());
    if (std::string(f) == "Prostate10_tracker.igs.mha") {  // 1x1 images: constant, NCC undefined (issue 13)
      EXPECT_EQ(j["undefined_frames"].get<std::size_t>(), s.frames.size());
      EXPECT_EQ(j["summary"]["frames"].get<std::size_t>(), 0u);
      continue;
    }
    EXPECT_EQ(j["summary"]["frames"].get<std::size_t>(), s.frames.size());
    EXPECT_EQ(j["undefined_frames"].get<std::size_t>(), 0u);
    EXPECT_EQ(j["reference"]["source"], "first");  // no exhale information in these files
    const double mean = j["summary"]["mean"].get<double>();
    EXPECT_GE(mean, 0.0);
    EXPECT_LE(mean, 1.0);
    EXPECT_TRUE(std::filesystem::file_size(png) > 1000);
  }
  // Errors: a ROI outside the image, an unknown reference.
  const std::string seq = shared("data/plus/NwirePhantomFreehandCropped.igs.mha").string();
  EXPECT_NE(std::system(("'" + bin + "' --log-level off ncc '" + seq + "' --roi 150,100,100,100").c_str()), 0);
  EXPECT_NE(std::system(("'" + bin + "' --log-level off ncc '" + seq + "' --reference exhale").c_str()), 0);
  EXPECT_NE(std::system(("'" + bin + "' --log-level off ncc '" + seq + "' --reference 99").c_str()), 0);
}
