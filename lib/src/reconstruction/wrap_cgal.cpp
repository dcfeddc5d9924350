// CGAL::alpha_wrap_3 (the only user of the Alpha_wrap_3 package; its own translation unit).
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/Polygon_mesh_processing/connected_components.h>
#include <CGAL/alpha_wrap_3.h>

#include "cgal_ops.h"
#include "mcscan/core/error.h"

namespace mcscan::reconstruction::detail {

Mesh alpha_wrap(const std::vector<Eigen::Vector3d>& points, double alpha_mm, double offset_mm) {
  using K = CGAL::Exact_predicates_inexact_constructions_kernel;
  if (!(alpha_mm > 0.0)) throw InvalidArgument("alpha_mm", "must be > 0, got " + std::to_string(alpha_mm));
  if (!(offset_mm > 0.0)) throw InvalidArgument("offset_mm", "must be > 0, got " + std::to_string(offset_mm));
  if (points.size() < 4) throw InvalidArgument("points", "alpha wrap needs at least 4 points");
  std::vector<K::Point_3> pts;
  pts.reserve(points.size());
  for (const auto& p : points) pts.emplace_back(p.x(), p.y(), p.z());
  CGAL::Surface_mesh<K::Point_3> wrap;
  CGAL::alpha_wrap_3(pts, alpha_mm, offset_mm, wrap);
  // A tumour is one solid: where the carving reached the inside of the sampled surface (through
  // a gap between jittery contours) the wrap has an inner, inward-facing shell as well, which
  // would hollow the volume out. Keep the outer shell (the largest component).
  CGAL::Polygon_mesh_processing::keep_largest_connected_components(wrap, 1);
  wrap.collect_garbage();
  Mesh m;
  std::vector<int> index(wrap.number_of_vertices() + wrap.number_of_removed_vertices(), -1);
  for (auto v : wrap.vertices()) {
    index[v.idx()] = int(m.vertices.size());
    const auto& p = wrap.point(v);
    m.vertices.emplace_back(p.x(), p.y(), p.z());
  }
  for (auto f : wrap.faces()) {
    std::array<int, 3> t{};
    int k = 0;
    for (auto v : CGAL::vertices_around_face(wrap.halfedge(f), wrap))
      if (k < 3) t[k++] = index[v.idx()];
    m.triangles.push_back(t);
  }
  return m;
}

}  // namespace mcscan::reconstruction::detail
