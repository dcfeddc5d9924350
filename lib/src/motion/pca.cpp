#include "mcscan/motion/pca.h"

#include <Eigen/Eigenvalues>
#include <string>

#include "mcscan/core/error.h"

namespace mcscan::motion {

void PcaResult::flip() {
  direction_cam = -direction_cam;
  axes_cam.col(0) = -axes_cam.col(0);
  for (double& z : projection_mm) z = -z;
}

PcaResult principal_motion(const std::vector<Eigen::Vector3d>& d) {
  if (d.size() < 3)
    throw InvalidArgument("trace", "PCA needs at least 3 samples (got " + std::to_string(d.size()) + ")");
  PcaResult r;
  for (std::size_t i = 0; i < d.size(); ++i) {
    if (!d[i].allFinite())
      throw InvalidArgument("trace", "non-finite displacement at sample " + std::to_string(i));
    r.mean_mm += d[i];
  }
  r.mean_mm /= static_cast<double>(d.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : d) {
    const Eigen::Vector3d c = p - r.mean_mm;
    cov += c * c.transpose();
  }
  cov /= static_cast<double>(d.size() - 1);
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  // Eigen sorts ascending; we want descending.
  for (int k = 0; k < 3; ++k) {
    r.eigenvalues_mm2[k] = std::max(0.0, es.eigenvalues()[2 - k]);
    r.axes_cam.col(k) = es.eigenvectors().col(2 - k).normalized();
  }
  const double total = r.eigenvalues_mm2.sum();
  r.explained_variance = total > 0 ? r.eigenvalues_mm2[0] / total : 0.0;
  r.direction_cam = r.axes_cam.col(0);
  r.projection_mm.reserve(d.size());
  for (const auto& p : d) r.projection_mm.push_back(r.direction_cam.dot(p));
  return r;
}

}  // namespace mcscan::motion
