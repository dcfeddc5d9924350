// The tumour segmented in a reconstructed volume (segment_volume, mcscan segment-volume) on a real
// simulator session sweep (tests/data/segmentation/session_sweep.*: an mcscan live scan across the
// tumour, its breathing model and the session's CT tumour), against the CT and against the
// slice-contour route (segment --method sweep + mesh) on the same sweep; leaks and bad seeds.
#include <fmt/format.h>
#include <sys/wait.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/volume_segmentation.h"
#include "mcscan_test.h"

namespace mcscan::reconstruction {
namespace {

const std::string kDir = "tests/data/segmentation/session_sweep";

std::string fixture(const std::string& suffix) { return (test::source_dir() / (kDir + suffix)).string(); }

/// Runs mcscan; returns its exit code, its output in *out.
int run(const std::string& args, const test::TempDir& dir, std::string* out = nullptr) {
  const std::string log = (dir / "run.log").string();
  const int rc = WEXITSTATUS(std::system((test::mcscan_bin() + " " + args + " >" + log + " 2>&1").c_str()));
  if (out) *out = test::slurp(log);
  return rc;
}

/// The sweep's motion-compensated volume at 0.5 mm (reconstruct-volume --model), once per suite.
class SessionVolume : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir;
    // 0.5 mm with hole filling (frames about 0.4 mm apart); 0.25 mm without: empty voxels between frames.
    for (const auto& [grid, file] : {std::pair{" --spacing 0.5", "v.mha"}, {" --spacing 0.25 --no-fill-holes", "v_holes.mha"}})
      ASSERT_EQ(run("reconstruct-volume " + fixture(".igs.mha") + " --model " + fixture(".model.json") + grid + " --out " +
                        (*dir_ / file).string(),
                    *dir_),
                0);
    volume_ = new ultrasound::Volume(ultrasound::read_volume((*dir_ / "v.mha").string()));
    holes_ = new ultrasound::Volume(ultrasound::read_volume((*dir_ / "v_holes.mha").string()));
    ct_ = new Mesh(read_mesh(fixture(".ct_tumour.ply")));
  }
  static void TearDownTestSuite() {
    delete volume_, delete holes_, delete ct_, delete dir_;
  }
  static Eigen::Vector3d ct_centre() { return analyse(*ct_).centroid; }
  static test::TempDir* dir_;
  static ultrasound::Volume *volume_, *holes_;
  static Mesh* ct_;
};
test::TempDir* SessionVolume::dir_ = nullptr;
ultrasound::Volume* SessionVolume::volume_ = nullptr;
ultrasound::Volume* SessionVolume::holes_ = nullptr;
Mesh* SessionVolume::ct_ = nullptr;

// Seeded at the CT tumour's centre (as the session seeds from pre-operative imaging): a closed
// mesh that matches the CT and the slice-contour mesh of the same sweep.
TEST_F(SessionVolume, SegmentedTumourMatchesTheCtAndTheSliceRoute) {
  const VolumeSegmentation r = segment_volume(*volume_, seed_voxel_of(*volume_, ct_centre()));
  ASSERT_TRUE(r.found) << r.message;
  EXPECT_TRUE(r.bright);  // phantom 1's tumour is hyperechoic
  EXPECT_TRUE(r.properties.closed);
  EXPECT_FALSE(r.properties.self_intersecting);
  // Against the CT (docs/reconstruction.md §8: 0.39 mm, 0.14 mm, Dice 0.89, Hausdorff 3.6 mm).
  const CompareResult c = compare(r.mesh, *ct_);
  ASSERT_TRUE(c.diameter_error_mm && c.dice);
  EXPECT_LT(c.location_error_mm, 1.0);
  EXPECT_LT(*c.diameter_error_mm, 0.5);
  EXPECT_GT(*c.dice, 0.8);
  EXPECT_LT(c.hausdorff_mm, 4.5);
  // The voxel count and the mesh agree (the iso-surface bounds the region).
  EXPECT_NEAR(r.properties.volume_mm3, r.voxel_volume_mm3, 0.1 * r.voxel_volume_mm3);

  // The slice-contour route on the same sweep: segment (sweep) -> mesh --model, in the same frame.
  const test::TempDir& d = *dir_;
  ASSERT_EQ(run("segment " + fixture(".igs.mha") + " --method sweep --seed-frame 21 --seed 107,78 --out " +
                    (d / "c.json").string(),
                d),
            0);
  ASSERT_EQ(run("mesh " + fixture(".igs.mha") + " --contours " + (d / "c.json").string() + " --probe " +
                    fixture(".probe.yaml") + " --model " + fixture(".model.json") + " --out " + (d / "slices.stl").string(),
                d),
            0);
  const Mesh slices = read_mesh((d / "slices.stl").string());
  const CompareResult s = compare(slices, *ct_);
  const CompareResult vs = compare(r.mesh, slices);
  ASSERT_TRUE(s.diameter_error_mm && vs.diameter_error_mm);
  ASSERT_TRUE(vs.dice);
  EXPECT_LT(vs.location_error_mm, 0.6);
  EXPECT_LT(*vs.diameter_error_mm, 0.5);
  EXPECT_GT(*vs.dice, 0.8);
  EXPECT_LT(std::abs(c.location_error_mm - s.location_error_mm), 0.6);
  std::printf("volume route vs CT: location %.2f mm, diameter %.2f mm (error %.2f), Hausdorff %.2f mm, Dice %.3f\n"
              "slice route vs CT:  location %.2f mm, diameter %.2f mm (error %.2f), Hausdorff %.2f mm, Dice %.3f\n"
              "volume vs slices:   location %.2f mm, diameter difference %.2f mm, Dice %.3f\n",
              c.location_error_mm, *c.diameter_mm, *c.diameter_error_mm, c.hausdorff_mm, *c.dice, s.location_error_mm,
              *s.diameter_mm, *s.diameter_error_mm, s.hausdorff_mm, *s.dice, vs.location_error_mm, *vs.diameter_error_mm, *vs.dice);
}

// At 0.25 mm without hole filling, a tenth of the tumour's voxels lie empty between frames: the
// smoothing interpolates them and the tumour comes out as from the filled 0.5 mm volume.
TEST_F(SessionVolume, EmptyVoxelsBetweenFramesAreInterpolated) {
  const VolumeSegmentation filled = segment_volume(*volume_, seed_voxel_of(*volume_, ct_centre()));
  const VolumeSegmentation r = segment_volume(*holes_, seed_voxel_of(*holes_, ct_centre()));
  ASSERT_TRUE(r.found) << r.message;
  EXPECT_GT(r.unfilled_voxels, r.voxels / 10);
  EXPECT_EQ(filled.unfilled_voxels, 0u);
  const CompareResult c = compare(r.mesh, filled.mesh);
  ASSERT_TRUE(c.diameter_error_mm);
  EXPECT_LT(c.location_error_mm, 0.3);
  EXPECT_LT(*c.diameter_error_mm, 0.3);
}

// A seed in the parenchyma beside the tumour: the background region grows to the volume's border
// (or out of the imaged part): a failure with the reason, no mesh.
TEST_F(SessionVolume, LeakingSeedIsAFailureWithTheReasonNotAMesh) {
  // The corner of the imaged region nearest the volume's first voxel: parenchyma, far from the tumour.
  Eigen::Vector3i seed(-1, -1, -1);
  for (int s = 2; s < 30 && seed.x() < 0; ++s)
    for (int z = 2; z <= s && seed.x() < 0; ++z)
      for (int y = 2; y <= s && seed.x() < 0; ++y)
        for (int x = 2; x <= s && seed.x() < 0; ++x)
          if (volume_->filled[(std::size_t(z) * volume_->ny + y) * volume_->nx + x]) seed = {x, y, z};
  ASSERT_GE(seed.x(), 0);
  VolumeSegmentOptions o;
  o.polarity = VolumeSegmentOptions::Polarity::dark;  // the parenchyma is darker than the tumour
  const VolumeSegmentation r = segment_volume(*volume_, seed, o);
  EXPECT_FALSE(r.found);
  EXPECT_TRUE(r.mesh.empty());
  EXPECT_THAT(r.message, ::testing::HasSubstr("leaks"));
  EXPECT_TRUE(r.failure == VolumeSegmentation::Failure::volume_border ||
              r.failure == VolumeSegmentation::Failure::imaged_border ||
              r.failure == VolumeSegmentation::Failure::size_bound);
  // A tight size bound makes the tumour itself a leak.
  VolumeSegmentOptions tight;
  tight.max_diameter_mm = 4.0;
  const VolumeSegmentation t = segment_volume(*volume_, seed_voxel_of(*volume_, ct_centre()), tight);
  EXPECT_FALSE(t.found);
  EXPECT_EQ(t.failure, VolumeSegmentation::Failure::size_bound) << t.message;
  EXPECT_THAT(t.message, ::testing::HasSubstr("max_diameter_mm"));

  // The command: exit 3, the reason on screen, no mesh written (the JSON says why).
  const test::TempDir& d = *dir_;
  std::string out;
  const Eigen::Vector3d p = volume_->centre_of(seed.x(), seed.y(), seed.z());
  EXPECT_EQ(run(fmt::format("segment-volume {} --seed {},{},{} --polarity dark --out {} --json {}", (d / "v.mha").string(), p.x(),
                            p.y(), p.z(), (d / "leak.stl").string(), (d / "leak.json").string()),
                d, &out),
            3);
  EXPECT_THAT(out, ::testing::HasSubstr("leaks"));
  EXPECT_FALSE(std::filesystem::exists(d / "leak.stl"));
  EXPECT_FALSE(nlohmann::json::parse(std::ifstream((d / "leak.json").string()))["found"].get<bool>());
}

TEST_F(SessionVolume, SeedOutsideTheVolumeIsAnErrorNamingTheValue) {
  const Eigen::Vector3d far = volume_->origin_mm - Eigen::Vector3d(10, 0, 0);
  try {
    seed_voxel_of(*volume_, far);
    FAIL() << "no error";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "seed");
    EXPECT_THAT(e.what(), ::testing::HasSubstr(fmt::format("({:.2f}, {:.2f}, {:.2f}) mm lies outside the volume", far.x(), far.y(), far.z())));
  }
  EXPECT_THROW(segment_volume(*volume_, Eigen::Vector3i(volume_->nx, 0, 0)), InvalidArgument);
  const test::TempDir& d = *dir_;
  std::string out;
  EXPECT_EQ(run(fmt::format("segment-volume {} --seed {},{},{} --out {}", (d / "v.mha").string(), far.x(), far.y(), far.z(),
                            (d / "x.stl").string()),
                d, &out),
            2);
  EXPECT_THAT(out, ::testing::HasSubstr("lies outside the volume"));
  EXPECT_THAT(out, ::testing::HasSubstr("Seed point x,y,z"));  // the option's help line
}

// The command end to end: the mesh file it writes is the library's, and compare reads it.
TEST_F(SessionVolume, CommandWritesTheMeshCompareReads) {
  const test::TempDir& d = *dir_;
  const Eigen::Vector3d c = ct_centre();
  std::string out;
  ASSERT_EQ(run(fmt::format("segment-volume {} --seed {},{},{} --out {} --json {}", (d / "v.mha").string(), c.x(), c.y(), c.z(),
                            (d / "tumour.stl").string(), (d / "tumour.json").string()),
                d, &out),
            0)
      << out;
  EXPECT_THAT(out, ::testing::HasSubstr("closed"));
  const auto j = nlohmann::json::parse(std::ifstream((d / "tumour.json").string()));
  EXPECT_TRUE(j["found"].get<bool>());
  EXPECT_EQ(j["polarity"], "bright");
  ASSERT_EQ(run("compare " + (d / "tumour.stl").string() + " --ct " + fixture(".ct_tumour.ply") + " --json " +
                    (d / "cmp.json").string(),
                d),
            0);
  const auto cmp = nlohmann::json::parse(std::ifstream((d / "cmp.json").string()));
  EXPECT_LT(cmp["location_error_mm"].get<double>(), 1.0);
  EXPECT_TRUE(cmp["closed"].get<bool>());
}

}  // namespace
}  // namespace mcscan::reconstruction
