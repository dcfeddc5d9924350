#pragma once
// Private: the CGAL work of the module behind plain types, so that CGAL headers are compiled in
// mesh_cgal.cpp, wrap_cgal.cpp and isosurface_cgal.cpp only.
#include <array>
#include <functional>
#include <memory>
#include <vector>

#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction::detail {

/// Runs both; `second` on another thread when thread_budget(2) allows (compare's two meshes are
/// independent up to the distances). The first exception is rethrown after both have finished.
void in_parallel(const std::function<void()>& first, const std::function<void()>& second);

/// A mesh repaired as analyse, surface_distances and dice_voxels repair theirs (merged, oriented,
/// outward when closed: a CGAL Surface_mesh behind Impl), once for all three (compare()).
class RepairedMesh {
 public:
  explicit RepairedMesh(const Mesh& mesh);
  RepairedMesh(RepairedMesh&&) noexcept;
  RepairedMesh& operator=(RepairedMesh&&) noexcept;
  ~RepairedMesh();
  struct Impl;
  const Impl& impl() const { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

/// reconstruction::analyse, surface_distances and dice_voxels (mesh.h, compare.h) of repaired meshes.
MeshProperties analyse(const RepairedMesh& mesh);
SurfaceDistances surface_distances(const RepairedMesh& a, const RepairedMesh& b, double sample_spacing_mm,
                                   DistanceMethod method);
double dice_voxels(const RepairedMesh& a, const RepairedMesh& b, double voxel_mm, DiceMethod method);

/// reconstruction::surface_distances (compare.h).
SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double sample_spacing_mm, DistanceMethod method);

/// A triangle's corners in the order of CGAL's AABB_face_graph_triangle_primitive datum.
using Triangle = std::array<Eigen::Vector3d, 3>;

/// Squared distances from points to the nearest of the triangles, the values
/// CGAL::AABB_tree::squared_distance gives (compare_distances.cpp); each query starts from the
/// previous one's nearest triangle, so nearby consecutive points are cheap. Throws
/// InvalidArgument when there is no triangle.
class NearestTriangles {
 public:
  explicit NearestTriangles(const std::vector<Triangle>& triangles);
  ~NearestTriangles();
  double squared_distance(const Eigen::Vector3d& point);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// reconstruction::dice_voxels (compare.h).
double dice_voxels(const Mesh& a, const Mesh& b, double voxel_mm, DiceMethod method);

/// CGAL::alpha_wrap_3 of a point set.
Mesh alpha_wrap(const std::vector<Eigen::Vector3d>& points, double alpha_mm, double offset_mm);

/// A scalar field sampled on a regular grid (x fastest), voxel (0,0,0) centred at `origin_mm`.
struct GridField {
  int nx = 0, ny = 0, nz = 0;
  Eigen::Vector3d origin_mm = Eigen::Vector3d::Zero();
  double spacing_mm = 1.0;
  std::vector<float> values;
};

/// The closed surface {trilinear(field) = iso} around the part where field > iso (CGAL Mesh_3,
/// implicit domain, manifold facets only), with facets of about `facet_size_mm` and at most
/// `facet_distance_mm` from the iso-surface. The field must be <= iso on the grid's border;
/// `inside_mm`, a point where field > iso, starts Mesh_3's search for the surface.
Mesh isosurface(const GridField& field, double iso, const Eigen::Vector3d& inside_mm, double facet_size_mm,
                double facet_distance_mm);

}  // namespace mcscan::reconstruction::detail
