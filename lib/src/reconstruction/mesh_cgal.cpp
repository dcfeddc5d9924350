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

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <numeric>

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

MeshProperties analyse(const Mesh& mesh) {
  MeshProperties r;
  SMesh sm = to_repaired_smesh(mesh, &r.message);
  r.vertices = sm.number_of_vertices();
  r.triangles = sm.number_of_faces();
  for (auto h : sm.halfedges())
    if (sm.is_border(h)) ++r.border_edges;
  r.closed = CGAL::is_closed(sm);
  r.self_intersecting = PMP::does_self_intersect(sm);
  r.area_mm2 = PMP::area(sm);
  if (r.closed) {
    // A volume is never negative: where orient_to_bound_a_volume could not decide (a folded,
    // self-intersecting surface) the faces are turned so that the signed volume is positive.
    if (PMP::volume(sm) < 0) PMP::reverse_face_orientations(sm);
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
std::vector<Point> samples(const SMesh& sm, double spacing) {
  std::vector<Point> pts;
  PMP::sample_triangle_mesh(sm, std::back_inserter(pts),
                            CGAL::parameters::use_grid_sampling(true).grid_spacing(spacing));
  return pts;
}
}  // namespace

SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double spacing) {
  if (!(spacing > 0.0)) throw InvalidArgument("sample_spacing_mm", "must be > 0");
  const SMesh sa = to_repaired_smesh(a, nullptr), sb = to_repaired_smesh(b, nullptr);
  // Grid sampling puts about area / spacing^2 points on each surface: bounded (core/limits.h).
  const double area = double(PMP::area(sa)) + double(PMP::area(sb));
  check_limit(limits::sample_points, static_cast<long double>(area) / (static_cast<long double>(spacing) * spacing),
              "sample_spacing_mm");
  Tree ta(faces(sa).first, faces(sa).second, sa), tb(faces(sb).first, faces(sb).second, sb);
  ta.accelerate_distance_queries();
  tb.accelerate_distance_queries();
  SurfaceDistances d;
  double sum = 0.0;
  std::size_t n = 0;
  for (const auto& p : samples(sa, spacing)) {
    const double e = std::sqrt(tb.squared_distance(p));
    d.a_to_b_max_mm = std::max(d.a_to_b_max_mm, e);
    sum += e;
    ++n;
  }
  for (const auto& p : samples(sb, spacing)) {
    const double e = std::sqrt(ta.squared_distance(p));
    d.b_to_a_max_mm = std::max(d.b_to_a_max_mm, e);
    sum += e;
    ++n;
  }
  d.hausdorff_mm = std::max(d.a_to_b_max_mm, d.b_to_a_max_mm);
  d.mean_mm = n ? sum / double(n) : 0.0;
  return d;
}

double dice_voxels(const Mesh& a, const Mesh& b, double voxel) {
  if (!(voxel > 0.0)) throw InvalidArgument("voxel_mm", "must be > 0");
  const SMesh sa = to_repaired_smesh(a, nullptr), sb = to_repaired_smesh(b, nullptr);
  if (!CGAL::is_closed(sa) || !CGAL::is_closed(sb)) throw InvalidArgument("mesh", "Dice needs closed meshes");
  const auto ba = PMP::bbox(sa), bb = PMP::bbox(sb);
  const auto box = ba + bb;
  const int nx = int(std::ceil((box.xmax() - box.xmin()) / voxel)),
            ny = int(std::ceil((box.ymax() - box.ymin()) / voxel)),
            nz = int(std::ceil((box.zmax() - box.zmin()) / voxel));
  if (double(nx) * ny * nz > 5e7) throw InvalidArgument("voxel_mm", "grid too large (" + std::to_string(nx) + "x" +
                                                        std::to_string(ny) + "x" + std::to_string(nz) + ")");
  CGAL::Side_of_triangle_mesh<SMesh, K> in_a(sa), in_b(sb);
  auto inside_box = [](const CGAL::Bbox_3& bx, double x, double y, double z) {
    return x >= bx.xmin() && x <= bx.xmax() && y >= bx.ymin() && y <= bx.ymax() && z >= bx.zmin() && z <= bx.zmax();
  };
  std::size_t na = 0, nb = 0, nab = 0;
  for (int i = 0; i < nx; ++i)
    for (int j = 0; j < ny; ++j)
      for (int k = 0; k < nz; ++k) {
        const double x = box.xmin() + (i + 0.5) * voxel, y = box.ymin() + (j + 0.5) * voxel,
                     z = box.zmin() + (k + 0.5) * voxel;
        const Point p(x, y, z);
        const bool ia = inside_box(ba, x, y, z) && in_a(p) != CGAL::ON_UNBOUNDED_SIDE;
        const bool ib = inside_box(bb, x, y, z) && in_b(p) != CGAL::ON_UNBOUNDED_SIDE;
        na += ia;
        nb += ib;
        nab += ia && ib;
      }
  return na + nb ? 2.0 * double(nab) / double(na + nb) : 0.0;
}

}  // namespace detail
}  // namespace mcscan::reconstruction
