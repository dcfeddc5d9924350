#include <nlohmann/json.hpp>

#include <fstream>
#include <iostream>
#include <map>

#include "mcscan/core/error.h"
#include "mcscan/io/transform_file.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/loft.h"
#include "mcscan_test.h"
#include "synthetic.h"

namespace mcscan::reconstruction {
namespace {

Mesh ellipsoid(double a, double b, double c, const Eigen::Isometry3d& pose = Eigen::Isometry3d::Identity()) {
  return loft(test::ellipsoid_slices(a, b, c, -0.97 * c, 0.97 * c, 49, 300, pose), {96});
}

TEST(Compare, IdenticalMeshesAgree) {
  const Mesh m = ellipsoid(6, 5, 8);
  const CompareResult r = compare(m, m);
  EXPECT_TRUE(r.closed);
  EXPECT_NEAR(r.location_error_mm, 0.0, 1e-9);
  EXPECT_NEAR(*r.diameter_error_mm, 0.0, 1e-9);
  EXPECT_NEAR(r.hausdorff_mm, 0.0, 1e-6);
  EXPECT_GT(*r.dice, 0.999);
}

TEST(Compare, KnownOffsetScaleAndRegistration) {
  // CT: a sphere of radius 5 mm in metres, registered by cam_from_ct; reconstruction: radius 5.5,
  // 1.2 mm off along x in cam.
  const auto cam_from_ct = geometry::make_isometry({0.1, 0.2, 0.3}, {10, 20, 30});
  Mesh ct = ellipsoid(5, 5, 5);
  for (auto& v : ct.vertices) v /= 1000.0;
  const Mesh rec = ellipsoid(5.5, 5.5, 5.5, geometry::make_translation(cam_from_ct * Eigen::Vector3d(1.2, 0, 0)));
  CompareOptions opt;
  opt.cam_from_ct = cam_from_ct;
  opt.ct_scale_to_mm = 1000.0;
  const CompareResult r = compare(rec, ct, opt);
  EXPECT_NEAR(r.location_error_mm, 1.2, 0.01);
  EXPECT_NEAR(*r.ct_diameter_mm, 10.0, 0.1);  // truncated caps: slightly smaller than 10
  EXPECT_NEAR(*r.diameter_error_mm, 1.0, 0.05);
  // Spheres r=5 and r=5.5, centres 1.2 apart: Hausdorff = 1.2 + 0.5 (far side).
  EXPECT_NEAR(r.hausdorff_mm, 1.7, 0.1);
  EXPECT_GT(r.mean_surface_distance_mm, 0.5);
  EXPECT_LT(r.mean_surface_distance_mm, 1.7);
  // Dice of two balls: exact lens volume.
  const double R1 = 5.5, R2 = 5.0, dd = 1.2;
  const double lens = M_PI * std::pow(R1 + R2 - dd, 2) *
                      (dd * dd + 2 * dd * R2 - 3 * R2 * R2 + 2 * dd * R1 + 6 * R1 * R2 - 3 * R1 * R1) / (12 * dd);
  const double dice = 2 * lens / (4.0 / 3 * M_PI * (R1 * R1 * R1 + R2 * R2 * R2));
  EXPECT_NEAR(*r.dice, dice, 0.02);
  const auto j = nlohmann::json::parse(to_json(r));
  for (const char* key : {"location_error_mm", "diameter_error_mm", "diameter_mm", "ct_diameter_mm", "hausdorff_mm",
                          "mean_surface_distance_mm", "volume_mm3", "ct_volume_mm3", "dice", "closed"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_TRUE(j["closed"].get<bool>());
}

TEST(Compare, FoldedSweepIsSelfIntersectingAndGetsNoVolumeMetrics) {
  // A sweep that runs up through the tumour and comes back (the probe reversing): the loft joins
  // the return slices to the outgoing ones, a closed tube folded through itself. Its signed
  // volume means nothing: no diameter, no Dice, a warning; distances are still reported.
  auto slices = test::ellipsoid_slices(6, 5, 8, -7.7, 7.7, 31, 120);
  const auto back = test::ellipsoid_slices(6, 5, 8, 7.2, -3.0, 21, 120, geometry::make_translation({1.5, 0.0, 0.0}));
  slices.insert(slices.end(), back.begin(), back.end());
  const Mesh folded = loft(slices, {96});
  const CompareResult r = compare(folded, ellipsoid(6, 5, 8));
  EXPECT_TRUE(r.self_intersecting);
  EXPECT_FALSE(r.diameter_mm.has_value());
  EXPECT_FALSE(r.diameter_error_mm.has_value());
  EXPECT_FALSE(r.dice.has_value());
  EXPECT_TRUE(r.ct_diameter_mm.has_value());
  EXPECT_GT(r.hausdorff_mm, 0.0);
  bool warned = false;
  for (const auto& w : r.warnings) warned |= w.find("intersects itself") != std::string::npos;
  EXPECT_TRUE(warned);
  EXPECT_TRUE(nlohmann::json::parse(to_json(r))["self_intersecting"].get<bool>());
  // The single sweep is clean.
  EXPECT_FALSE(compare(ellipsoid(6, 5, 8), ellipsoid(6, 5, 8)).self_intersecting);
}

TEST(Compare, OpenMeshGetsVolumeFreeMetricsOnly) {
  Mesh rec = ellipsoid(6, 5, 8);
  rec.triangles.resize(rec.triangles.size() - 40);
  const CompareResult r = compare(rec, ellipsoid(6, 5, 8));
  EXPECT_FALSE(r.closed);
  EXPECT_TRUE(r.ct_closed);
  EXPECT_FALSE(r.volume_mm3);
  EXPECT_FALSE(r.diameter_error_mm);
  EXPECT_FALSE(r.dice);
  EXPECT_LT(r.hausdorff_mm, 0.5);
  EXPECT_FALSE(r.warnings.empty());
  const auto j = nlohmann::json::parse(to_json(r));
  EXPECT_FALSE(j["closed"].get<bool>());
  EXPECT_TRUE(j["dice"].is_null());
  EXPECT_TRUE(j["hausdorff_mm"].is_number());
}

// A sphere of radius r: the icosahedron subdivided `levels` times, vertices on the sphere.
Mesh icosphere(double r, int levels, const Eigen::Vector3d& centre = Eigen::Vector3d::Zero()) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  Mesh m;
  for (const auto& v : {Eigen::Vector3d(-1, t, 0), {1, t, 0}, {-1, -t, 0}, {1, -t, 0}, {0, -1, t}, {0, 1, t}, {0, -1, -t},
                        {0, 1, -t}, {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}})
    m.vertices.push_back(v.normalized());
  m.triangles = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
                 {11, 10, 2}, {10, 7, 6}, {7, 1, 8},   {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
                 {3, 8, 9},  {4, 9, 5},  {2, 4, 11},  {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  for (int l = 0; l < levels; ++l) {
    std::map<std::pair<int, int>, int> mid;
    auto midpoint = [&](int a, int b) {
      const auto key = std::minmax(a, b);
      if (auto it = mid.find(key); it != mid.end()) return it->second;
      m.vertices.push_back((m.vertices[std::size_t(a)] + m.vertices[std::size_t(b)]).normalized());
      return mid[key] = int(m.vertices.size()) - 1;
    };
    std::vector<std::array<int, 3>> next;
    for (const auto& [a, b, c] : m.triangles) {
      const int ab = midpoint(a, b), bc = midpoint(b, c), ca = midpoint(c, a);
      next.insert(next.end(), {{a, ab, ca}, {b, bc, ab}, {c, ca, bc}, {ab, bc, ca}});
    }
    m.triangles = next;
  }
  for (auto& v : m.vertices) v = centre + r * v;
  return m;
}

// The volume of two balls' overlap (a lens), centres d apart.
double lens_volume(double r1, double r2, double d) {
  return M_PI * std::pow(r1 + r2 - d, 2) * (d * d + 2 * d * r2 - 3 * r2 * r2 + 2 * d * r1 + 6 * r1 * r2 - 3 * r1 * r1) /
         (12 * d);
}

// The column fill counts the same voxels as CGAL's inside test (but for centres within rounding
// of a surface): a closed icosphere against a shifted one, the analytic lens overlap, and a real
// CT tumour mesh (tests/data/segmentation) against a moved copy.
TEST(Compare, DiceByColumnsEqualsTheInsideTest) {
  const Mesh a = icosphere(5.0, 4), b = icosphere(4.5, 4, {1.3, 0.4, -0.7});
  const double d = Eigen::Vector3d(1.3, 0.4, -0.7).norm();
  const double lens = 2 * lens_volume(5.0, 4.5, d) / (4.0 / 3 * M_PI * (125.0 + 4.5 * 4.5 * 4.5));
  for (const double voxel : {0.1, 0.23}) {
    const double columns = dice_voxels(a, b, voxel), inside = dice_voxels(a, b, voxel, DiceMethod::inside_test);
    EXPECT_NEAR(columns, inside, 1e-4) << voxel;
    EXPECT_NEAR(columns, lens, 0.01) << voxel;  // polyhedra, not balls; voxels
  }
  Mesh ct = read_mesh(test::source_dir() / "tests/data/segmentation/session_sweep.ct_tumour.ply");
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& v : ct.vertices) c += v / double(ct.vertices.size());
  const Mesh moved = transformed(ct, geometry::make_translation(c + Eigen::Vector3d(0.6, -0.3, 0.4)) *
                                         geometry::make_isometry({0.05, -0.1, 0.2}, Eigen::Vector3d::Zero()) *
                                         geometry::make_translation(-c));
  const double columns = dice_voxels(ct, moved, 0.08), inside = dice_voxels(ct, moved, 0.08, DiceMethod::inside_test);
  EXPECT_NEAR(columns, inside, 1e-4);
  std::cout << "CT tumour vs moved: Dice by columns " << columns << ", by inside test " << inside << "\n";
  EXPECT_GT(columns, 0.5);
  EXPECT_LT(columns, 0.99);
}

// The hierarchy's distances are CGAL's AABB tree's, to the last bit (the mean sums every sample):
// the real CT tumour mesh against moved copies near (as a reconstruction is), crossing, and far
// away, and an icosphere against itself (every sample on a vertex, edge or face of the other).
TEST(Compare, SurfaceDistancesEqualTheAabbTree) {
  const Mesh ct = read_mesh(test::source_dir() / "tests/data/segmentation/session_sweep.ct_tumour.ply");
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& v : ct.vertices) c += v / double(ct.vertices.size());
  for (const auto& [offset, angle] : {std::pair{Eigen::Vector3d(0.05, -0.03, 0.02), 0.01},
                                      std::pair{Eigen::Vector3d(0.6, -0.3, 0.4), 0.2},
                                      std::pair{Eigen::Vector3d(40, 25, -30), 1.0}}) {
    const Mesh moved = transformed(ct, geometry::make_translation(c + offset) *
                                           geometry::make_isometry({angle, -angle / 2, angle / 3}, Eigen::Vector3d::Zero()) *
                                           geometry::make_translation(-c));
    const auto fast = surface_distances(ct, moved, 0.25), ref = surface_distances(ct, moved, 0.25, DistanceMethod::aabb_tree);
    EXPECT_EQ(fast.mean_mm, ref.mean_mm) << offset.transpose();
    EXPECT_EQ(fast.a_to_b_max_mm, ref.a_to_b_max_mm) << offset.transpose();
    EXPECT_EQ(fast.b_to_a_max_mm, ref.b_to_a_max_mm) << offset.transpose();
    EXPECT_GE(fast.hausdorff_mm, 0.5 * offset.norm());
  }
  const Mesh sphere = icosphere(5.0, 3);
  const auto same = surface_distances(sphere, sphere, 0.3);
  EXPECT_EQ(same.hausdorff_mm, surface_distances(sphere, sphere, 0.3, DistanceMethod::aabb_tree).hausdorff_mm);
  EXPECT_LT(same.hausdorff_mm, 1e-12);
  EXPECT_THROW(surface_distances(sphere, sphere, 0.0), InvalidArgument);
}

// Column lines through the cubes' face diagonals (i == j) meet edges: decided voxel by voxel.
// Cubes [0,2]^3 and [1,3]x[0,2]^2 on 0.25 mm voxels: exactly half of each is shared.
TEST(Compare, DiceColumnsThroughEdgesAndOpenMeshes) {
  auto cube = [](double x0) {
    Mesh m;
    for (int k = 0; k < 8; ++k) m.vertices.emplace_back(x0 + 2.0 * (k & 1), 2.0 * ((k >> 1) & 1), 2.0 * (k >> 2));
    m.triangles = {{0, 2, 3}, {0, 3, 1}, {4, 5, 7}, {4, 7, 6}, {0, 1, 5}, {0, 5, 4},
                   {2, 6, 7}, {2, 7, 3}, {0, 4, 6}, {0, 6, 2}, {1, 3, 7}, {1, 7, 5}};
    return m;
  };
  EXPECT_DOUBLE_EQ(dice_voxels(cube(0), cube(1), 0.25), 0.5);
  EXPECT_DOUBLE_EQ(dice_voxels(cube(0), cube(1), 0.25, DiceMethod::inside_test), 0.5);
  EXPECT_DOUBLE_EQ(dice_voxels(cube(0), cube(0), 0.25), 1.0);
  // As before: no Dice of an open mesh (compare reports null, see OpenMeshGetsVolumeFreeMetricsOnly).
  Mesh open = cube(0);
  open.triangles.pop_back();
  EXPECT_THROW(dice_voxels(open, cube(1), 0.25), InvalidArgument);
  EXPECT_THROW(dice_voxels(cube(0), cube(1), 0.0), InvalidArgument);
}

TEST(Compare, UnitsThatMakeNoSense) {
  Mesh ct = ellipsoid(5, 5, 5);
  for (auto& v : ct.vertices) v /= 1000.0;  // metres, but read as mm
  try {
    compare(ellipsoid(5, 5, 5), ct);
    FAIL() << "expected InvalidArgument";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "units");
  }
  // A 2 m "tumour" compared with itself: a warning, not a silent number.
  const Mesh huge = ellipsoid(1000, 1000, 1000);
  CompareOptions opt;
  opt.voxel_mm = 50.0;
  const CompareResult r = compare(huge, huge, opt);
  ASSERT_FALSE(r.warnings.empty());
  EXPECT_NE(r.warnings[0].find("units"), std::string::npos);
  EXPECT_THROW(compare(Mesh{}, ct), InvalidArgument);
  CompareOptions bad;
  bad.ct_scale_to_mm = -1;
  EXPECT_THROW(compare(huge, huge, bad), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::reconstruction

namespace mcscan::reconstruction {
namespace {

// --ct-to-cam with a Slicer .tfm: the ITK header line "#Transform 0" used to be counted as one of
// 16 plain numbers (with 12 parameters and 3 fixed ones), silently giving a wrong matrix.
TEST(Compare, TransformFileReadsSlicerTfm) {
  test::TempDir dir;
  // Slicer: ToParent RAS translation (10, 20, 30) is saved inverted and in LPS.
  std::ofstream(dir / "ct_to_cam.tfm") << "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
                                          "Parameters: 1 0 0 0 1 0 0 0 1 10 20 -30\nFixedParameters: 0 0 0\n";
  EXPECT_THAT(read_transform_file((dir / "ct_to_cam.tfm").string()),
              test::IsNearPose(geometry::make_translation({10, 20, 30}), 1e-12, 1e-12));
  const Eigen::Isometry3d cam_from_ct = geometry::make_isometry({0.4, 0.1, -0.2}, {3, -7, 55});
  io::write_registration_tfm((dir / "w.txt").string(), cam_from_ct.matrix());  // .txt with the ITK header
  EXPECT_THAT(read_transform_file((dir / "w.txt").string()), test::IsNearPose(cam_from_ct, 1e-12, 1e-9));
  std::ofstream(dir / "plain.tfm") << "1 0 0 1\n0 1 0 2\n0 0 1 3\n0 0 0 1\n";  // .tfm without the header
  EXPECT_THROW(read_transform_file((dir / "plain.tfm").string()), FileError);
}

}  // namespace
}  // namespace mcscan::reconstruction
