// io: ITK/Slicer .tfm registrations (LPS <-> RAS, "from parent"), checked against hand-worked
// Slicer files.
#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/transform_file.h"
#include "mcscan_test.h"

namespace mcscan::io {
namespace {

using ::testing::HasSubstr;

using test::spit;

std::string tfm(const std::string& type, const std::string& params, const std::string& fixed = "0 0 0") {
  return "#Insight Transform File V1.0\n#Transform 0\nTransform: " + type + "\nParameters: " + params +
         "\nFixedParameters: " + fixed + "\n";
}

TEST(TransformFile, SlicerTranslationIsInvertedAndFlippedToRas) {
  test::TempDir dir;
  // Slicer saves a node whose ToParent (RAS) translates by (10, 20, 30) as the inverse, in LPS:
  // FromParent RAS (-10, -20, -30) -> LPS (10, 20, -30).
  spit(dir / "t.tfm", tfm("AffineTransform_double_3_3", "1 0 0 0 1 0 0 0 1 10 20 -30"));
  EXPECT_TRUE(is_itk_transform_file((dir / "t.tfm").string()));
  const Eigen::Isometry3d t = read_registration_tfm((dir / "t.tfm").string());
  EXPECT_THAT(t, test::IsNearPose(geometry::make_translation({10, 20, 30}), 1e-12, 1e-12));
}

TEST(TransformFile, SlicerRotationAboutX) {
  test::TempDir dir;
  // ToParent RAS = +90 deg about x; the file holds C * R^T * C = [1 0 0; 0 0 -1; 0 1 0].
  spit(dir / "r.tfm", tfm("AffineTransform_double_3_3", "1 0 0 0 0 -1 0 1 0 0 0 0"));
  const Eigen::Isometry3d t = read_registration_tfm((dir / "r.tfm").string());
  EXPECT_THAT(t, test::IsNearPose(geometry::make_isometry({M_PI / 2, 0, 0}, {0, 0, 0}), 1e-12, 1e-12));
}

TEST(TransformFile, CentreOfRotationAndItkTypes) {
  test::TempDir dir;
  // ITK: x' = A (x - c) + t + c. 90 deg about z around c = (1, 0, 0): (2, 0, 0) -> (1, 1, 0).
  spit(dir / "c.tfm", tfm("AffineTransform_double_3_3", "0 -1 0 1 0 0 0 0 1 0 0 0", "1 0 0"));
  const Eigen::Matrix4d m = read_itk_transform((dir / "c.tfm").string());
  EXPECT_TRUE((m * Eigen::Vector4d(2, 0, 0, 1)).isApprox(Eigen::Vector4d(1, 1, 0, 1), 1e-12));
  // Euler3D (ZXY by default), VersorRigid3D and Translation agree with the same rotation.
  spit(dir / "e.tfm", tfm("Euler3DTransform_double_3_3", "0 0 1.5707963267948966 0 0 0", "1 0 0 0"));
  EXPECT_TRUE(read_itk_transform((dir / "e.tfm").string()).isApprox(m, 1e-12));
  spit(dir / "v.tfm", tfm("VersorRigid3DTransform_double_3_3", "0 0 0.7071067811865476 0 0 0", "1 0 0"));
  EXPECT_TRUE(read_itk_transform((dir / "v.tfm").string()).isApprox(m, 1e-12));
  spit(dir / "tr.tfm", tfm("TranslationTransform_double_3_3", "1 2 3", ""));
  const Eigen::Matrix4d translation = geometry::make_translation({1, 2, 3}).matrix();
  EXPECT_TRUE(read_itk_transform((dir / "tr.tfm").string()).isApprox(translation));
  // A composite applies its last transform first: x' = T1(T2(x)).
  spit(dir / "k.tfm", "#Insight Transform File V1.0\n#Transform 0\nTransform: CompositeTransform_double_3_3\n"
                      "#Transform 1\nTransform: TranslationTransform_double_3_3\nParameters: 5 0 0\nFixedParameters:\n"
                      "#Transform 2\nTransform: AffineTransform_double_3_3\nParameters: 0 -1 0 1 0 0 0 0 1 0 0 0\n"
                      "FixedParameters: 0 0 0\n");
  const Eigen::Vector4d p = read_itk_transform((dir / "k.tfm").string()) * Eigen::Vector4d(1, 0, 0, 1);
  EXPECT_TRUE(p.isApprox(Eigen::Vector4d(5, 1, 0, 1), 1e-12));
}

TEST(TransformFile, WriteReadRoundTrip) {
  test::TempDir dir;
  const Eigen::Isometry3d cam_from_ct = geometry::make_isometry({0.3, -0.7, 1.1}, {12.5, -40, 85});
  write_registration_tfm((dir / "w.tfm").string(), cam_from_ct.matrix());
  std::ifstream in(dir / "w.tfm");
  std::string first;
  std::getline(in, first);
  EXPECT_EQ(first, "#Insight Transform File V1.0");
  EXPECT_THAT(read_registration_tfm((dir / "w.tfm").string()), test::IsNearPose(cam_from_ct, 1e-12, 1e-9));
  // What is on disk is the LPS inverse: its translation is C * (-R^T t).
  const Eigen::Matrix4d m = read_itk_transform((dir / "w.tfm").string());
  const Eigen::Vector3d expected = Eigen::Vector3d(-1, -1, 1).asDiagonal() * (cam_from_ct.inverse().translation());
  EXPECT_TRUE((m.block<3, 1>(0, 3).isApprox(expected, 1e-9)));
}

TEST(TransformFile, ErrorsNameTheFileAndLine) {
  test::TempDir dir;
  auto expect_error = [&](const std::string& text, const std::string& part) {
    spit(dir / "b.tfm", text);
    try {
      read_registration_tfm((dir / "b.tfm").string());
      ADD_FAILURE() << "expected FileError for " << part;
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), HasSubstr("b.tfm"));
      EXPECT_THAT(e.what(), HasSubstr(part));
    }
  };
  expect_error("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not an ITK transform file");
  expect_error(tfm("BSplineTransform_double_3_3", "1 2 3"), "unsupported transform type");
  expect_error(tfm("AffineTransform_double_2_2", "1 0 0 1 0 0"), "only 3D");
  expect_error(tfm("AffineTransform_double_3_3", "1 0 0 0 1 0 0 0 1 0 0"), "expected 12 Parameters");
  expect_error(tfm("AffineTransform_double_3_3", "1 0 0 0 1 0 0 0 1 0 0 x"), "line 4");
  expect_error(tfm("AffineTransform_double_3_3", "2 0 0 0 2 0 0 0 2 0 0 0"), "rigid");
  EXPECT_THROW(write_registration_tfm((dir / "s.tfm").string(), Eigen::Matrix4d::Zero()), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::io
