// ultrasound: PLUS device-set XML (the real SpinePhantom configuration of the PLUS samples).
#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/plus_config.h"
#include "mcscan/ultrasound/volume.h"
#include "mcscan_test.h"

namespace mcscan::ultrasound {
namespace {

using ::testing::HasSubstr;

const std::string kConfig = test::shared("data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml").string();

TEST(PlusConfig, ReadsTheSpinePhantomCalibration) {
  const PlusConfig c = read_plus_config(kConfig);
  ASSERT_EQ(c.transforms.size(), 2u);
  EXPECT_EQ(c.transforms[0].from, "Image");
  EXPECT_EQ(c.transforms[0].to, "Probe");
  ASSERT_TRUE(c.transforms[0].error);
  EXPECT_DOUBLE_EQ(*c.transforms[0].error, 1.68149);
  const Eigen::Matrix4d m = image_to_probe(c);
  EXPECT_DOUBLE_EQ(m(0, 1), 0.0785919);
  EXPECT_DOUBLE_EQ(m(1, 3), 49.5705);
  EXPECT_DOUBLE_EQ(m(2, 2), 0.0803604);
  // About 0.08 mm per pixel: 820 x 616 pixels image 66 x 52 mm.
  EXPECT_NEAR(m.col(0).head<3>().norm(), 0.0856, 1e-3);
  EXPECT_NEAR(m.col(1).head<3>().norm(), 0.0790, 1e-3);
  // Chains invert where needed: Reference -> Phantom is the inverse of PhantomToReference.
  const auto ref_to_phantom = c.find("Reference", "Phantom");
  ASSERT_TRUE(ref_to_phantom);
  EXPECT_TRUE((*ref_to_phantom * c.transforms[1].matrix).isIdentity(1e-12));
  EXPECT_FALSE(c.find("Image", "Reference"));  // not connected without the tracker poses
}

TEST(PlusConfig, ScaledRigidRemovesTheCalibrationShear) {
  double shear = 0;
  const auto t = scaled_rigid(image_to_probe(read_plus_config(kConfig)), &shear);
  EXPECT_NEAR(shear, 2.7, 0.2);
  EXPECT_NEAR(t.spacing_u_mm(), 0.0856, 1e-3);
  // The image centre lands about 1 mm from where the affine puts it (the shear over a 25 mm lever).
  const Eigen::Matrix4d m = image_to_probe(read_plus_config(kConfig));
  const Eigen::Vector3d affine = (m * Eigen::Vector4d(410, 308, 0, 1)).head<3>();
  const double d = (t * geometry::UsPixel{410, 308} - affine).norm();
  std::printf("SpinePhantom calibration: shear %.2f deg, image centre moved %.2f mm by removing it\n", shear, d);
  EXPECT_LT(d, 1.5);
}

TEST(PlusConfig, VolumeReconstructionSettings) {
  const VolumeOptions o = volume_options_from_plus(read_plus_config(kConfig).volume_reconstruction, kConfig);
  EXPECT_DOUBLE_EQ(o.spacing_mm, 0.5);
  EXPECT_EQ(o.compounding, Compounding::max);
  EXPECT_TRUE(o.fill_holes);
  EXPECT_EQ(o.clip, cv::Rect(0, 0, 820, 616));
  EXPECT_THROW(volume_options_from_plus({{"Interpolation", "LINEAR"}}, "x.xml"), FileError);
  EXPECT_THROW(volume_options_from_plus({{"OutputSpacing", "0.5 0.5"}}, "x.xml"), FileError);
  EXPECT_THROW(volume_options_from_plus({{"CompoundingMode", "MEDIAN"}}, "x.xml"), FileError);
}

TEST(PlusConfig, ErrorsNameTheFileAndElement) {
  test::TempDir dir;
  auto expect_error = [&](const std::string& text, const std::string& part) {
    std::ofstream(dir / "b.xml") << text;
    try {
      image_to_probe(read_plus_config((dir / "b.xml").string()));
      ADD_FAILURE() << "expected FileError for " << part;
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), HasSubstr("b.xml"));
      EXPECT_THAT(e.what(), HasSubstr(part));
    }
  };
  expect_error("<PlusConfiguration><CoordinateDefinitions>", "not valid XML");
  expect_error("<Other/>", "PlusConfiguration");
  expect_error("<PlusConfiguration><CoordinateDefinitions><Transform From=\"Image\" To=\"Probe\"/>"
               "</CoordinateDefinitions></PlusConfiguration>", "missing attribute Matrix");
  expect_error("<PlusConfiguration><CoordinateDefinitions><Transform From=\"Image\" To=\"Probe\" Matrix=\"1 0 0\"/>"
               "</CoordinateDefinitions></PlusConfiguration>", "expected 16 numbers");
  expect_error("<PlusConfiguration><CoordinateDefinitions><Transform From=\"Phantom\" To=\"Reference\" "
               "Matrix=\"1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\"/></CoordinateDefinitions></PlusConfiguration>",
               "no ImageToProbe calibration");
  EXPECT_THROW(read_plus_config((dir / "missing.xml").string()), FileError);
}

}  // namespace
}  // namespace mcscan::ultrasound
