// All CGAL Polygon Mesh Processing work of the module (repair, measures, distances, Dice), kept in
// one translation unit because CGAL templates are slow to compile.
#include <CGAL/AABB_face_graph_triangle_primitive.h>
#include <CGAL/AABB_traits.h>
#include <CGAL/AABB_tree.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/distance.h>
#include <CGAL/Polygon_mesh_processing/measure.h>
#include <CGAL/Polygon_mesh_processing/orient_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/orientation.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Polygon_mesh_processing/repair_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/self_intersections.h>
#include <CGAL/Side_of_triangle_mesh.h>
#include <CGAL/Surface_mesh.h>

#include <boost/iterator/function_output_iterator.hpp>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <functional>
#include <numeric>
#include <memory>
#include <optional>

#include "cgal_ops.h"
#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"

namespace mcscan::reconstruction {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using SMesh = CGAL::Surface_mesh<Point>;
namespace PMP = CGAL::Polygon_mesh_processing;
using Primitive = CGAL::AABB_face_graph_triangle_primitive<SMesh>;
using Tree = CGAL::AABB_tree<CGAL::AABB_traits<K, Primitive>>;

struct Soup {
  std::vector<Point> points;
  std::vector<std::vector<std::size_t>> polygons;
};

Soup to_soup(const Mesh& m) {
  Soup s;
  s.points.reserve(m.vertices.size());
  for (const auto& v : m.vertices) s.points.emplace_back(v.x(), v.y(), v.z());
  s.polygons.reserve(m.triangles.size());
  for (const auto& t : m.triangles)
    s.polygons.push_back({std::size_t(t[0]), std::size_t(t[1]), std::size_t(t[2])});
  return s;
}

Mesh from_smesh(const SMesh& sm) {
  Mesh m;
  std::vector<int> index(sm.number_of_vertices() + sm.number_of_removed_vertices(), -1);
  for (auto v : sm.vertices()) {
    index[v.idx()] = int(m.vertices.size());
    const Point& p = sm.point(v);
    m.vertices.emplace_back(p.x(), p.y(), p.z());
  }
  for (auto f : sm.faces()) {
    std::array<int, 3> t{};
    int k = 0;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) {
      if (k < 3) t[k] = index[v.idx()];
      ++k;
    }
    if (k == 3) m.triangles.push_back(t);
  }
  return m;
}

/// Soup -> repaired, consistently oriented Surface_mesh (outward when closed).
SMesh to_repaired_smesh(const Mesh& m, std::string* message) {
  validate(m);
  Soup s = to_soup(m);
  PMP::repair_polygon_soup(s.points, s.polygons);  // merge duplicates, drop degenerate polygons
  if (s.polygons.empty()) throw InvalidArgument("mesh", "no non-degenerate triangle");
  const bool oriented = PMP::orient_polygon_soup(s.points, s.polygons);
  if (!oriented && message) *message += "non-manifold: vertices were duplicated to orient the soup; ";
  SMesh sm;
  PMP::polygon_soup_to_polygon_mesh(s.points, s.polygons, sm);
  if (CGAL::is_closed(sm)) PMP::orient_to_bound_a_volume(sm);
  return sm;
}

Eigen::Vector3d eig(const Point& p) { return {p.x(), p.y(), p.z()}; }

}  // namespace

Mesh repair(const Mesh& mesh) { return from_smesh(to_repaired_smesh(mesh, nullptr)); }

namespace detail {

struct RepairedMesh::Impl {
  SMesh sm;
  std::string message;  // what the repair did (analyse's message starts with it)
};

RepairedMesh::RepairedMesh(const Mesh& mesh) : impl_(std::make_unique<Impl>()) {
  impl_->sm = to_repaired_smesh(mesh, &impl_->message);
}
RepairedMesh::RepairedMesh(RepairedMesh&&) noexcept = default;
RepairedMesh& RepairedMesh::operator=(RepairedMesh&&) noexcept = default;
RepairedMesh::~RepairedMesh() = default;

}  // namespace detail

MeshProperties analyse(const Mesh& mesh) { return detail::analyse(detail::RepairedMesh(mesh)); }

MeshProperties detail::analyse(const RepairedMesh& repaired) {
  MeshProperties r;
  r.message = repaired.impl().message;
  const SMesh& given = repaired.impl().sm;
  r.vertices = given.number_of_vertices();
  r.triangles = given.number_of_faces();
  for (auto h : given.halfedges())
    if (given.is_border(h)) ++r.border_edges;
  r.closed = CGAL::is_closed(given);
  r.self_intersecting = PMP::does_self_intersect(given);
  r.area_mm2 = PMP::area(given);
  // A volume is never negative: where orient_to_bound_a_volume could not decide (a folded,
  // self-intersecting surface) a copy with the faces turned is measured, its signed volume positive.
  std::optional<SMesh> turned;
  if (r.closed && PMP::volume(given) < 0) PMP::reverse_face_orientations(turned.emplace(given));
  const SMesh& sm = turned ? *turned : given;
  if (r.closed) {
    r.outward = PMP::is_outward_oriented(sm);
    r.volume_mm3 = PMP::volume(sm);
    r.centroid = eig(PMP::centroid(sm));
    r.equivalent_diameter_mm = std::cbrt(6.0 * r.volume_mm3 / M_PI);
  } else {
    r.message += std::to_string(r.border_edges) + " border edges: the mesh is open, no volume; ";
  }
  if (r.self_intersecting) r.message += "self-intersecting; ";

  // Second moments about the centroid: of the solid (tetrahedra from a reference point) when
  // closed, of the surface (area-weighted) otherwise.
  const Eigen::Vector3d ref = r.closed ? r.centroid : Eigen::Vector3d::Zero();
  Eigen::Matrix3d second = Eigen::Matrix3d::Zero();
  Eigen::Vector3d area_centroid = Eigen::Vector3d::Zero();
  double total = 0.0;
  for (auto f : sm.faces()) {
    auto h = sm.halfedge(f);
    const Eigen::Vector3d a = eig(sm.point(sm.source(h))), b = eig(sm.point(sm.target(h))),
                          c = eig(sm.point(sm.target(sm.next(h))));
    if (r.closed) {
      const Eigen::Vector3d p = a - ref, q = b - ref, s = c - ref, sum = p + q + s;
      const double vol = p.dot(q.cross(s)) / 6.0;  // signed tetra (ref, a, b, c)
      second += vol / 20.0 * (p * p.transpose() + q * q.transpose() + s * s.transpose() + sum * sum.transpose());
      total += vol;
    } else {
      const double w = 0.5 * (b - a).cross(c - a).norm();
      const Eigen::Vector3d g = (a + b + c) / 3.0;
      area_centroid += w * g;
      second += w / 12.0 * (a * a.transpose() + b * b.transpose() + c * c.transpose() + 9.0 * g * g.transpose());
      total += w;
    }
  }
  if (!r.closed && total > 0.0) {
    r.centroid = area_centroid / total;
    second -= total * r.centroid * r.centroid.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(second);
  Eigen::Matrix3d axes = es.eigenvectors();
  Eigen::Vector3d ext;
  for (int k = 0; k < 3; ++k) {
    double lo = 1e300, hi = -1e300;
    for (auto v : sm.vertices()) {
      const double d = axes.col(k).dot(eig(sm.point(v)) - r.centroid);
      lo = std::min(lo, d);
      hi = std::max(hi, d);
    }
    ext[k] = hi - lo;
  }
  std::array<int, 3> order{0, 1, 2};
  std::sort(order.begin(), order.end(), [&](int i, int j) { return ext[i] > ext[j]; });
  for (int k = 0; k < 3; ++k) {
    r.principal_axes.col(k) = axes.col(order[k]);
    r.extents_mm[k] = ext[order[k]];
  }
  if (r.principal_axes.determinant() < 0) r.principal_axes.col(2) *= -1.0;
  return r;
}

namespace detail {

namespace {
// The faces' corners in the order of the AABB primitive's datum (Triangle_from_face_descriptor_map).
std::vector<Triangle> triangles(const SMesh& sm) {
  std::vector<Triangle> out;
  out.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) {
    const auto h = sm.halfedge(f);
    out.push_back({eig(sm.point(sm.target(h))), eig(sm.point(sm.target(sm.next(h)))), eig(sm.point(sm.source(h)))});
  }
  return out;
}

// The squared distance to `to` of each grid sample of `from`, in sample order (vertices, then face
// by face its edges and inside), measured as the samples are made.
std::vector<double> squared_distances(const SMesh& from, const SMesh& to, double spacing, DistanceMethod method) {
  std::vector<double> out;
  out.reserve(std::size_t(double(PMP::area(from)) / (spacing * spacing) * 1.2) + 2 * from.number_of_edges());
  std::function<double(const Point&)> distance;
  std::optional<NearestTriangles> near;
  std::optional<Tree> tree;
  if (method == DistanceMethod::bvh) {
    near.emplace(triangles(to));
    distance = [&](const Point& p) { return near->squared_distance(eig(p)); };
  } else {
    tree.emplace(faces(to).first, faces(to).second, to);
    tree->accelerate_distance_queries();
    distance = [&](const Point& p) { return tree->squared_distance(p); };
  }
  struct Sink {  // assignable, as CGAL's sampler assigns its output iterator
    std::vector<double>* out;
    const std::function<double(const Point&)>* distance;
    void operator()(const Point& p) const { out->push_back((*distance)(p)); }
  };
  PMP::sample_triangle_mesh(from, boost::make_function_output_iterator(Sink{&out, &distance}),
                            CGAL::parameters::use_grid_sampling(true).grid_spacing(spacing));
  return out;
}
}  // namespace

SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double spacing, DistanceMethod method) {
  if (!(spacing > 0.0)) throw InvalidArgument("sample_spacing_mm", "must be > 0");
  std::optional<RepairedMesh> ra, rb;
  in_parallel([&] { ra.emplace(a); }, [&] { rb.emplace(b); });
  return surface_distances(*ra, *rb, spacing, method);
}

SurfaceDistances surface_distances(const RepairedMesh& a, const RepairedMesh& b, double spacing, DistanceMethod method) {
  if (!(spacing > 0.0)) throw InvalidArgument("sample_spacing_mm", "must be > 0");
  const SMesh &sa = a.impl().sm, &sb = b.impl().sm;
  // Grid sampling puts about area / spacing^2 points on each surface: bounded (core/limits.h).
  const double area = double(PMP::area(sa)) + double(PMP::area(sb));
  check_limit(limits::sample_points, static_cast<long double>(area) / (static_cast<long double>(spacing) * spacing),
              "sample_spacing_mm");
  // The two directions are independent: the second on another thread when the budget allows.
  std::vector<double> a_to_b, b_to_a;
  auto forward = [&] { a_to_b = squared_distances(sa, sb, spacing, method); };
  auto backward = [&] { b_to_a = squared_distances(sb, sa, spacing, method); };
  if (method == DistanceMethod::bvh) {
    in_parallel(forward, backward);
  } else {
    forward();
    backward();
  }
  SurfaceDistances d;
  double sum = 0.0;  // summed in sample order, a's samples first: the same mean whatever the threads
  for (const double e2 : a_to_b) {
    const double e = std::sqrt(e2);
    d.a_to_b_max_mm = std::max(d.a_to_b_max_mm, e);
    sum += e;
  }
  for (const double e2 : b_to_a) {
    const double e = std::sqrt(e2);
    d.b_to_a_max_mm = std::max(d.b_to_a_max_mm, e);
    sum += e;
  }
  const std::size_t n = a_to_b.size() + b_to_a.size();
  d.hausdorff_mm = std::max(d.a_to_b_max_mm, d.b_to_a_max_mm);
  d.mean_mm = n ? sum / double(n) : 0.0;
  return d;
}

namespace {

// The voxel grid of the Dice: centres box.min + (i + 0.5) * voxel along each axis.
struct VoxelGrid {
  double x0 = 0, y0 = 0, z0 = 0, voxel = 1;
  int nx = 0, ny = 0, nz = 0;
  double x(int i) const { return x0 + (i + 0.5) * voxel; }
  double y(int j) const { return y0 + (j + 0.5) * voxel; }
  double z(int k) const { return z0 + (k + 0.5) * voxel; }
};

// Which voxel centres of the grid lie inside (or on) the closed mesh: one byte a voxel, z fastest.
// Each column's centre line (x, y) meets the surface where its projection lies strictly inside a
// triangle's projection (exact orientation predicates); the centres above an odd number of
// crossings are inside. A line through a projected edge or vertex, or with an odd count, is
// decided voxel by voxel with CGAL::Side_of_triangle_mesh, as is every voxel of the reference.
std::vector<unsigned char> inside_voxels(const SMesh& sm, const VoxelGrid& g, bool reference) {
  using P2 = K::Point_2;
  const auto nxy = std::size_t(g.nx) * std::size_t(g.ny);
  std::vector<std::vector<double>> crossings(reference ? 0 : nxy);
  std::vector<unsigned char> degenerate(nxy, reference ? 1 : 0);
  const CGAL::Bbox_3 mb = PMP::bbox(sm);
  if (!reference)
    for (auto f : sm.faces()) {
      auto h = sm.halfedge(f);
      const Point &a = sm.point(sm.source(h)), &b = sm.point(sm.target(h)), &c = sm.point(sm.target(sm.next(h)));
      const P2 a2(a.x(), a.y()), b2(b.x(), b.y()), c2(c.x(), c.y());
      auto first = [&](double lo, double o) { return std::max(0, int(std::ceil((lo - o) / g.voxel - 0.5))); };
      auto last = [&](double hi, double o, int n) { return std::min(n - 1, int(std::floor((hi - o) / g.voxel - 0.5))); };
      const int i0 = first(std::min({a.x(), b.x(), c.x()}), g.x0), i1 = last(std::max({a.x(), b.x(), c.x()}), g.x0, g.nx);
      const int j0 = first(std::min({a.y(), b.y(), c.y()}), g.y0), j1 = last(std::max({a.y(), b.y(), c.y()}), g.y0, g.ny);
      // The plane z(x, y) of the triangle, for the crossing height.
      const double ux = b.x() - a.x(), uy = b.y() - a.y(), uz = b.z() - a.z();
      const double vx = c.x() - a.x(), vy = c.y() - a.y(), vz = c.z() - a.z();
      const double nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      for (int i = i0; i <= i1; ++i)
        for (int j = j0; j <= j1; ++j) {
          const std::size_t col = std::size_t(i) * std::size_t(g.ny) + std::size_t(j);
          if (degenerate[col]) continue;
          const P2 q(g.x(i), g.y(j));
          const auto o1 = CGAL::orientation(a2, b2, q), o2 = CGAL::orientation(b2, c2, q),
                     o3 = CGAL::orientation(c2, a2, q);
          if (o1 == o2 && o2 == o3 && o1 != CGAL::COLLINEAR) {  // strictly inside: one crossing
            crossings[col].push_back(a.z() - (nx * (q.x() - a.x()) + ny * (q.y() - a.y())) / nz);
          } else if (o1 == CGAL::COLLINEAR || o2 == CGAL::COLLINEAR || o3 == CGAL::COLLINEAR) {
            // On the closed projection (no two nonzero signs differ): the line meets an edge or vertex.
            const int pos = (o1 == CGAL::POSITIVE) + (o2 == CGAL::POSITIVE) + (o3 == CGAL::POSITIVE);
            const int neg = (o1 == CGAL::NEGATIVE) + (o2 == CGAL::NEGATIVE) + (o3 == CGAL::NEGATIVE);
            if (pos == 0 || neg == 0) degenerate[col] = 1;
          }
        }
    }
  std::vector<unsigned char> in(nxy * std::size_t(g.nz), 0);
  CGAL::Side_of_triangle_mesh<SMesh, K> side(sm);
  for (int i = 0; i < g.nx; ++i)
    for (int j = 0; j < g.ny; ++j) {
      const std::size_t col = std::size_t(i) * std::size_t(g.ny) + std::size_t(j);
      const double x = g.x(i), y = g.y(j);
      if (x < mb.xmin() || x > mb.xmax() || y < mb.ymin() || y > mb.ymax()) continue;
      unsigned char* out = in.data() + col * std::size_t(g.nz);
      if (!degenerate[col]) {
        auto& zs = crossings[col];
        if (zs.size() % 2 == 0) {
          std::sort(zs.begin(), zs.end());
          for (std::size_t m = 0; m + 1 < zs.size(); m += 2)  // inside between crossings 2m and 2m+1
            for (int k = std::max(0, int(std::ceil((zs[m] - g.z0) / g.voxel - 0.5))); k < g.nz && g.z(k) <= zs[m + 1]; ++k)
              out[k] = 1;
          continue;
        }
      }
      for (int k = 0; k < g.nz; ++k) {
        const double z = g.z(k);
        out[k] = z >= mb.zmin() && z <= mb.zmax() && side(Point(x, y, z)) != CGAL::ON_UNBOUNDED_SIDE;
      }
    }
  return in;
}

}  // namespace

double dice_voxels(const Mesh& a, const Mesh& b, double voxel, DiceMethod method) {
  if (!(voxel > 0.0)) throw InvalidArgument("voxel_mm", "must be > 0");
  std::optional<RepairedMesh> ra, rb;
  in_parallel([&] { ra.emplace(a); }, [&] { rb.emplace(b); });
  return dice_voxels(*ra, *rb, voxel, method);
}

double dice_voxels(const RepairedMesh& a, const RepairedMesh& b, double voxel, DiceMethod method) {
  const bool reference = method == DiceMethod::inside_test;
  if (!(voxel > 0.0)) throw InvalidArgument("voxel_mm", "must be > 0");
  const SMesh &sa = a.impl().sm, &sb = b.impl().sm;
  if (!CGAL::is_closed(sa) || !CGAL::is_closed(sb)) throw InvalidArgument("mesh", "Dice needs closed meshes");
  const auto box = PMP::bbox(sa) + PMP::bbox(sb);
  VoxelGrid g;
  g.x0 = box.xmin(), g.y0 = box.ymin(), g.z0 = box.zmin(), g.voxel = voxel;
  g.nx = int(std::ceil((box.xmax() - box.xmin()) / voxel));
  g.ny = int(std::ceil((box.ymax() - box.ymin()) / voxel));
  g.nz = int(std::ceil((box.zmax() - box.zmin()) / voxel));
  if (double(g.nx) * g.ny * g.nz > 5e7)
    throw InvalidArgument("voxel_mm", "grid too large (" + std::to_string(g.nx) + "x" + std::to_string(g.ny) + "x" +
                                          std::to_string(g.nz) + ")");
  std::vector<unsigned char> ia, ib;
  in_parallel([&] { ia = inside_voxels(sa, g, reference); }, [&] { ib = inside_voxels(sb, g, reference); });
  std::size_t na = 0, nb = 0, nab = 0;
  for (std::size_t v = 0; v < ia.size(); ++v) {
    na += ia[v];
    nb += ib[v];
    nab += ia[v] & ib[v];
  }
  return na + nb ? 2.0 * double(nab) / double(na + nb) : 0.0;
}

}  // namespace detail
}  // namespace mcscan::reconstruction
