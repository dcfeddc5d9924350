#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/reconstruction/loft.h"
#include "mcscan/reconstruction/mesh.h"
#include "mcscan_test.h"
#include "synthetic.h"

namespace mcscan::reconstruction {
namespace {

int run(const std::string& args) { return WEXITSTATUS(std::system((test::mcscan_bin() + " " + args).c_str())); }

TEST(CliCompare, WritesTheDocumentedJson) {
  test::TempDir dir;
  const Mesh ct = loft(test::ellipsoid_slices(5, 4, 6, -5.8, 5.8, 30, 200), {64});
  Mesh ct_m = ct;
  for (auto& v : ct_m.vertices) v /= 1000.0;
  write_mesh((dir / "ct.stl").string(), ct_m);  // an STL in metres: --units m
  write_mesh((dir / "ct.glb").string(), ct);    // glTF is metres by the spec: read back in mm, no --units
  // cam_from_ct: translation (1, 2, 3) mm; the reconstruction sits there, 0.5 mm further along y.
  std::ofstream((dir / "ct_to_cam.txt").string()) << "1 0 0 1\n0 1 0 2\n0 0 1 3\n0 0 0 1\n";
  write_mesh((dir / "rec.stl").string(), transformed(ct, geometry::make_translation({1, 2.5, 3})));
  ASSERT_EQ(run("compare " + (dir / "rec.stl").string() + " --ct " + (dir / "ct.stl").string() + " --ct-to-cam " +
                (dir / "ct_to_cam.txt").string() + " --units m --json " + (dir / "r.json").string()),
            0);
  ASSERT_EQ(run("compare " + (dir / "rec.stl").string() + " --ct " + (dir / "ct.glb").string() + " --ct-to-cam " +
                (dir / "ct_to_cam.txt").string() + " --json " + (dir / "g.json").string()),
            0);
  const auto g = nlohmann::json::parse(std::ifstream((dir / "g.json").string()));
  EXPECT_NEAR(g["location_error_mm"].get<double>(), 0.5, 1e-3);
  EXPECT_NEAR(g["diameter_error_mm"].get<double>(), 0.0, 1e-3);
  const auto j = nlohmann::json::parse(std::ifstream((dir / "r.json").string()));
  EXPECT_NEAR(j["location_error_mm"].get<double>(), 0.5, 1e-3);
  EXPECT_NEAR(j["diameter_error_mm"].get<double>(), 0.0, 1e-3);
  EXPECT_NEAR(j["hausdorff_mm"].get<double>(), 0.5, 0.05);
  EXPECT_TRUE(j["closed"].get<bool>());
  EXPECT_GT(j["dice"].get<double>(), 0.85);
  // Without --units m the sizes differ by 1000: a clear error, exit code 2 (names --units).
  EXPECT_EQ(run("compare " + (dir / "rec.stl").string() + " --ct " + (dir / "ct.stl").string() + " 2>/dev/null"), 2);
  // Unreadable mesh and bad transform file.
  std::ofstream((dir / "bad.stl").string()) << "solid nothing\n";
  EXPECT_EQ(run("compare " + (dir / "bad.stl").string() + " --ct " + (dir / "ct.glb").string() + " 2>/dev/null"), 1);
  std::ofstream((dir / "bad.txt").string()) << "1 2 3\n";
  EXPECT_EQ(run("compare " + (dir / "rec.stl").string() + " --ct " + (dir / "ct.glb").string() +
                " --ct-to-cam " + (dir / "bad.txt").string() + " 2>/dev/null"),
            1);
}

// Binary STL is read without the assimp module (start-up, docs/performance.md): compare runs with
// the mesh and optical-flow modules missing; a PLY still needs the mesh module and says so.
TEST(CliCompare, BinaryStlsNeedNoMeshModule) {
  test::TempDir dir;
  const Mesh ct = loft(test::ellipsoid_slices(5, 4, 6, -5.8, 5.8, 30, 200), {64});
  write_mesh((dir / "ct.stl").string(), ct);
  write_mesh((dir / "ct.ply").string(), ct);
  write_mesh((dir / "rec.stl").string(), transformed(ct, geometry::make_translation({0, 0.5, 0})));
  const std::string missing = (dir / "nowhere" / "libmcscan_mesh.so").string();
  const std::string env =
      "MCSCAN_MESH_MODULE='" + missing + "' MCSCAN_VIDEO_MODULE='" + (dir / "nowhere" / "libmcscan_video.so").string() + "' ";
  const std::string rec = (dir / "rec.stl").string();
  ASSERT_EQ(run("compare " + rec + " --ct " + (dir / "ct.stl").string() + " --json " + (dir / "a.json").string()), 0);
  ASSERT_EQ(WEXITSTATUS(std::system((env + test::mcscan_bin() + " compare " + rec + " --ct " + (dir / "ct.stl").string() +
                                     " --json " + (dir / "b.json").string())
                                        .c_str())),
            0);
  EXPECT_EQ(test::slurp(dir / "a.json"), test::slurp(dir / "b.json"));
  EXPECT_NEAR(nlohmann::json::parse(test::slurp(dir / "b.json"))["location_error_mm"].get<double>(), 0.5, 1e-3);
  EXPECT_EQ(WEXITSTATUS(std::system((env + test::mcscan_bin() + " compare " + rec + " --ct " + (dir / "ct.ply").string() +
                                     " 2>" + (dir / "err.txt").string())
                                        .c_str())),
            1);
  EXPECT_THAT(test::slurp(dir / "err.txt"), ::testing::HasSubstr(missing));
}

}  // namespace
}  // namespace mcscan::reconstruction
