#include "mcscan/geometry/us_image.h"

#include <cmath>

#include "mcscan/core/error.h"

namespace mcscan::geometry {

TransducerFromUsImage::TransducerFromUsImage(const Eigen::Isometry3d& plane, double su, double sv)
    : plane_(plane), su_(su), sv_(sv) {
  if (!(su > 0 && sv > 0 && std::isfinite(su) && std::isfinite(sv)))
    throw InvalidArgument("pixel spacing", "must be positive and finite");
}

TransducerFromUsImage TransducerFromUsImage::from_matrix(const Eigen::Matrix4d& m, const std::string& what) {
  if (!m.allFinite()) throw InvalidArgument(what, "non-finite entries");
  const Eigen::Matrix3d a = m.topLeftCorner<3, 3>();
  const double su = a.col(0).norm(), sv = a.col(1).norm();
  if (su < 1e-9 || sv < 1e-9) throw InvalidArgument(what, "zero pixel spacing");
  Eigen::Vector3d cu = a.col(0) / su, cv = a.col(1) / sv;
  if (std::abs(cu.dot(cv)) > 1e-3) throw InvalidArgument(what, "image axes are not orthogonal (shear)");
  Eigen::Isometry3d plane = Eigen::Isometry3d::Identity();
  plane.linear().col(0) = cu;
  plane.linear().col(1) = cv;
  plane.linear().col(2) = cu.cross(cv);
  plane.translation() = m.block<3, 1>(0, 3);
  return TransducerFromUsImage(plane, su, sv);
}

Eigen::Matrix4d TransducerFromUsImage::matrix() const {
  Eigen::Matrix4d m = plane_.matrix();
  m.block<3, 1>(0, 0) *= su_;
  m.block<3, 1>(0, 1) *= sv_;
  return m;
}

Eigen::Vector3d TransducerFromUsImage::operator*(const UsPixel& px) const {
  return plane_ * Eigen::Vector3d(px.u * su_, px.v * sv_, 0.0);
}

UsPixel TransducerFromUsImage::pixel_of(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d q = plane_.inverse() * p;
  return {q.x() / su_, q.y() / sv_};
}

double TransducerFromUsImage::out_of_plane_mm(const Eigen::Vector3d& p) const {
  return (plane_.inverse() * p).z();
}

}  // namespace mcscan::geometry
