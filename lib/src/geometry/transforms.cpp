#include "mcscan/geometry/transforms.h"

#include <cmath>
#include <iomanip>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan::geometry {

Isometry3d isometry_from_matrix(const Matrix4d& m, const std::string& what, double tol) {
  if (!m.allFinite()) throw InvalidArgument(what, "matrix has non-finite entries");
  const Eigen::RowVector4d last = m.row(3);
  if ((last - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > tol)
    throw InvalidArgument(what, "last row must be [0 0 0 1]");
  const Eigen::Matrix3d r = m.topLeftCorner<3, 3>();
  if ((r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > tol * 10 ||
      r.determinant() < 0)
    throw InvalidArgument(what, "rotation part is not orthonormal with det +1 (not a rigid transform)");
  Isometry3d t = Isometry3d::Identity();
  t.linear() = Eigen::Quaterniond(r).normalized().toRotationMatrix();
  t.translation() = m.block<3, 1>(0, 3);
  return t;
}

Matrix4d matrix_from_isometry(const Isometry3d& t) { return t.matrix(); }

Matrix4d parse_matrix_row_major(const std::string& text, const std::string& what) {
  std::istringstream in(text);
  Matrix4d m;
  for (int i = 0; i < 16; ++i) {
    std::string tok;
    if (!(in >> tok)) throw InvalidArgument(what, "expected 16 numbers, got " + std::to_string(i));
    char* end = nullptr;
    const double v = std::strtod(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0' || !std::isfinite(v))
      throw InvalidArgument(what, "not a finite number: '" + tok + "'");
    m(i / 4, i % 4) = v;
  }
  std::string extra;
  if (in >> extra) throw InvalidArgument(what, "expected 16 numbers, found more");
  return m;
}

std::string format_matrix_row_major(const Matrix4d& m) {
  std::ostringstream out;
  out << std::setprecision(10);
  for (int i = 0; i < 16; ++i) {
    if (i) out << ' ';
    const double v = m(i / 4, i % 4);
    out << (v == 0.0 ? 0.0 : v);  // no "-0"
  }
  return out.str();
}

Isometry3d make_isometry(const Vector3d& rv, const Vector3d& t) {
  Isometry3d x = Isometry3d::Identity();
  const double a = rv.norm();
  if (a > 0) x.linear() = Eigen::AngleAxisd(a, rv / a).toRotationMatrix();
  x.translation() = t;
  return x;
}

Isometry3d make_translation(const Vector3d& t) {
  Isometry3d x = Isometry3d::Identity();
  x.translation() = t;
  return x;
}

double rotation_error_rad(const Isometry3d& a, const Isometry3d& b) {
  // acos(trace) is ill-conditioned near 0: use the quaternion form.
  const Eigen::Quaterniond q(Eigen::Matrix3d(a.linear().transpose() * b.linear()));
  return 2.0 * std::atan2(q.vec().norm(), std::abs(q.w()));
}

double translation_error_mm(const Isometry3d& a, const Isometry3d& b) {
  return (a.translation() - b.translation()).norm();
}

PoseError pose_error(const Isometry3d& a, const Isometry3d& b) {
  return {rotation_error_rad(a, b) * 180.0 / M_PI, translation_error_mm(a, b)};
}

Isometry3d interpolate(const Isometry3d& a, const Isometry3d& b, double s) {
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  Isometry3d x = Isometry3d::Identity();
  x.linear() = qa.slerp(s, qb).toRotationMatrix();
  x.translation() = (1.0 - s) * a.translation() + s * b.translation();
  return x;
}

bool is_finite(const Isometry3d& t) { return t.matrix().allFinite(); }

Isometry3d orthonormalized(const Isometry3d& t) {
  Isometry3d x = t;
  x.linear() = Eigen::Quaterniond(t.linear()).normalized().toRotationMatrix();
  return x;
}

}  // namespace mcscan::geometry
