// Probe calibration check on PLUS's real SpinePhantom device set and sequence (tests/data/plus).
#include "mcscan/calibration/probe_check.h"

#include <sys/wait.h>

#include <cstdlib>
#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace {

using namespace mcscan;

const std::string kDeviceSet = test::shared("data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml").string();

TEST(ProbeCheck, SpinePhantomImageToProbeIsAPlausibleLinearProbeCalibration) {
  const Eigen::Matrix4d probe_from_image = calibration::read_plus_transform(kDeviceSet, "Image", "Probe");
  EXPECT_NEAR(probe_from_image(0, 3), 15.3978, 1e-9);
  EXPECT_NEAR(probe_from_image(2, 2), 0.0803604, 1e-9);
  ultrasound::ReadOptions ro;
  ro.header_only = true;
  const ultrasound::Sequence seq = ultrasound::read_sequence(test::shared("data/plus/SpinePhantomFreehand.igs.mha").string(), ro);
  ASSERT_EQ(seq.width, 820);
  // The sequence stores pixels (ElementSpacing 1): all the scale is in the calibration.
  EXPECT_EQ(seq.spacing_mm, Eigen::Vector3d(1, 1, 1));
  const auto c = calibration::check_image_to_probe(probe_from_image, seq.width, seq.height);
  // About 0.08 mm per pixel, nearly isotropic, axes within a few degrees of orthogonal.
  EXPECT_NEAR(c.spacing_mm.x(), 0.0854, 0.001);
  EXPECT_NEAR(c.spacing_mm.y(), 0.0790, 0.001);
  EXPECT_LT(std::abs(c.spacing_mm.x() / c.spacing_mm.y() - 1.0), 0.1);
  EXPECT_LT(c.skew_deg, 5.0);
  EXPECT_FALSE(c.mirrored);
  // The 820 x 616 image spans about 70 x 49 mm: a linear probe's aperture and imaging depth.
  EXPECT_NEAR(c.width_mm.norm(), 70.0, 1.0);
  EXPECT_NEAR(c.height_mm.norm(), 48.6, 1.0);
  EXPECT_NEAR(c.rotation.determinant(), 1.0, 1e-9);
}

TEST(ProbeCheck, ErrorsNameTheFileAndTheTransform) {
  try {  // a transform the file does not have: a bad argument, with the ones it has
    calibration::read_plus_transform(kDeviceSet, "Image", "Transducer");
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("From=\"Image\" To=\"Transducer\""));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("it has ImageToProbe"));
  }
  EXPECT_THROW(calibration::read_plus_transform("/nonexistent.xml", "Image", "Probe"), FileError);
  test::TempDir tmp;
  const std::string bad = (tmp / "bad.xml").string();
  std::ofstream(bad) << "<PlusConfiguration><CoordinateDefinitions><Transform From=\"Image\" To=\"Probe\" Matrix=\"1 0 0\"/>"
                        "</CoordinateDefinitions></PlusConfiguration>";
  try {
    calibration::read_plus_transform(bad, "Image", "Probe");
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("ImageToProbe"));
  }
  Eigen::Matrix4d zero = Eigen::Matrix4d::Identity();
  zero.col(1).setZero();
  EXPECT_THROW(calibration::check_image_to_probe(zero, 10, 10), InvalidArgument);
}

TEST(ProbeCheckCli, AcceptsThePlusCalibrationAndRefusesBadInput) {
  const std::string bin = test::mcscan_bin();
  if (!std::filesystem::exists(bin)) GTEST_SKIP() << "mcscan not built at " << bin;
  const std::string seq = test::shared("data/plus/SpinePhantomFreehand.igs.mha").string();
  auto code = [](const std::string& cmd) {
    const int s = std::system((cmd + " > /dev/null 2>&1").c_str());
    return WIFEXITED(s) ? WEXITSTATUS(s) : -1;
  };
  const std::string base = "'" + bin + "' calibrate probe-check '" + kDeviceSet + "' --sequence '" + seq + "'";
  EXPECT_EQ(code(base), 0);
  EXPECT_EQ(code(base + " --to Transducer"), 2);  // no such transform in the file
  // Prostate10_video has ElementSpacing 0.3: the calibration's scale would apply twice.
  EXPECT_EQ(code("'" + bin + "' calibrate probe-check '" + kDeviceSet + "' --sequence '" +
                 test::shared("data/plus/Prostate10_video.igs.mhd").string() + "'"),
            3);  // implausible: a result not usable
}

}  // namespace
