#pragma once
// Robot-world / hand-eye calibration of a fixed endoscope and a marker on the arm (the paper's
// T_B^C, §2.2): from N pairs (left image of the probe's dot marker, measured_cp = base_from_ee),
//   cam_from_marker_i = cam_from_base * base_from_ee_i * ee_from_marker        (AX = ZB)
// is solved in closed form (cv::calibrateRobotWorldHandEye, Shah) and then refined with Ceres on
// the marker dots' reprojection error over all images (6 + 6 parameters). Degenerate pose sets
// (too few poses, too little rotation, rotations all about one axis) are refused with a message.
#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "mcscan/io/hand_eye.h"
#include "mcscan/tracking/marker.h"

namespace mcscan::calibration {

struct HandEyeSettings {
  int min_poses = 5;                      // pairs with the marker found (AX = ZB needs 3; 5 for margin)
  double min_rotation_spread_deg = 15.0;  // largest rotation between two poses' ee orientations (deg)
  double min_axis_spread_deg = 10.0;      // spread of the relative rotation axes (deg; 0 = one axis)
  double min_relative_rotation_deg = 2.0;  // relative rotations below this do not define an axis (deg)
  bool refine = true;                     // Ceres refinement of the reprojection error
  double huber_px = 0.0;                  // Huber loss scale (px); 0 = plain least squares
  int max_iterations = 200;               // Ceres iterations
  double max_reprojection_rms_px = 8.0;   // refined RMS above this: ok = false (wrong pairs, outliers);
                                          // 0.1 mm / 0.05 deg of measured_cp noise alone gives ~2.8 px
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// One pair after marker detection.
struct HandEyeObservation {
  std::string name;                                           // image name (messages)
  Eigen::Isometry3d base_from_ee = Eigen::Isometry3d::Identity();    // measured_cp (mm)
  Eigen::Isometry3d cam_from_marker = Eigen::Isometry3d::Identity();  // solvePnP of the dots (mm)
  std::vector<cv::Point2f> dots_px;  // detected dot centres (distorted image, pattern order)
};

struct HandEyePoseResidual {
  std::string name;
  double translation_mm = 0.0;    // loop closure |base_from_ee * ee_from_marker - base_from_cam * cam_from_marker|
  double rotation_deg = 0.0;      // and its rotation angle
  double reprojection_px = 0.0;   // RMS of this image's dots under the calibrated chain
};

struct HandEyeResult {
  bool converged = false;  // Ceres converged (or no refinement asked)
  bool ok = false;         // a usable calibration: enough poses, not degenerate, converged, RMS within bound
  std::string message;     // why not ok, or a one-line summary
  Eigen::Isometry3d base_from_cam = Eigen::Isometry3d::Identity();   // mm
  Eigen::Isometry3d ee_from_marker = Eigen::Isometry3d::Identity();  // mm
  Eigen::Isometry3d base_from_cam_initial = Eigen::Isometry3d::Identity();   // closed form (OpenCV)
  Eigen::Isometry3d ee_from_marker_initial = Eigen::Isometry3d::Identity();
  int poses_used = 0;
  double rotation_spread_deg = 0.0;        // largest rotation between two poses
  double axis_spread_deg = 0.0;            // spread of the relative rotation axes
  double loop_translation_rms_mm = -1.0;   // RMS over poses of the loop closure (refined chain)
  double loop_rotation_rms_deg = -1.0;
  double reprojection_rms_px = -1.0;       // all dots, refined chain
  double reprojection_max_px = -1.0;
  double initial_reprojection_rms_px = -1.0;  // all dots, closed-form chain
  std::vector<HandEyePoseResidual> per_pose;
  std::vector<std::string> not_found;      // images where the marker was not found (and why)

  /// The calibration file's content (mcscan/io/hand_eye.h).
  io::HandEyeCalibration to_file(const std::string& source) const;
};

/// Solves from detected pairs. Never throws for a degenerate set (ok = false, message names what is
/// missing); throws InvalidArgument for bad settings, pattern or intrinsics, or dots_px sizes that
/// do not match the pattern.
HandEyeResult solve_hand_eye(const std::vector<HandEyeObservation>& observations,
                             const tracking::MarkerPattern& pattern, const tracking::CameraIntrinsics& intrinsics,
                             const HandEyeSettings& settings = {});

struct HandEyePair {
  std::string name;
  cv::Mat image;  // 8-bit grey or BGR, left camera
  Eigen::Isometry3d base_from_ee = Eigen::Isometry3d::Identity();  // measured_cp (mm)
};

/// Detects the marker in every image (a fresh MarkerTracker per image: the poses are unrelated),
/// then solve_hand_eye on the pairs where it was found; the others are listed in not_found.
HandEyeResult calibrate_hand_eye(const std::vector<HandEyePair>& pairs, const tracking::TrackerOptions& tracker,
                                 const tracking::CameraIntrinsics& intrinsics, const HandEyeSettings& settings = {});

/// Rotation diversity of a pose set (what solve_hand_eye checks): largest rotation between two
/// poses and the spread of the relative rotation axes, 2 atan(sqrt(l2 / l1)) of the axes' scatter
/// matrix (= the angle between the axes for two axes; 0 when all rotations share one axis).
struct RotationSpread {
  double max_rotation_deg = 0.0;
  double axis_spread_deg = 0.0;
};
RotationSpread rotation_spread(const std::vector<Eigen::Isometry3d>& base_from_ee, double min_relative_rotation_deg);

/// Error of a calibration against the truth (simulated data).
struct HandEyeError {
  double base_from_cam_mm = 0.0, base_from_cam_deg = 0.0;
  double ee_from_marker_mm = 0.0, ee_from_marker_deg = 0.0;
};
HandEyeError error_against(const io::HandEyeCalibration& estimate, const io::HandEyeCalibration& truth);

}  // namespace mcscan::calibration
