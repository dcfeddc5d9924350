// mcscan reconstruct-volume on PLUS's SpinePhantomFreehand sweep with its device set, and its errors.
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "mcscan/ultrasound/volume.h"
#include "mcscan_test.h"

namespace mcscan::ultrasound {
namespace {

int run(const std::string& args) { return WEXITSTATUS(std::system(("'" + test::mcscan_bin() + "' " + args).c_str())); }

TEST(CliReconstructVolume, SpinePhantomWithItsPlusConfig) {
  if (!std::filesystem::exists(test::mcscan_bin())) GTEST_SKIP() << "mcscan not built";
  test::TempDir dir;
  const std::string seq = test::shared("data/plus/SpinePhantomFreehand.igs.mha").string();
  const std::string cfg = test::shared("data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml").string();
  const std::string out = (dir / "vol.nrrd").string(), log = (dir / "out.txt").string();
  ASSERT_EQ(run("reconstruct-volume '" + seq + "' --config '" + cfg + "' --spacing 0.5 --out '" + out + "' > '" + log + "'"), 0);
  const Volume v = read_volume(out);
  EXPECT_EQ(v.nx, 147);
  EXPECT_EQ(v.ny, 106);
  EXPECT_EQ(v.nz, 104);
  EXPECT_THAT(v.origin_mm, test::IsNearVector(Eigen::Vector3d(-74.5217, 165.573, 29.072), 1e-3));
  std::ifstream in(log);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_THAT(text, ::testing::HasSubstr("147 x 106 x 104"));
  // --compounding and .mha: the same grid.
  ASSERT_EQ(run("--log-level error reconstruct-volume '" + seq + "' --config '" + cfg + "' --compounding mean --no-fill-holes --out '" +
                (dir / "vol.mha").string() + "' > /dev/null"),
            0);
  EXPECT_EQ(read_volume((dir / "vol.mha").string()).nz, 104);
}

// A simulated sweep carries the PLUS/Slicer chain: it reconstructs with no calibration given, and
// its ImageToReference is TransducerToCamera * ImageToTransducer.
TEST(CliReconstructVolume, SimulatedSweepCarriesTheChain) {
  if (!std::filesystem::exists(test::mcscan_bin())) GTEST_SKIP() << "mcscan not built";
  test::TempDir dir;
  const std::string seq = (dir / "s.igs.mha").string();
  ASSERT_EQ(run("--log-level error simulate ultrasound --seconds 0.4 --mode static --out '" + seq + "' > /dev/null"), 0);
  const Sequence s = read_sequence(seq);
  ASSERT_EQ(s.frames.size(), 10u);
  for (std::size_t i = 0; i < s.frames.size(); ++i) {
    const Eigen::Matrix4d expected = *s.transform(i, "TransducerToCamera") * *s.transform(i, "ImageToTransducer");
    ASSERT_TRUE(s.transform(i, "ImageToReference"));
    EXPECT_TRUE(s.transform(i, "ImageToReference")->isApprox(expected, 1e-9)) << i;
    EXPECT_TRUE(s.transform(i, "ImageToProbe")->isApprox(*s.transform(i, "ImageToTransducer"), 1e-12)) << i;
  }
  const std::string vol = (dir / "v.nrrd").string();
  ASSERT_EQ(run("--log-level error reconstruct-volume '" + seq + "' --spacing 0.2 --out '" + vol + "' > /dev/null"), 0);
  const Volume v = read_volume(vol);
  // A static probe: every frame is the same 38 x 40 mm rectangle (diagonal 55.2 mm), so the grid
  // has no side longer than that diagonal and a diagonal at least as long (pixel scale right).
  const Eigen::Vector3d span = 0.2 * Eigen::Vector3d(v.nx - 1, v.ny - 1, v.nz - 1);
  const double diagonal = std::hypot(38.0 - 38.0 / 640, 40.0 - 40.0 / 480);
  EXPECT_LE(span.maxCoeff(), diagonal + 0.4);
  EXPECT_GE(span.norm(), diagonal - 0.6);
}

TEST(CliReconstructVolume, ErrorsNameWhatIsMissing) {
  if (!std::filesystem::exists(test::mcscan_bin())) GTEST_SKIP() << "mcscan not built";
  test::TempDir dir;
  const std::string seq = test::shared("data/plus/SpinePhantomFreehand.igs.mha").string();
  const std::string err = (dir / "err.txt").string();
  auto output = [&] {  // the message goes to stdout or stderr (spdlog)
    std::ifstream in(err);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  // Without the device set there is no ImageToProbe: the message lists the transforms there are.
  EXPECT_NE(run("reconstruct-volume '" + seq + "' --out '" + (dir / "v.mha").string() + "' > '" + err + "' 2>&1"), 0);
  EXPECT_THAT(output(), ::testing::HasSubstr("ProbeToTracker"));
  EXPECT_THAT(output(), ::testing::HasSubstr("--config"));
  EXPECT_FALSE(std::filesystem::exists(dir / "v.mha"));
  const std::string cfg = test::shared("data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml").string();
  EXPECT_NE(run("reconstruct-volume '" + seq + "' --config '" + cfg + "' --out '" + (dir / "v.png").string() + "' > '" + err + "' 2>&1"), 0);
  EXPECT_THAT(output(), ::testing::HasSubstr(".nrrd"));
  EXPECT_NE(run("reconstruct-volume '" + seq + "' --config '" + (dir / "none.xml").string() + "' --out '" +
                (dir / "v.mha").string() + "' 2> /dev/null"),
            0);
}

}  // namespace
}  // namespace mcscan::ultrasound
