#include "mcscan/control/safety.h"

#include <cmath>

#include "mcscan/core/error.h"

namespace mcscan::control {

using geometry::Isometry3d;

std::string to_string(SafetyAction a) {
  switch (a) {
    case SafetyAction::Pass: return "pass";
    case SafetyAction::Clamped: return "clamped";
    case SafetyAction::Hold: return "hold";
  }
  return "?";
}

void SafetyOptions::validate() const {
  if (!workspace_min_mm.allFinite()) throw InvalidArgument("workspace_min_mm", "must be finite");
  if (!workspace_max_mm.allFinite()) throw InvalidArgument("workspace_max_mm", "must be finite");
  if ((workspace_max_mm.array() <= workspace_min_mm.array()).any())
    throw InvalidArgument("workspace_max_mm", "must exceed workspace_min_mm on every axis");
  if (!(max_linear_speed_mm_s > 0 && std::isfinite(max_linear_speed_mm_s)))
    throw InvalidArgument("max_linear_speed_mm_s", "must be > 0");
  if (!(max_angular_speed_rad_s > 0 && std::isfinite(max_angular_speed_rad_s)))
    throw InvalidArgument("max_angular_speed_rad_s", "must be > 0");
  if (max_lost_frames < 0) throw InvalidArgument("max_lost_frames", "must be >= 0");
  if (!(watchdog_s > 0 && std::isfinite(watchdog_s))) throw InvalidArgument("watchdog_s", "must be > 0");
  if (!(max_step_interval_s > 0 && std::isfinite(max_step_interval_s)))
    throw InvalidArgument("max_step_interval_s", "must be > 0");
  if (!(first_step_interval_s > 0 && first_step_interval_s <= max_step_interval_s))
    throw InvalidArgument("first_step_interval_s", "must be in (0, max_step_interval_s]");
}

SafetyFilter::SafetyFilter(SafetyOptions options) : opt_(std::move(options)) { opt_.validate(); }

void SafetyFilter::reset() {
  lost_frames_ = 0;
  last_command_.reset();
  last_time_s_ = 0.0;
}

SafetyDecision SafetyFilter::filter(const SafetyInput& in) {
  SafetyDecision d;
  std::string reasons;
  auto add = [&](const std::string& r) { reasons += (reasons.empty() ? "" : ", ") + r; };

  lost_frames_ = in.marker_found ? 0 : lost_frames_ + 1;
  const bool time_ok = std::isfinite(in.now_s) && std::isfinite(in.measurement_time_s);
  d.non_finite = !geometry::is_finite(in.base_from_ee_goal) || !time_ok;
  d.marker_lost = lost_frames_ > opt_.max_lost_frames;
  d.stale = time_ok && (in.now_s - in.measurement_time_s > opt_.watchdog_s);
  if (d.non_finite) add("non-finite goal or time rejected");
  if (d.marker_lost) add("marker lost for " + std::to_string(lost_frames_) + " frames");
  if (d.stale) add("stale measurement (" + std::to_string(1000.0 * (in.now_s - in.measurement_time_s)) + " ms old)");

  if (d.non_finite || d.marker_lost || d.stale) {
    d.action = SafetyAction::Hold;
    if (last_command_) {
      d.command = *last_command_;
      d.send = true;
    } else if (geometry::is_finite(in.base_from_ee)) {
      d.command = in.base_from_ee;
      d.send = true;
      last_command_ = d.command;
    } else {
      d.send = false;  // nothing finite to hold: send nothing
      add("no finite pose to hold");
    }
    if (time_ok) last_time_s_ = in.now_s;
    d.message = "hold: " + reasons;
    return d;
  }

  Isometry3d cmd = in.base_from_ee_goal;
  // Workspace box (ee position, base frame).
  const Eigen::Vector3d p = cmd.translation();
  const Eigen::Vector3d pc = p.cwiseMax(opt_.workspace_min_mm).cwiseMin(opt_.workspace_max_mm);
  if ((pc - p).norm() > 0.0) {
    d.workspace_clamped = true;
    cmd.translation() = pc;
    add("workspace clamp");
  }
  // Speed limits relative to the previous command (or the measured pose at start).
  std::optional<Isometry3d> ref = last_command_;
  double dt = opt_.first_step_interval_s;
  if (ref) dt = std::min(std::max(in.now_s - last_time_s_, 0.0), opt_.max_step_interval_s);
  else if (geometry::is_finite(in.base_from_ee)) ref = in.base_from_ee;
  if (ref) {
    const double max_lin = opt_.max_linear_speed_mm_s * dt;
    const double max_ang = opt_.max_angular_speed_rad_s * dt;
    const Eigen::Vector3d step = cmd.translation() - ref->translation();
    if (step.norm() > max_lin) {
      cmd.translation() = ref->translation() + step * (max_lin / step.norm());
      d.linear_speed_clamped = true;
      add("linear speed clamp");
    }
    const Eigen::AngleAxisd aa(cmd.linear() * ref->linear().transpose());
    if (aa.angle() > max_ang) {
      cmd.linear() = Eigen::AngleAxisd(max_ang, aa.axis()).toRotationMatrix() * ref->linear();
      d.angular_speed_clamped = true;
      add("angular speed clamp");
    }
    // A speed-clamped position may leave the box only if the reference did; re-clamp.
    cmd.translation() = cmd.translation().cwiseMax(opt_.workspace_min_mm).cwiseMin(opt_.workspace_max_mm);
  }
  d.command = geometry::orthonormalized(cmd);
  d.send = true;
  d.action = (d.workspace_clamped || d.linear_speed_clamped || d.angular_speed_clamped) ? SafetyAction::Clamped
                                                                                         : SafetyAction::Pass;
  d.message = d.action == SafetyAction::Pass ? "ok" : "clamped: " + reasons;
  last_command_ = d.command;
  last_time_s_ = in.now_s;
  return d;
}

}  // namespace mcscan::control
