// CGAL Mesh_3 on an implicit domain: the iso-surface of a sampled field (the only user of Mesh_3;
// its own translation unit). Debian's CGAL 5.5 has no Isosurfacing_3 (CGAL 6).
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Labeled_mesh_domain_3.h>
#include <CGAL/Mesh_complex_3_in_triangulation_3.h>
#include <CGAL/Mesh_criteria_3.h>
#include <CGAL/Mesh_triangulation_3.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/facets_in_complex_3_to_triangle_mesh.h>
#include <CGAL/make_mesh_3.h>

#include <algorithm>
#include <cmath>
#include <functional>

#include "cgal_ops.h"
#include "mcscan/core/error.h"

namespace mcscan::reconstruction::detail {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Domain = CGAL::Labeled_mesh_domain_3<K>;
using Tr = CGAL::Mesh_triangulation_3<Domain, CGAL::Default, CGAL::Sequential_tag>::type;
using C3t3 = CGAL::Mesh_complex_3_in_triangulation_3<Tr>;
using Criteria = CGAL::Mesh_criteria_3<Tr>;

/// Trilinear interpolation of the field at p (mm); 0 outside the grid.
double trilinear(const GridField& f, const K::Point_3& p) {
  const double gx = (p.x() - f.origin_mm.x()) / f.spacing_mm, gy = (p.y() - f.origin_mm.y()) / f.spacing_mm,
               gz = (p.z() - f.origin_mm.z()) / f.spacing_mm;
  if (!(gx >= 0 && gy >= 0 && gz >= 0 && gx <= f.nx - 1 && gy <= f.ny - 1 && gz <= f.nz - 1)) return 0.0;
  const int x0 = std::min(int(gx), f.nx - 2), y0 = std::min(int(gy), f.ny - 2), z0 = std::min(int(gz), f.nz - 2);
  const double tx = gx - x0, ty = gy - y0, tz = gz - z0;
  auto at = [&](int x, int y, int z) { return double(f.values[(std::size_t(z) * f.ny + y) * f.nx + x]); };
  const double c00 = at(x0, y0, z0) * (1 - tx) + at(x0 + 1, y0, z0) * tx;
  const double c10 = at(x0, y0 + 1, z0) * (1 - tx) + at(x0 + 1, y0 + 1, z0) * tx;
  const double c01 = at(x0, y0, z0 + 1) * (1 - tx) + at(x0 + 1, y0, z0 + 1) * tx;
  const double c11 = at(x0, y0 + 1, z0 + 1) * (1 - tx) + at(x0 + 1, y0 + 1, z0 + 1) * tx;
  return (c00 * (1 - ty) + c10 * ty) * (1 - tz) + (c01 * (1 - ty) + c11 * ty) * tz;
}

}  // namespace

Mesh isosurface(const GridField& f, double iso, const Eigen::Vector3d& inside_mm, double facet_size_mm,
                double facet_distance_mm) {
  if (f.nx < 2 || f.ny < 2 || f.nz < 2 || f.values.size() != std::size_t(f.nx) * f.ny * f.nz)
    throw InvalidArgument("field", "needs at least 2 x 2 x 2 samples");
  if (!(facet_size_mm > 0) || !(facet_distance_mm > 0))
    throw InvalidArgument("facet_size_mm", "facet size and distance must be > 0");
  // Mesh_3's domain: negative inside.
  const std::function<double(const K::Point_3&)> fn = [&f, iso](const K::Point_3& p) { return iso - trilinear(f, p); };
  const K::Point_3 centre(inside_mm.x(), inside_mm.y(), inside_mm.z());
  if (fn(centre) >= 0) throw InvalidArgument("inside_mm", "is not inside the iso-surface");
  double r2 = 0;  // a sphere about the inside point that holds the whole grid
  for (int c = 0; c < 8; ++c) {
    const Eigen::Vector3d corner =
        f.origin_mm + f.spacing_mm * Eigen::Vector3d((c & 1) ? f.nx - 1 : 0, (c & 2) ? f.ny - 1 : 0, (c & 4) ? f.nz - 1 : 0);
    r2 = std::max(r2, (corner - inside_mm).squaredNorm());
  }
  CGAL::Random rng(0);  // the same surface every run
  namespace p = CGAL::parameters;
  const Domain domain = Domain::create_implicit_mesh_domain(fn, K::Sphere_3(centre, r2 * 1.01),
                                                            p::relative_error_bound = 1e-6, p::p_rng = &rng);
  const Criteria criteria(p::facet_angle = 25, p::facet_size = facet_size_mm, p::facet_distance = facet_distance_mm);
  const C3t3 c3t3 = CGAL::make_mesh_3<C3t3>(domain, criteria, p::no_perturb(), p::no_exude(), p::manifold());
  CGAL::Surface_mesh<K::Point_3> sm;
  CGAL::facets_in_complex_3_to_triangle_mesh(c3t3, sm);
  Mesh m;
  std::vector<int> index(sm.number_of_vertices() + sm.number_of_removed_vertices(), -1);
  for (auto v : sm.vertices()) {
    index[v.idx()] = int(m.vertices.size());
    const auto& q = sm.point(v);
    m.vertices.emplace_back(q.x(), q.y(), q.z());
  }
  for (auto fc : sm.faces()) {
    std::array<int, 3> t{};
    int k = 0;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(fc), sm))
      if (k < 3) t[k++] = index[v.idx()];
    m.triangles.push_back(t);
  }
  return m;
}

}  // namespace mcscan::reconstruction::detail
