#include <cmath>
#include <cstring>
#include <assimp/Importer.hpp>
#include <assimp/commonMetaData.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>
#include <fstream>
#include <iterator>
#include <limits>
#include <numeric>

#include "mcscan/core/error.h"
#include "mcscan/reconstruction/loft.h"
#include "mcscan/reconstruction/mesh.h"
#include "mcscan_test.h"
#include "synthetic.h"

namespace mcscan::reconstruction {
namespace {

Mesh ellipsoid_mesh() {
  const auto slices = test::ellipsoid_slices(8, 6, 10, -9.5, 9.5, 39, 400);
  return loft(slices, {128});
}

TEST(Mesh, AnalyseLoftedEllipsoid) {
  const Mesh m = ellipsoid_mesh();
  const MeshProperties p = analyse(m);
  EXPECT_TRUE(p.closed);
  EXPECT_TRUE(p.outward);
  EXPECT_FALSE(p.self_intersecting);
  EXPECT_EQ(p.border_edges, 0u);
  const double exact = test::ellipsoid_volume_between(8, 6, 10, -9.5, 9.5);
  EXPECT_NEAR(p.volume_mm3, exact, 0.01 * exact);
  EXPECT_LT(p.centroid.norm(), 1e-3);
  // Principal axes: z (19 mm long), then x (16), then y (12).
  EXPECT_GT(std::abs(p.principal_axes.col(0).z()), 0.999);
  EXPECT_GT(std::abs(p.principal_axes.col(1).x()), 0.999);
  EXPECT_NEAR(p.extents_mm[0], 19.0, 1e-6);
  EXPECT_NEAR(p.extents_mm[1], 16.0, 0.01);
  EXPECT_NEAR(p.extents_mm[2], 12.0, 0.01);
  EXPECT_NEAR(p.equivalent_diameter_mm, std::cbrt(6 * exact / M_PI), 0.02);
}

TEST(Mesh, RepairFlipsInwardMeshAndMergesSoup) {
  Mesh m = ellipsoid_mesh();
  const double v = analyse(m).volume_mm3;
  // Inside-out, as a triangle soup (every triangle has its own vertices, as in STL).
  Mesh soup;
  for (const auto& t : m.triangles) {
    const int b = int(soup.vertices.size());
    soup.vertices.push_back(m.vertices[t[0]]);
    soup.vertices.push_back(m.vertices[t[2]]);
    soup.vertices.push_back(m.vertices[t[1]]);
    soup.triangles.push_back({b, b + 1, b + 2});
  }
  const Mesh fixed = repair(soup);
  EXPECT_EQ(fixed.vertices.size(), m.vertices.size());
  const MeshProperties p = analyse(fixed);
  EXPECT_TRUE(p.closed);
  EXPECT_TRUE(p.outward);
  EXPECT_NEAR(p.volume_mm3, v, 1e-6 * v);
}

// Issue 15: a mesh exited 0 with volume -0.035 mm^3 and diameter -0.40 mm. A closed mesh whose
// faces point inward (not repaired) is analysed with its faces turned: volume and diameter
// positive, the same as the outward mesh's.
TEST(Mesh, AnInsideOutClosedMeshHasAPositiveVolume) {
  Mesh m = ellipsoid_mesh();
  const MeshProperties out = analyse(m);
  for (auto& t : m.triangles) std::swap(t[1], t[2]);
  const MeshProperties p = analyse(m);
  EXPECT_TRUE(p.closed);
  EXPECT_NEAR(p.volume_mm3, out.volume_mm3, 1e-9 * out.volume_mm3);
  EXPECT_GT(p.volume_mm3, 0.0);
  EXPECT_NEAR(p.equivalent_diameter_mm, out.equivalent_diameter_mm, 1e-9);
}

TEST(Mesh, OpenMeshIsReportedOpen) {
  Mesh m = ellipsoid_mesh();
  m.triangles.resize(m.triangles.size() - 10);  // drop part of a cap
  const MeshProperties p = analyse(m);
  EXPECT_FALSE(p.closed);
  EXPECT_GT(p.border_edges, 0u);
  EXPECT_EQ(p.volume_mm3, 0.0);
  EXPECT_NE(p.message.find("open"), std::string::npos);
}

TEST(Mesh, ExportedFormatsLoadBackWithTheSameVolume) {
  test::TempDir dir;
  const Mesh m = transformed(ellipsoid_mesh(), geometry::make_isometry({0.3, -0.2, 0.5}, {12, -40, 85}));
  const double v = analyse(m).volume_mm3;
  for (const std::string name : {"t.stl", "t.obj", "t.ply", "t.glb", "t.gltf"}) {
    SCOPED_TRACE(name);
    write_mesh((dir / name).string(), m);
    const Mesh back = read_mesh((dir / name).string());
    const MeshProperties p = analyse(back);
    std::printf("round trip %s: volume error %.2e (relative)\n", name.c_str(), std::abs(p.volume_mm3 - v) / v);
    EXPECT_TRUE(p.closed);
    EXPECT_NEAR(p.volume_mm3, v, 1e-3 * v);
    EXPECT_NEAR((p.centroid - analyse(m).centroid).norm(), 0.0, 1e-3);
  }
}

// A binary PLY whose first vertex's x starts with a whitespace byte (here 0x0a, a newline) was
// misread by assimp's reader (it skips whitespace after end_header): found on a real Prostate10
// alpha wrap. write_mesh starts the vertex list with another vertex.
TEST(Mesh, PlyWhoseFirstCoordinateStartsWithANewlineLoadsBack) {
  test::TempDir dir;
  Mesh m = ellipsoid_mesh();
  std::uint32_t bits = 0;
  float x = float(m.vertices[0].x());
  std::memcpy(&bits, &x, sizeof x);
  bits = (bits & ~0xffu) | 0x0au;
  std::memcpy(&x, &bits, sizeof x);
  m.vertices[0].x() = double(x);
  const double v = analyse(m).volume_mm3;
  write_mesh((dir / "t.ply").string(), m);
  const Mesh back = read_mesh((dir / "t.ply").string());
  EXPECT_NEAR(analyse(back).volume_mm3, v, 1e-3 * v);
  EXPECT_EQ(back.triangles.size(), m.triangles.size());
}

// glTF is metres (spec 3.1): assimp's own importer, without mcscan's conversion, sees metres, and
// the file declares no extension (VTK's glTF reader warns about unsupported ones).
TEST(Mesh, GlbIsWrittenInMetresWithoutExtensions) {
  test::TempDir dir;
  const Mesh m = ellipsoid_mesh();  // mm
  const Eigen::Vector3d lo = std::accumulate(m.vertices.begin(), m.vertices.end(), m.vertices[0],
                                             [](const Eigen::Vector3d& a, const Eigen::Vector3d& b) { return a.cwiseMin(b); });
  const Eigen::Vector3d hi = std::accumulate(m.vertices.begin(), m.vertices.end(), m.vertices[0],
                                             [](const Eigen::Vector3d& a, const Eigen::Vector3d& b) { return a.cwiseMax(b); });
  for (const std::string name : {"t.glb", "t.gltf"}) {
    SCOPED_TRACE(name);
    write_mesh((dir / name).string(), m);
    Assimp::Importer importer;
    const aiScene* scene = importer.ReadFile((dir / name).string(), aiProcess_PreTransformVertices);
    ASSERT_TRUE(scene) << importer.GetErrorString();
    aiString format;
    if (scene->mMetaData && scene->mMetaData->Get(AI_METADATA_SOURCE_FORMAT, format)) {
      std::printf("%s: assimp reads format '%s'\n", name.c_str(), format.C_Str());
      EXPECT_THAT(std::string(format.C_Str()), ::testing::HasSubstr("glTF"));
    }
    Eigen::Vector3d flo = Eigen::Vector3d::Constant(1e30), fhi = -flo;
    for (unsigned i = 0; i < scene->mMeshes[0]->mNumVertices; ++i) {
      const aiVector3D& v = scene->mMeshes[0]->mVertices[i];
      flo = flo.cwiseMin(Eigen::Vector3d(v.x, v.y, v.z)), fhi = fhi.cwiseMax(Eigen::Vector3d(v.x, v.y, v.z));
    }
    std::printf("%s: extent %.4f x %.4f x %.4f (file units), mesh %.1f x %.1f x %.1f mm\n", name.c_str(), fhi.x() - flo.x(),
                fhi.y() - flo.y(), fhi.z() - flo.z(), hi.x() - lo.x(), hi.y() - lo.y(), hi.z() - lo.z());
    EXPECT_TRUE(((fhi - flo) * 1000.0).isApprox(hi - lo, 1e-5));  // metres in the file
    // The JSON part names no extension.
    std::ifstream in(dir / name, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(bytes.find("extensionsUsed"), std::string::npos);
    EXPECT_EQ(bytes.find("extensionsRequired"), std::string::npos);
    EXPECT_EQ(bytes.find("KHR_"), std::string::npos);
  }
}

// A binary STL of the facets' corners (normals zero), as any writer lays it out.
void write_binary_stl(const std::string& path, const std::vector<std::array<Eigen::Vector3f, 3>>& facets) {
  std::string bytes = "binary STL written by test_mesh";
  bytes.resize(80, ' ');
  const auto n = std::uint32_t(facets.size());
  bytes.append(reinterpret_cast<const char*>(&n), 4);
  for (const auto& f : facets) {
    bytes.append(12, '\0');
    for (const auto& p : f) bytes.append(reinterpret_cast<const char*>(p.data()), 12);
    bytes.append(2, '\0');
  }
  std::ofstream(path, std::ios::binary) << bytes;
}

void expect_same_mesh(const Mesh& a, const Mesh& b) {
  ASSERT_EQ(a.vertices.size(), b.vertices.size());
  ASSERT_EQ(a.triangles.size(), b.triangles.size());
  for (std::size_t i = 0; i < a.vertices.size(); ++i) {
    EXPECT_EQ(a.vertices[i], b.vertices[i]) << "vertex " << i;
    EXPECT_EQ(std::signbit(a.vertices[i].x()), std::signbit(b.vertices[i].x())) << "vertex " << i;
  }
  for (std::size_t t = 0; t < a.triangles.size(); ++t) EXPECT_EQ(a.triangles[t], b.triangles[t]) << "triangle " << t;
}

// read_mesh reads binary STL itself (no assimp module): the same vertices, order and triangles
// as assimp's importer, on the session fixture's CT tumour (PLY -> STL) and the lofted ellipsoid.
TEST(Mesh, BinaryStlReadsToTheMeshAssimpReads) {
  test::TempDir dir;
  const Mesh ct = read_mesh((test::source_dir() / "tests/data/segmentation/session_sweep.ct_tumour.ply").string());
  for (const auto& [name, m] : {std::pair{"ct.stl", ct}, std::pair{"ellipsoid.STL", ellipsoid_mesh()}}) {
    SCOPED_TRACE(name);
    const std::string path = (dir / name).string();
    write_mesh(path, m);
    const Mesh ours = read_mesh(path), theirs = detail::read_mesh_assimp(path);
    EXPECT_EQ(ours.vertices.size(), m.vertices.size());
    expect_same_mesh(ours, theirs);
  }
}

// A soup with repeated corners, -0 and +0 in one place, a degenerate facet, and two corners
// 1e-6 mm apart (assimp may join those: read_mesh leaves such a file to assimp).
TEST(Mesh, BinaryStlSoupJoinsCornersAsAssimpDoes) {
  test::TempDir dir;
  const Eigen::Vector3f o(0, 0, 0), z(-0.0f, 0, -0.0f), x(10, 0, 0), y(0, 10, 0), w(0, 0, 10);
  std::vector<std::array<Eigen::Vector3f, 3>> soup{{z, y, x}, {o, x, w}, {o, w, y}, {x, y, w}, {x, x, y}};
  const std::string path = (dir / "soup.stl").string();
  write_binary_stl(path, soup);
  const Mesh ours = read_mesh(path);
  expect_same_mesh(ours, detail::read_mesh_assimp(path));
  EXPECT_EQ(ours.vertices.size(), 4u);
  EXPECT_EQ(ours.triangles.size(), 5u);
  EXPECT_TRUE(std::signbit(ours.vertices[0].x()));  // the first occurrence kept
  EXPECT_TRUE(analyse(ours).closed);

  soup.push_back({Eigen::Vector3f(10, 1e-6f, 0), y, w});
  write_binary_stl(path, soup);
  expect_same_mesh(read_mesh(path), detail::read_mesh_assimp(path));
  EXPECT_EQ(read_mesh(path).triangles.size(), 6u);

  // Not finite, cut short, no facets: assimp's errors, naming the file.
  for (const std::string what : {"nan", "short", "empty"}) {
    SCOPED_TRACE(what);
    std::vector<std::array<Eigen::Vector3f, 3>> bad = what == "empty" ? decltype(soup){} : soup;
    if (what == "nan") bad[0][0].y() = std::numeric_limits<float>::quiet_NaN();  // the first: not joined
    write_binary_stl(path, bad);
    if (what == "short") std::filesystem::resize_file(path, std::filesystem::file_size(path) - 7);
    try {
      read_mesh(path);
      ADD_FAILURE() << "expected a FileError";
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr("soup.stl"));
    }
  }
}

TEST(Mesh, BadFilesGiveFileErrors) {
  test::TempDir dir;
  EXPECT_THROW(read_mesh((dir / "missing.stl").string()), FileError);
  {
    std::ofstream((dir / "junk.stl").string()) << "this is not a mesh\n";
  }
  EXPECT_THROW(read_mesh((dir / "junk.stl").string()), FileError);
  {  // a valid OBJ with points only: no triangles
    std::ofstream((dir / "points.obj").string()) << "v 0 0 0\nv 1 0 0\nv 0 1 0\np 1 2 3\n";
  }
  try {
    read_mesh((dir / "points.obj").string());
    FAIL() << "expected FileError";
  } catch (const FileError& e) {
    EXPECT_NE(std::string(e.what()).find("points.obj"), std::string::npos);
  }
  EXPECT_THROW(write_mesh((dir / "t.xyz").string(), ellipsoid_mesh()), FileError);
  Mesh bad = ellipsoid_mesh();
  bad.triangles[3][1] = 100000;
  EXPECT_THROW(validate(bad), InvalidArgument);
  EXPECT_THROW(analyse(Mesh{}), InvalidArgument);
}

// fuzz_mesh's finding (tests/data/fuzz, first byte = the fuzzer's extension selector): a PLY cut
// short (the bunny's first 64 KiB, faces declared but absent) reached assimp's Triangulate step,
// whose ai_assert aborted the process (assimp's PLY loader makes 3851 faces without indices, which
// its ValidateDataStructure accepts); read_mesh checks the faces itself before the post-processing.
TEST(FuzzFindings, TruncatedPlyIsAFileErrorNotAnAbort) {
  std::ifstream in(test::source_dir() / "tests/data/fuzz/mesh-truncated-ply.bin", std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 1000u);
  test::TempDir tmp;
  const std::string path = (tmp / "cut.ply").string();
  std::ofstream(path, std::ios::binary) << bytes.substr(1);
  try {
    read_mesh(path);
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("cut.ply"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("truncated"));
  }
}

// fuzz_mesh: a PLY header without end_header (a line of the bunny's header mangled) made
// assimp's PLY reader loop forever reading at the end of the file; binary PLY data shorter than
// its header declares; both refused before assimp, naming the file.
TEST(FuzzFindings, PlyWithoutEndHeaderOrCutShortIsAFileErrorNotAHang) {
  std::ifstream in(test::source_dir() / "tests/data/fuzz/mesh-ply-no-end-header.bin", std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 100u);
  test::TempDir tmp;
  const std::string path = (tmp / "m.ply").string();
  auto expect_error = [&](const std::string& content, const std::string& what) {
    std::ofstream(path, std::ios::binary | std::ios::trunc) << content;
    try {
      read_mesh(path);
      ADD_FAILURE() << "expected a FileError: " << what;
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr("m.ply"));
      EXPECT_THAT(e.what(), ::testing::HasSubstr(what));
    }
  };
  expect_error(bytes.substr(1), "unknown keyword");
  {  // "ply" and binary noise on the first line, no end_header: looped in assimp too
    std::ifstream f(test::source_dir() / "tests/data/fuzz/mesh-ply-bad-magic-line.bin", std::ios::binary);
    const std::string b((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    ASSERT_GT(b.size(), 100u);
    expect_error(b.substr(1), "the first line must be 'ply'");
  }
  expect_error("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "no end_header");
  // A binary PLY written by write_mesh, cut in its face data.
  const std::string whole = (tmp / "whole.ply").string();
  write_mesh(whole, ellipsoid_mesh());
  std::ifstream w(whole, std::ios::binary);
  const std::string ply((std::istreambuf_iterator<char>(w)), std::istreambuf_iterator<char>());
  EXPECT_NO_THROW(read_mesh(whole));
  expect_error(ply.substr(0, ply.size() / 2), "truncated");  // short of the declared fixed bytes
  expect_error(ply.substr(0, ply.size() - 40), "");           // in the last faces' indices: assimp's error
}

}  // namespace
}  // namespace mcscan::reconstruction
