#pragma once
// The ultrasound image frame U: pixel (u, v) scaled by the pixel spacing. Not rigid, so it is a
// type of its own and never an Isometry3d. The paper's T_U^D is `TransducerFromUsImage`.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

namespace mcscan::geometry {

/// A pixel position in the ultrasound image (column u, row v), in pixels.
struct UsPixel {
  double u = 0.0;
  double v = 0.0;
};

/// Maps ultrasound image pixels to the transducer frame D:
///   p_in_transducer = transducer_from_us_plane * [u * spacing_u_mm, v * spacing_v_mm, 0]^T
class TransducerFromUsImage {
 public:
  TransducerFromUsImage() = default;
  TransducerFromUsImage(const Eigen::Isometry3d& transducer_from_us_plane, double spacing_u_mm,
                        double spacing_v_mm);

  /// From a general 4x4 affine (as PLUS stores ImageToProbe): the column norms of the 3x3 part are
  /// the spacings. Throws InvalidArgument if the matrix is degenerate or has shear.
  static TransducerFromUsImage from_matrix(const Eigen::Matrix4d& m, const std::string& what = "ImageToProbe");
  Eigen::Matrix4d matrix() const;

  Eigen::Vector3d operator*(const UsPixel& px) const;
  /// Inverse mapping of a point in D onto the image plane (drops the out-of-plane component).
  UsPixel pixel_of(const Eigen::Vector3d& p_in_transducer) const;
  /// Signed distance of a point in D from the image plane (mm).
  double out_of_plane_mm(const Eigen::Vector3d& p_in_transducer) const;

  const Eigen::Isometry3d& transducer_from_us_plane() const { return plane_; }
  double spacing_u_mm() const { return su_; }
  double spacing_v_mm() const { return sv_; }

 private:
  Eigen::Isometry3d plane_ = Eigen::Isometry3d::Identity();
  double su_ = 1.0, sv_ = 1.0;
};

}  // namespace mcscan::geometry
