#pragma once
// §2.1: PCA of the 3D displacement trace. The component with the largest eigenvalue is the
// respiratory motion; the 1-D projection onto it is what Eq. (1) is fitted to.
#include <Eigen/Core>
#include <vector>

namespace mcscan::motion {

struct PcaResult {
  Eigen::Vector3d mean_mm = Eigen::Vector3d::Zero();       // mean displacement (camera frame, mm)
  Eigen::Vector3d direction_cam = Eigen::Vector3d::UnitZ();  // principal direction, unit, camera frame
  Eigen::Matrix3d axes_cam = Eigen::Matrix3d::Identity();    // columns: components, largest first
  Eigen::Vector3d eigenvalues_mm2 = Eigen::Vector3d::Zero();  // descending (mm^2)
  double explained_variance = 0.0;  // eigenvalues_mm2[0] / sum, in [0, 1]
  /// direction_cam . d_t (mm): the projection of each displacement (NOT mean-centred, so the
  /// reference sample projects to 0 and the model's z0 is relative to the reference).
  std::vector<double> projection_mm;

  /// Flips the principal direction (and the projection); PCA leaves the sign free.
  void flip();
};

/// PCA of displacements d_t (camera frame, mm). Throws InvalidArgument("trace") with fewer than
/// 3 samples or non-finite values.
PcaResult principal_motion(const std::vector<Eigen::Vector3d>& displacements_mm);

}  // namespace mcscan::motion
