#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/probe.h"
#include "mcscan_test.h"

namespace us = mcscan::ultrasound;
using mcscan::test::TempDir;

TEST(Probe, DatasetFileMatchesDefaults) {
  const us::LinearProbe p = us::read_probe((mcscan::test::source_dir() / "datasets/probes/linear_intraop.yaml").string());
  const us::LinearProbe d;
  EXPECT_EQ(p.width_px, 640);
  EXPECT_EQ(p.height_px, 480);
  EXPECT_DOUBLE_EQ(p.footprint_width_mm, d.footprint_width_mm);
  EXPECT_DOUBLE_EQ(p.depth_mm, d.depth_mm);
  EXPECT_THAT(p.marker_from_transducer, mcscan::test::IsNearPose(d.marker_from_transducer, 1e-12, 1e-12));
}

TEST(Probe, PixelsMapOntoTheFootprintAndDepth) {
  const us::LinearProbe p;
  const auto t = p.transducer_from_us_image();
  EXPECT_NEAR(t.spacing_u_mm(), 38.0 / 640, 1e-12);
  EXPECT_NEAR(t.spacing_v_mm(), 40.0 / 480, 1e-12);
  // Pixel edges: the left edge of column 0 and right edge of the last column span the footprint.
  const Eigen::Vector3d left = t * mcscan::geometry::UsPixel{-0.5, -0.5};
  const Eigen::Vector3d right = t * mcscan::geometry::UsPixel{639.5, 479.5};
  EXPECT_THAT(left, mcscan::test::IsNearVector(Eigen::Vector3d(-19, 0, 0), 1e-9));
  EXPECT_THAT(right, mcscan::test::IsNearVector(Eigen::Vector3d(19, 0, 40), 1e-9));
  // The image lies in the x-z plane of D, and the 4x4 matrix round-trips through from_matrix.
  EXPECT_NEAR(t.out_of_plane_mm(Eigen::Vector3d(3, 0, 7)), 0.0, 1e-12);
  const auto back = mcscan::geometry::TransducerFromUsImage::from_matrix(t.matrix());
  EXPECT_TRUE(back.matrix().isApprox(t.matrix(), 1e-12));
  const auto px = t.pixel_of(Eigen::Vector3d(0, 0, 20));
  EXPECT_NEAR(px.u, 319.5, 1e-9);
  EXPECT_NEAR(px.v, 239.5, 1e-9);
}

TEST(Probe, YamlRoundTripAndErrors) {
  TempDir tmp;
  us::LinearProbe p;
  p.depth_mm = 60;
  p.height_px = 600;
  us::write_probe((tmp / "p.yaml").string(), p);
  const us::LinearProbe r = us::read_probe((tmp / "p.yaml").string());
  EXPECT_DOUBLE_EQ(r.depth_mm, 60);
  EXPECT_EQ(r.height_px, 600);
  auto bad = [&](const std::string& text, const std::string& field) {
    std::ofstream((tmp / "b.yaml").string()) << text;
    try {
      us::read_probe((tmp / "b.yaml").string());
      ADD_FAILURE() << "expected FileError for " << field;
    } catch (const mcscan::FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr(field));
      EXPECT_THAT(e.what(), ::testing::HasSubstr("b.yaml"));
    }
  };
  bad("depth_mm: -3\n", "depth_mm");
  bad("width_px: lots\n", "key 'width_px' must be an integer (got 'lots')");
  bad("pixel_spacing_mm: [0.1, 0.0833333]\n", "pixel_spacing_mm");
  bad("marker_from_transducer: [1, 0, 0]\n", "marker_from_transducer");
  bad("marker_from_transducer: [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n", "marker_from_transducer");
  bad("depht_mm: 40\n", "unknown key 'depht_mm' (valid: name, footprint_width_mm, depth_mm");
  bad("type: convex\n", "type");
  EXPECT_THROW(us::read_probe((tmp / "none.yaml").string()), mcscan::FileError);
}

// fuzz_probe's finding: a value yaml-cpp cannot convert deep in the file ("[0.059M- 375, ...]")
// let YAML::TypedBadConversion out of read_probe (an abort in the fuzzer, "unexpected error"
// without the file name in the CLI); every probe/marker reader now reports a FileError.
TEST(FuzzFindings, BadYamlConversionIsAFileError) {
  std::ifstream in(mcscan::test::source_dir() / "tests/data/fuzz/probe-bad-conversion.bin", std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_FALSE(bytes.empty());
  mcscan::test::TempDir tmp;
  const std::string path = (tmp / "probe.yaml").string();
  std::ofstream(path, std::ios::binary) << bytes.substr(1);
  try {
    us::read_probe(path);
    ADD_FAILURE() << "expected a FileError";
  } catch (const mcscan::FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("probe.yaml"));
  }
}
