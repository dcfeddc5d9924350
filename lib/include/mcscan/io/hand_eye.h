#pragma once
// Hand-eye calibration file (written by `mcscan calibrate hand-eye`, read by the session):
//   base_from_cam: 16 numbers, 4x4 row-major, mm   (the paper's T_B^C: camera pose in the robot base)
//   ee_from_marker: 16 numbers, optional           (the marker plate's pose on the end-effector)
//   residuals: {translation_mm, rotation_deg, reprojection_px, poses}   optional, informative
// YAML; unknown keys are refused. Written to a temporary name and renamed.
#include <Eigen/Geometry>
#include <optional>
#include <string>

namespace mcscan::io {

struct HandEyeResiduals {
  double translation_mm = -1;   // RMS of the AX = ZB loop closure over the poses (mm), -1 unknown
  double rotation_deg = -1;     // and its rotation part (deg)
  double reprojection_px = -1;  // RMS reprojection error of the marker dots after refinement (px)
  int poses = 0;                // number of (image, measured_cp) pairs used
};

struct HandEyeCalibration {
  Eigen::Isometry3d base_from_cam = Eigen::Isometry3d::Identity();
  std::optional<Eigen::Isometry3d> ee_from_marker;
  HandEyeResiduals residuals;
  std::string source;  // free text: how it was made
};

/// Throws FileError naming the file and key (missing, not 16 finite numbers, not rigid).
HandEyeCalibration read_hand_eye(const std::string& path);
/// Throws FileError when the file cannot be written.
void write_hand_eye(const std::string& path, const HandEyeCalibration& calibration);

}  // namespace mcscan::io
