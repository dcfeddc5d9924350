#pragma once
// Reconstructed tumour vs. CT ground truth (paper Table 2): location error (centroid distance),
// diameter error (equivalent-sphere diameter from the volume; principal extents too), symmetric
// Hausdorff and mean surface distance, both volumes and the Dice of the enclosed volumes.
#include <optional>
#include <string>
#include <vector>

#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction {

struct CompareOptions {
  Eigen::Isometry3d cam_from_ct = Eigen::Isometry3d::Identity();  // applied after scaling (mm)
  double ct_scale_to_mm = 1.0;      // 1000 when the CT mesh file is in metres
  double mesh_scale_to_mm = 1.0;
  double sample_spacing_mm = 0.0;   // surface sampling for distances; 0: largest extent / 80
  double voxel_mm = 0.0;            // Dice grid; 0: about 3e5 voxels over the union bounding box
  double max_plausible_mm = 300.0;  // larger tumours get a units warning
  void validate() const;
};

struct CompareResult {
  bool closed = false;     // the reconstructed mesh
  bool ct_closed = false;  // the CT mesh
  bool self_intersecting = false;  // the reconstructed mesh folds through itself: no volume metrics
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero(), ct_centroid = Eigen::Vector3d::Zero();  // cam, mm
  double location_error_mm = 0.0;  // volume centroids when both closed, else area centroids
  std::optional<double> diameter_mm, ct_diameter_mm, diameter_error_mm;  // |d - d_ct|
  std::optional<double> volume_mm3, ct_volume_mm3, dice;
  Eigen::Vector3d extents_mm = Eigen::Vector3d::Zero(), ct_extents_mm = Eigen::Vector3d::Zero();
  double hausdorff_mm = 0.0, mean_surface_distance_mm = 0.0;
  double sample_spacing_mm = 0.0, voxel_mm = 0.0;
  std::vector<std::string> warnings;
};

/// Throws InvalidArgument on invalid meshes, and on sizes so different (x20) that the units must
/// be wrong (field "units").
CompareResult compare(const Mesh& mesh, const Mesh& ct, const CompareOptions& opt = {});

/// How dice_voxels tells the voxel centres inside a closed mesh. columns: each voxel column's centre
/// line meets the surface where it passes strictly inside a triangle (exact orientation
/// predicates), the centres above an odd number of crossings are inside (a line through an edge
/// or vertex is decided voxel by voxel as inside_test does). inside_test: CGAL::Side_of_triangle_mesh
/// for every voxel, the reference (the same voxels but for centres within rounding of the surface).
enum class DiceMethod { columns, inside_test };

/// Dice of the volumes two closed meshes enclose, counted on the voxel centres of a grid of
/// `voxel_mm` over the union bounding box (a centre on the surface is inside). Throws
/// InvalidArgument when a mesh is not closed or the grid has more than 5e7 voxels.
double dice_voxels(const Mesh& a, const Mesh& b, double voxel_mm, DiceMethod method = DiceMethod::columns);

struct SurfaceDistances {
  double hausdorff_mm = 0.0;  // symmetric: max over both directions
  double mean_mm = 0.0;       // mean over samples of both surfaces
  double a_to_b_max_mm = 0.0, b_to_a_max_mm = 0.0;
};

/// How surface_distances finds each sample's nearest point of the other surface. bvh: a hierarchy
/// of boxes in doubles picks the triangles within rounding of the nearest, CGAL's projection and
/// exact distance comparison choose among them (the two directions on two threads when
/// thread_budget allows). aabb_tree: CGAL::AABB_tree::squared_distance for every sample, the
/// reference (the same values but for exact ties between triangles).
enum class DistanceMethod { bvh, aabb_tree };

/// Samples both surfaces on a grid (CGAL sample_triangle_mesh: about one point per
/// sample_spacing_mm^2, plus edges and vertices) and measures each sample's distance to the other
/// surface. Throws InvalidArgument when the spacing is not > 0 or gives too many samples.
SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double sample_spacing_mm,
                                   DistanceMethod method = DistanceMethod::bvh);

/// JSON with the keys location_error_mm, diameter_error_mm, diameter_mm, ct_diameter_mm,
/// hausdorff_mm, mean_surface_distance_mm, volume_mm3, ct_volume_mm3, dice, closed (null when a
/// metric needs a volume that an open mesh does not have), and more.
std::string to_json(const CompareResult& r);

/// A rigid 4x4 transform from a file: an ITK/Slicer .tfm (io::read_registration_tfm: the node's
/// ToParent, LPS->RAS converted), or 16 numbers, row-major, in any layout (plain text, a
/// JSON or YAML list; non-numeric tokens such as keys are ignored). Throws FileError naming the
/// file if it does not hold exactly 16 numbers or the matrix is not rigid.
Eigen::Isometry3d read_transform_file(const std::string& path);

}  // namespace mcscan::reconstruction
