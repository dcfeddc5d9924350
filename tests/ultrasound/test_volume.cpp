// ultrasound: volume reconstruction (pixel nearest neighbour, compounding, stick hole filling) on
// synthetic sweeps with known answers and on PLUS's real SpinePhantomFreehand sweep.
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/plus_config.h"
#include "mcscan/ultrasound/volume.h"
#include "mcscan_test.h"

namespace mcscan::ultrasound {
namespace {

// Frames of 20 x 10 pixels of 0.5 mm, frame k in the plane z = k * step_mm; pixel value f(k, u, v).
Sequence sweep(int frames, double step_mm, const std::function<int(int, int, int)>& f,
               std::vector<std::optional<Eigen::Matrix4d>>* poses) {
  Sequence s;
  s.width = 20, s.height = 10;
  for (int k = 0; k < frames; ++k) {
    SequenceFrame fr;
    fr.image = cv::Mat(10, 20, CV_8UC1);
    for (int v = 0; v < 10; ++v)
      for (int u = 0; u < 20; ++u) fr.image.at<std::uint8_t>(v, u) = std::uint8_t(f(k, u, v));
    s.frames.push_back(fr);
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    m(0, 0) = m(1, 1) = 0.5;
    m(2, 3) = k * step_mm;
    poses->push_back(m);
  }
  return s;
}

TEST(Volume, EveryPixelLandsInItsVoxel) {
  std::vector<std::optional<Eigen::Matrix4d>> poses;
  const Sequence s = sweep(6, 0.5, [](int k, int u, int v) { return 10 * k + u + 3 * v; }, &poses);
  VolumeOptions o;
  o.spacing_mm = 0.5;
  const VolumeReport r = reconstruct_volume(s, poses, o);
  const Volume& v = r.volume;
  EXPECT_EQ(v.nx, 20);
  EXPECT_EQ(v.ny, 10);
  EXPECT_EQ(v.nz, 6);
  EXPECT_EQ(r.pasted_voxels, v.voxels.size());
  EXPECT_EQ(r.hole_filled_voxels, 0u);
  for (int k = 0; k < 6; ++k)
    for (int y = 0; y < 10; ++y)
      for (int x = 0; x < 20; ++x) ASSERT_EQ(v.at(x, y, k), 10 * k + x + 3 * y) << x << " " << y << " " << k;
  EXPECT_TRUE(v.centre_of(3, 4, 5).isApprox(Eigen::Vector3d(1.5, 2.0, 2.5)));
}

TEST(Volume, SticksFillTheGapsBetweenFramesLinearly) {
  std::vector<std::optional<Eigen::Matrix4d>> poses;
  const Sequence s = sweep(3, 1.5, [](int k, int, int) { return 30 * k; }, &poses);  // 3 voxels apart
  VolumeOptions o;
  o.spacing_mm = 0.5;
  const VolumeReport r = reconstruct_volume(s, poses, o);
  ASSERT_EQ(r.volume.nz, 7);
  EXPECT_EQ(r.hole_filled_voxels, std::size_t(20 * 10 * 4));
  const int expected[7] = {0, 10, 20, 30, 40, 50, 60};
  for (int z = 0; z < 7; ++z) EXPECT_EQ(r.volume.at(7, 4, z), expected[z]) << z;
  o.fill_holes = false;
  EXPECT_EQ(reconstruct_volume(s, poses, o).volume.at(7, 4, 1), 0);
  o.fill_holes = true;
  o.stick_length_vox = 2;  // the gap needs a stick of 3: left empty
  EXPECT_EQ(reconstruct_volume(s, poses, o).hole_filled_voxels, 0u);
}

TEST(Volume, CompoundingMeanMaxLatest) {
  std::vector<std::optional<Eigen::Matrix4d>> poses;
  const Sequence s = sweep(3, 0.0, [](int k, int, int) { return k == 1 ? 200 : 100; }, &poses);  // same plane
  VolumeOptions o;
  o.spacing_mm = 0.5;
  o.compounding = Compounding::mean;
  EXPECT_EQ(reconstruct_volume(s, poses, o).volume.at(2, 2, 0), 133);
  o.compounding = Compounding::max;
  EXPECT_EQ(reconstruct_volume(s, poses, o).volume.at(2, 2, 0), 200);
  o.compounding = Compounding::latest;
  EXPECT_EQ(reconstruct_volume(s, poses, o).volume.at(2, 2, 0), 100);
}

TEST(Volume, BadInputs) {
  std::vector<std::optional<Eigen::Matrix4d>> poses;
  const Sequence s = sweep(3, 0.5, [](int, int, int) { return 1; }, &poses);
  auto skipped = poses;
  skipped[1].reset();
  const VolumeReport r = reconstruct_volume(s, skipped, {});
  EXPECT_EQ(r.frames_used, 2u);
  EXPECT_EQ(r.frames_skipped, 1u);
  EXPECT_THAT(r.warnings.at(0), ::testing::HasSubstr("frame 1"));
  std::vector<std::optional<Eigen::Matrix4d>> none(3);
  EXPECT_THROW(reconstruct_volume(s, none, {}), InvalidArgument);
  VolumeOptions tiny;
  tiny.spacing_mm = 1e-4;
  EXPECT_THROW(reconstruct_volume(s, poses, tiny), InvalidArgument);  // grid too large
  VolumeOptions bad;
  bad.spacing_mm = -1;
  EXPECT_THROW(reconstruct_volume(s, poses, bad), InvalidArgument);
}

TEST(Volume, MhaAndNrrdRoundTrip) {
  std::vector<std::optional<Eigen::Matrix4d>> poses;
  const Sequence s = sweep(4, 0.5, [](int k, int u, int v) { return 7 * k + u * v; }, &poses);
  Volume v = reconstruct_volume(s, poses, {}).volume;
  v.origin_mm = {-12.5, 3.25, 40};
  test::TempDir dir;
  for (const char* name : {"v.mha", "v.nrrd"}) {
    SCOPED_TRACE(name);
    write_volume((dir / name).string(), v);
    const Volume back = read_volume((dir / name).string());
    EXPECT_EQ(back.nx, v.nx);
    EXPECT_EQ(back.nz, v.nz);
    EXPECT_DOUBLE_EQ(back.spacing_mm, v.spacing_mm);
    EXPECT_TRUE(back.origin_mm.isApprox(v.origin_mm));
    EXPECT_EQ(back.voxels, v.voxels);
  }
  EXPECT_THROW(write_volume((dir / "v.png").string(), v), InvalidArgument);
}

// PLUS's SpinePhantomFreehand with its device set: ImageToReference = ReferenceToTracker^-1 *
// ProbeToTracker * ImageToProbe, NEAREST_NEIGHBOR, MAXIMUM, stick hole filling, 0.5 mm.
struct Spine {
  Sequence seq = read_sequence(test::shared("data/plus/SpinePhantomFreehand.igs.mha").string());
  std::string config = test::shared("data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml").string();
  PlusConfig plus = read_plus_config(config);
  std::vector<NamedTransform> fixed() const {
    std::vector<NamedTransform> f;
    for (const auto& t : plus.transforms) f.push_back({t.from, t.to, t.matrix});
    return f;
  }
};

TEST(Volume, SpinePhantomChainIsPlusImageToReference) {
  const Spine s;
  const auto chain = image_to_frame(s.seq, "Reference", s.fixed());
  ASSERT_EQ(chain.size(), 21u);
  for (std::size_t i = 0; i < chain.size(); ++i) {
    ASSERT_TRUE(chain[i]) << i;
    const Eigen::Matrix4d expected = s.seq.transform(i, "ReferenceToTracker")->inverse() *
                                     *s.seq.transform(i, "ProbeToTracker") * image_to_probe(s.plus);
    EXPECT_TRUE(chain[i]->isApprox(expected, 1e-12)) << i;
  }
}

TEST(Volume, SpinePhantomMatchesPlusGeometry) {
  const Spine s;
  const VolumeOptions o = volume_options_from_plus(s.plus.volume_reconstruction, s.config);
  const VolumeReport r = reconstruct_volume(s.seq, image_to_frame(s.seq, "Reference", s.fixed()), o);
  const Volume& v = r.volume;
  std::printf("SpinePhantom: %d x %d x %d voxels, origin (%.4f, %.4f, %.4f) mm; %.1f%% pasted, %.1f%% filled\n", v.nx, v.ny,
              v.nz, v.origin_mm.x(), v.origin_mm.y(), v.origin_mm.z(), 100.0 * double(r.pasted_voxels) / double(v.voxels.size()),
              100.0 * double(r.hole_filled_voxels) / double(v.voxels.size()));
  EXPECT_EQ(r.frames_used, 21u);
  // PLUS's own reconstruction of this sweep with this configuration (PlusLibData
  // SpinePhantomFreehandReconstructed.mha): 147 x 106 x 104 voxels at 0.5 mm, Offset
  // -74.5217 165.573 29.072 in the Reference frame.
  EXPECT_EQ(v.nx, 147);
  EXPECT_EQ(v.ny, 106);
  EXPECT_EQ(v.nz, 104);
  EXPECT_THAT(v.origin_mm, test::IsNearVector(Eigen::Vector3d(-74.5217, 165.573, 29.072), 1e-3));
  // Nearest neighbour + maximum: the voxel each pixel went to holds at least that pixel's value.
  const auto chain = image_to_frame(s.seq, "Reference", s.fixed());
  std::size_t checked = 0, outside = 0;
  for (std::size_t k : {0u, 10u, 20u}) {
    const cv::Mat& img = s.seq.frames[k].image;
    for (int row = 0; row < img.rows; row += 7)
      for (int col = 0; col < img.cols; col += 7) {
        const Eigen::Vector3d p = (*chain[k] * Eigen::Vector4d(col, row, 0, 1)).head<3>();
        const Eigen::Vector3d g = (p - v.origin_mm) / v.spacing_mm;
        const int x = int(std::lround(g.x())), y = int(std::lround(g.y())), z = int(std::lround(g.z()));
        if (!(x >= 0 && y >= 0 && z >= 0 && x < v.nx && y < v.ny && z < v.nz)) {
          ++outside;  // PLUS's extent, floor(span / spacing) + 1, drops pixels rounding past the last voxel
          continue;
        }
        ASSERT_GE(v.at(x, y, z), img.at<std::uint8_t>(row, col));
        ++checked;
      }
  }
  EXPECT_GT(checked, 20000u);
  EXPECT_LT(outside, checked / 100);
}

}  // namespace
}  // namespace mcscan::ultrasound
