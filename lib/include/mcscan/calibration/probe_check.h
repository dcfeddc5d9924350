#pragma once
// Probe (image -> transducer) calibration check: a PLUS calibration matrix `ImageToProbe` (pixels
// to mm, scale folded into the matrix) is decomposed into pixel spacing, a rotation and the skew
// left between the image axes, and the image's extent in the probe frame. Used to check a
// PlusDeviceSet file against the probe's declared geometry before a session uses it.
#include <Eigen/Core>
#include <string>

namespace mcscan::calibration {

/// The `Matrix` of <Transform From="from" To="to"> in a PlusDeviceSet XML file (CoordinateDefinitions).
/// Throws FileError naming the file when it cannot be read, has no <Transform>, or the matrix is not
/// 16 numbers with a last row 0 0 0 1; InvalidArgument("from/to") listing the file's transforms
/// when this one is not among them.
Eigen::Matrix4d read_plus_transform(const std::string& xml_path, const std::string& from, const std::string& to);

struct ImageToProbeCheck {
  Eigen::Vector3d spacing_mm = Eigen::Vector3d::Zero();  // column norms: mm per pixel along image x, y (and z)
  double skew_deg = 0.0;       // largest deviation from 90 deg between two of the three axes
  bool mirrored = false;       // the axes form a left-handed frame (determinant < 0)
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();  // the columns normalised (nearest rotation
                                                           // of them when skew is small)
  Eigen::Vector3d width_mm = Eigen::Vector3d::Zero();   // the image's first row, end to end, in the probe frame
  Eigen::Vector3d height_mm = Eigen::Vector3d::Zero();  // its first column, top to bottom
  Eigen::Vector3d origin_mm = Eigen::Vector3d::Zero();  // pixel (0, 0) in the probe frame
};

/// `probe_from_image` maps pixel (u, v, 0, 1) to mm; width/height are the image's size in pixels.
/// Throws InvalidArgument("probe_from_image") when it is not finite or has a zero column.
ImageToProbeCheck check_image_to_probe(const Eigen::Matrix4d& probe_from_image, int width_px, int height_px);

}  // namespace mcscan::calibration
