#pragma once
// Position-based visual servoing with respiratory motion compensation (§2.2, Eq. (2)-(4)).
//
// Eq. (2): base_from_ee_goal = base_from_ee * ee_from_marker * marker_from_marker_goal_scan
//                               * marker_from_marker_goal_comp * marker_goal_from_ee_goal,
//          marker_goal_from_ee_goal = ee_from_marker^-1.
// Eq. (3): marker_from_marker_goal_scan = marker_from_cam * cam_from_marker_goal(t), where the
//          planned goal (made on the reference image at `reference_frame`) is carried by the
//          tissue: cam_from_marker_goal(t) = Trans(x_t - x_ref) * cam_from_marker_goal_ref. This is
//          mcscan's reading of the leading T^_M^M* factor of the paper's Eq. (3). A gain and a
//          per-cycle step clamp are applied to the scan term only (feedback).
// Eq. (4): marker_from_marker_goal_comp = marker_from_transducer * transducer_from_surface_rot
//          * surface_from_surface_next * surface_goal_from_transducer_goal
//          * transducer_goal_from_marker_goal, with surface_from_surface_next = Trans(dx),
//          dx = x_{t+h} - x_t, x_t = w^-1 [z(t), 0, 0]^T = z(t) * direction_cam (w orthonormal, its
//          first row the principal direction), and transducer_from_surface_rot the pure rotation
//          from the transducer to a frame with the camera's orientation. The rotation is taken at
//          the frame the term is applied in (the marker after the scan step), so dx is exactly a
//          camera-frame translation of the marker (feed-forward).
#include <Eigen/Core>
#include <optional>
#include <string>

#include "mcscan/geometry/transforms.h"
#include "mcscan/motion/breathing_model.h"

namespace mcscan::control {

/// The learned motion (§2.1): Eq. (1) model and PCA principal direction in the camera frame.
/// z(t) is direction_cam . (P_t - P_0), P_0 the reference frame (motion::PcaResult::projection_mm).
struct CompensationModel {
  motion::BreathingModel model;
  Eigen::Vector3d direction_cam = Eigen::Vector3d::UnitY();  // unit (mm per mm of z)

  /// Throws InvalidArgument naming the field (model fields, direction_cam).
  void validate() const;
  /// x_t = w^-1 [z(t), 0, 0]^T (mm, camera frame): the tissue position relative to the reference.
  Eigen::Vector3d tissue_offset_in_cam(double t_frames) const;
  /// The tissue's displacement from its exhale position (Eq. (1) at z0, the cosine term zero; mm,
  /// camera frame): the reference a CT registered at exhale shares, whenever the session started.
  Eigen::Vector3d offset_from_exhale_in_cam(double t_frames) const {
    return (model.at_frame(t_frames) - model.z0_mm) * direction_cam;
  }
};

struct ServoOptions {
  geometry::Isometry3d ee_from_marker = geometry::Isometry3d::Identity();          // mm, measured
  geometry::Isometry3d marker_from_transducer = geometry::Isometry3d::Identity();  // mm, measured
  double gain = 0.6;               // fraction of the scan translation error corrected per cycle, (0, 1]
  double rotation_gain = 0.6;      // same for the rotation error, (0, 1] (lower it to damp the
                                   // orientation noise of a small marker)
  double max_step_mm = 3.0;        // scan-term translation clamp per cycle (mm)
  double max_step_rad = 0.05;      // scan-term rotation clamp per cycle (rad)
  double lookahead_frames = 1.0;   // Eq. (4) horizon h: dx = x_{t+h} - x_t (paper: one frame;
                                   // add the camera + robot latency in frames)
  bool compensation = true;        // false: --no-compensation (no Eq. (4), goal not carried)
  double reference_frame = 0.0;    // frame time of the reference image the plan was made on

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// One control cycle's inputs. t_frames: time of the stereo frame the marker was detected in, on
/// the breathing model's clock (frames).
struct ServoInput {
  geometry::Isometry3d base_from_ee = geometry::Isometry3d::Identity();          // robot, measured
  geometry::Isometry3d cam_from_marker = geometry::Isometry3d::Identity();       // tracking
  geometry::Isometry3d cam_from_marker_goal = geometry::Isometry3d::Identity();  // plan (reference)
  double t_frames = 0.0;
  // Beyond the paper (issue 13, a person's breathing): the tissue's displacement from the
  // reference image now (mm, camera frame), e.g. measured on the online-update region, carries the
  // goal instead of the model's x_t - x_ref; dx_cam replaces Eq. (4)'s model dx. Unset: the model.
  std::optional<Eigen::Vector3d> tissue_now_cam, dx_cam;
};

struct ServoOutput {
  geometry::Isometry3d base_from_ee_goal = geometry::Isometry3d::Identity();             // Eq. (2)
  geometry::Isometry3d marker_from_marker_goal_scan = geometry::Isometry3d::Identity();  // Eq. (3), after gain/clamp
  geometry::Isometry3d marker_from_marker_goal_comp = geometry::Isometry3d::Identity();  // Eq. (4)
  geometry::Isometry3d cam_from_marker_goal_now = geometry::Isometry3d::Identity();      // goal carried by the tissue
  Eigen::Vector3d dx_cam = Eigen::Vector3d::Zero();  // Eq. (4) dx (mm, camera frame)
  double scan_error_mm = 0.0;    // |translation| of the full scan term (before gain/clamp)
  double scan_error_rad = 0.0;   // its rotation angle
  bool step_clamped = false;     // the scan term hit max_step_mm / max_step_rad
};

/// Eq. (4) on its own: the marker motion that follows a camera-frame surface displacement dx_cam
/// for a marker currently at `cam_from_marker` (orientation only matters).
geometry::Isometry3d compensation_term(const geometry::Isometry3d& cam_from_marker,
                                       const geometry::Isometry3d& marker_from_transducer,
                                       const Eigen::Vector3d& dx_cam);

class VisualServo {
 public:
  /// Validates the options; `model` is required when options.compensation is true
  /// (InvalidArgument("model")).
  VisualServo(ServoOptions options, std::optional<CompensationModel> model);

  /// One cycle. Throws InvalidArgument naming the input when a pose or time is not finite (the
  /// SafetyFilter downstream also guards the command).
  ServoOutput compute(const ServoInput& in) const;

  /// Replaces the breathing model (online phase update during the scan).
  void set_model(const motion::BreathingModel& model);
  const std::optional<CompensationModel>& model() const { return model_; }
  const ServoOptions& options() const { return opt_; }

 private:
  ServoOptions opt_;
  std::optional<CompensationModel> model_;
};

}  // namespace mcscan::control
