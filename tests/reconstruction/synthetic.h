#pragma once
// Synthetic sweeps with exact geometry for the reconstruction tests.
#include <cmath>
#include <random>
#include <vector>

#include "mcscan/reconstruction/loft.h"

namespace mcscan::test {

/// Ellipse cross-sections of the ellipsoid x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 at z = z0 .. z1
/// (`count` slices), `m` points each, posed by `pose`.
inline std::vector<reconstruction::Contour3d> ellipsoid_slices(double a, double b, double c, double z0, double z1,
                                                               int count, int m,
                                                               const Eigen::Isometry3d& pose = Eigen::Isometry3d::Identity()) {
  std::vector<reconstruction::Contour3d> out;
  for (int k = 0; k < count; ++k) {
    const double z = z0 + (z1 - z0) * k / (count - 1);
    const double s = std::sqrt(std::max(0.0, 1.0 - z * z / (c * c)));
    reconstruction::Contour3d ring;
    for (int i = 0; i < m; ++i) {
      const double t = 2.0 * M_PI * i / m;
      ring.push_back(pose * Eigen::Vector3d(a * s * std::cos(t), b * s * std::sin(t), z));
    }
    out.push_back(ring);
  }
  return out;
}

/// Segmentation jitter: each contour shifted in its (z) plane by N(0, shift_sigma_mm) per axis and,
/// if scale_sigma > 0, scaled about its centroid by 1 + N(0, scale_sigma); seeded.
inline void jitter_slices(std::vector<reconstruction::Contour3d>& slices, double shift_sigma_mm, double scale_sigma,
                          unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  for (auto& c : slices) {
    const Eigen::Vector3d shift(shift_sigma_mm * n(rng), shift_sigma_mm * n(rng), 0.0);
    const double scale = scale_sigma > 0 ? 1.0 + scale_sigma * n(rng) : 1.0;
    Eigen::Vector3d o = Eigen::Vector3d::Zero();
    for (const auto& p : c) o += p;
    o /= static_cast<double>(c.size());
    for (auto& p : c) p = o + scale * (p - o) + shift;
  }
}

/// Volume of the ellipsoid between the planes z0 and z1.
inline double ellipsoid_volume_between(double a, double b, double c, double z0, double z1) {
  auto f = [&](double z) { return z - z * z * z / (3.0 * c * c); };
  return M_PI * a * b * (f(z1) - f(z0));
}

}  // namespace mcscan::test
