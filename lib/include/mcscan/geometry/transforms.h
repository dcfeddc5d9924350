#pragma once
// Rigid transforms follow the `b_from_a` convention: `b_from_a * p_in_a == p_in_b`.
// The paper's T_X^Y (pose of Y in X) is `x_from_y`. Units: millimetres, radians. See docs/frames.md.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

namespace mcscan::geometry {

using Isometry3d = Eigen::Isometry3d;
using Vector3d = Eigen::Vector3d;
using Matrix4d = Eigen::Matrix4d;

/// 4x4 homogeneous matrix to a rigid transform. Throws InvalidArgument (naming `what`) unless the
/// matrix is finite, its last row is [0 0 0 1] and its rotation is orthonormal with det +1
/// (tolerance `tol`, relative). The rotation is re-orthonormalised.
Isometry3d isometry_from_matrix(const Matrix4d& m, const std::string& what = "matrix",
                                double tol = 1e-3);
Matrix4d matrix_from_isometry(const Isometry3d& t);

/// 16 numbers, row-major (the PLUS / 3D Slicer layout). Throws InvalidArgument if not 16 finite numbers.
Matrix4d parse_matrix_row_major(const std::string& text, const std::string& what = "matrix");
std::string format_matrix_row_major(const Matrix4d& m);

/// Rotation by angle-axis (radians) and translation (mm).
Isometry3d make_isometry(const Vector3d& rotation_vector_rad, const Vector3d& translation_mm);
Isometry3d make_translation(const Vector3d& translation_mm);

/// Angle of the relative rotation between a and b, radians, in [0, pi].
double rotation_error_rad(const Isometry3d& a, const Isometry3d& b);
/// Distance between the translations of a and b (mm).
double translation_error_mm(const Isometry3d& a, const Isometry3d& b);

struct PoseError {
  double rotation_deg = 0.0;
  double translation_mm = 0.0;
};
PoseError pose_error(const Isometry3d& a, const Isometry3d& b);

/// Interpolation between two poses at s in [0, 1]: slerp of rotation, linear translation.
Isometry3d interpolate(const Isometry3d& a, const Isometry3d& b, double s);

/// True when every coefficient is finite.
bool is_finite(const Isometry3d& t);

/// Re-orthonormalise the rotation part (guards accumulated products).
Isometry3d orthonormalized(const Isometry3d& t);

}  // namespace mcscan::geometry
