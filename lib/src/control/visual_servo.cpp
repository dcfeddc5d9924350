#include "mcscan/control/visual_servo.h"

#include <cmath>

#include "mcscan/core/error.h"

namespace mcscan::control {

using geometry::Isometry3d;

void CompensationModel::validate() const {
  model.validate();
  if (!direction_cam.allFinite()) throw InvalidArgument("direction_cam", "must be finite");
  if (std::abs(direction_cam.norm() - 1.0) > 1e-6)
    throw InvalidArgument("direction_cam", "must be a unit vector (norm " + std::to_string(direction_cam.norm()) + ")");
}

Eigen::Vector3d CompensationModel::tissue_offset_in_cam(double t_frames) const {
  // w: rows = PCA eigenvectors (orthonormal), so w^-1 [z, 0, 0]^T = z * (first row of w)^T.
  return model.at_frame(t_frames) * direction_cam;
}

void ServoOptions::validate() const {
  if (!geometry::is_finite(ee_from_marker)) throw InvalidArgument("ee_from_marker", "must be finite");
  if (!geometry::is_finite(marker_from_transducer)) throw InvalidArgument("marker_from_transducer", "must be finite");
  if (!(gain > 0.0 && gain <= 1.0)) throw InvalidArgument("gain", "must be in (0, 1]");
  if (!(rotation_gain > 0.0 && rotation_gain <= 1.0)) throw InvalidArgument("rotation_gain", "must be in (0, 1]");
  if (!(max_step_mm > 0.0 && std::isfinite(max_step_mm))) throw InvalidArgument("max_step_mm", "must be > 0");
  if (!(max_step_rad > 0.0 && max_step_rad <= M_PI)) throw InvalidArgument("max_step_rad", "must be in (0, pi]");
  if (!(lookahead_frames >= 0.0 && lookahead_frames <= 100.0))
    throw InvalidArgument("lookahead_frames", "must be in [0, 100]");
  if (!std::isfinite(reference_frame)) throw InvalidArgument("reference_frame", "must be finite");
}

Isometry3d compensation_term(const Isometry3d& cam_from_marker, const Isometry3d& marker_from_transducer,
                             const Eigen::Vector3d& dx_cam) {
  // Eq. (4): T_M^D * T_D^S * T_S^S* * T_S*^D* * T_D*^M*.
  const Eigen::Matrix3d cam_from_transducer_rot = cam_from_marker.linear() * marker_from_transducer.linear();
  Isometry3d transducer_from_surface_rot = Isometry3d::Identity();  // surface frame: camera orientation
  transducer_from_surface_rot.linear() = cam_from_transducer_rot.transpose();
  const Isometry3d surface_from_surface_next = geometry::make_translation(dx_cam);
  const Isometry3d surface_goal_from_transducer_goal = transducer_from_surface_rot.inverse();
  const Isometry3d transducer_goal_from_marker_goal = marker_from_transducer.inverse();
  return geometry::orthonormalized(marker_from_transducer * transducer_from_surface_rot * surface_from_surface_next *
                                   surface_goal_from_transducer_goal * transducer_goal_from_marker_goal);
}

VisualServo::VisualServo(ServoOptions options, std::optional<CompensationModel> model)
    : opt_(std::move(options)), model_(std::move(model)) {
  opt_.validate();
  if (model_) model_->validate();
  if (opt_.compensation && !model_) throw InvalidArgument("model", "compensation needs a learned model");
}

void VisualServo::set_model(const motion::BreathingModel& model) {
  model.validate();
  if (!model_) throw InvalidArgument("model", "no compensation model to update");
  model_->model = model;
}

ServoOutput VisualServo::compute(const ServoInput& in) const {
  if (!geometry::is_finite(in.base_from_ee)) throw InvalidArgument("base_from_ee", "must be finite");
  if (!geometry::is_finite(in.cam_from_marker)) throw InvalidArgument("cam_from_marker", "must be finite");
  if (!geometry::is_finite(in.cam_from_marker_goal)) throw InvalidArgument("cam_from_marker_goal", "must be finite");
  if (!std::isfinite(in.t_frames)) throw InvalidArgument("t_frames", "must be finite");
  ServoOutput out;
  const bool comp = opt_.compensation && model_.has_value();

  // The planned goal carried by the tissue since the reference image (leading factor of Eq. (3)).
  out.cam_from_marker_goal_now = in.cam_from_marker_goal;
  if (comp) {
    if (in.tissue_now_cam && !in.tissue_now_cam->allFinite()) throw InvalidArgument("tissue_now_cam", "must be finite");
    const Eigen::Vector3d carried = in.tissue_now_cam ? *in.tissue_now_cam
                                                      : Eigen::Vector3d(model_->tissue_offset_in_cam(in.t_frames) -
                                                                        model_->tissue_offset_in_cam(opt_.reference_frame));
    out.cam_from_marker_goal_now = geometry::make_translation(carried) * in.cam_from_marker_goal;
  }

  // Eq. (3): scan term, then gain and step clamp (feedback part).
  const Isometry3d full = in.cam_from_marker.inverse() * out.cam_from_marker_goal_now;
  out.scan_error_mm = full.translation().norm();
  out.scan_error_rad = Eigen::AngleAxisd(full.linear()).angle();
  Isometry3d scan = Isometry3d::Identity();
  scan.translation() = opt_.gain * full.translation();
  scan.linear() = Eigen::Quaterniond::Identity().slerp(opt_.rotation_gain, Eigen::Quaterniond(full.linear())).toRotationMatrix();
  const double t_norm = scan.translation().norm();
  if (t_norm > opt_.max_step_mm) {
    scan.translation() *= opt_.max_step_mm / t_norm;
    out.step_clamped = true;
  }
  const Eigen::AngleAxisd aa(scan.linear());
  if (aa.angle() > opt_.max_step_rad) {
    scan.linear() = Eigen::AngleAxisd(opt_.max_step_rad, aa.axis()).toRotationMatrix();
    out.step_clamped = true;
  }
  out.marker_from_marker_goal_scan = scan;

  // Eq. (4): compensation term (feed-forward), dx = x_{t+h} - x_t.
  if (comp) {
    if (in.dx_cam && !in.dx_cam->allFinite()) throw InvalidArgument("dx_cam", "must be finite");
    out.dx_cam = in.dx_cam ? *in.dx_cam
                           : Eigen::Vector3d(model_->tissue_offset_in_cam(in.t_frames + opt_.lookahead_frames) -
                                             model_->tissue_offset_in_cam(in.t_frames));
    out.marker_from_marker_goal_comp =
        compensation_term(in.cam_from_marker * scan, opt_.marker_from_transducer, out.dx_cam);
  }

  // Eq. (2).
  const Isometry3d marker_goal_from_ee_goal = opt_.ee_from_marker.inverse();
  out.base_from_ee_goal = geometry::orthonormalized(in.base_from_ee * opt_.ee_from_marker * out.marker_from_marker_goal_scan *
                                                    out.marker_from_marker_goal_comp * marker_goal_from_ee_goal);
  return out;
}

}  // namespace mcscan::control
