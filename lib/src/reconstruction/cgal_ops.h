#pragma once
// Private: the CGAL work of the module behind plain types, so that CGAL headers are compiled in
// mesh_cgal.cpp and wrap_cgal.cpp only.
#include <vector>

#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction::detail {

struct SurfaceDistances {
  double hausdorff_mm = 0.0;  // symmetric: max over both directions
  double mean_mm = 0.0;       // mean over samples of both surfaces
  double a_to_b_max_mm = 0.0, b_to_a_max_mm = 0.0;
};

/// Samples both surfaces (about one point per sample_spacing_mm^2, plus vertices) and measures the
/// distances to the other surface with AABB trees.
SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double sample_spacing_mm);

/// Dice of the enclosed volumes on a voxel grid (CGAL::Side_of_triangle_mesh); both closed.
double dice_voxels(const Mesh& a, const Mesh& b, double voxel_mm);

/// CGAL::alpha_wrap_3 of a point set.
Mesh alpha_wrap(const std::vector<Eigen::Vector3d>& points, double alpha_mm, double offset_mm);

}  // namespace mcscan::reconstruction::detail
