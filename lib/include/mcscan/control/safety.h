#pragma once
// Safety in the loop (issue 6, item 7): every command passes a SafetyFilter that
//  - rejects NaN / infinite goals (holds position: they never reach the robot),
//  - holds when the marker has been lost for more than `max_lost_frames` consecutive frames,
//  - holds when the newest measurement is older than `watchdog_s` (as the dVRK's 30 ms watchdog),
//  - clamps the end-effector position to a workspace box (base frame),
//  - clamps the linear / angular speed of the command relative to the previous command.
// "Hold" means the command is the last command sent (the robot's setpoint) or, before any command,
// the measured pose; `send` is false only when no finite pose is available at all.
#include <Eigen/Geometry>
#include <optional>
#include <string>

#include "mcscan/geometry/transforms.h"

namespace mcscan::control {

struct SafetyOptions {
  Eigen::Vector3d workspace_min_mm = Eigen::Vector3d(-100, -100, -250);  // ee position box, base frame
  Eigen::Vector3d workspace_max_mm = Eigen::Vector3d(100, 100, -20);
  double max_linear_speed_mm_s = 40.0;    // command speed limit (mm/s)
  double max_angular_speed_rad_s = 0.8;   // command angular speed limit (rad/s)
  int max_lost_frames = 5;                // hold after more consecutive marker losses than this
  double watchdog_s = 0.030;              // hold when measurement age exceeds this (s)
  double max_step_interval_s = 0.1;       // speed limits use min(dt, this) (a stalled loop cannot
                                          // release a large jump)
  double first_step_interval_s = 0.04;    // dt assumed for the first command (one 25 Hz frame)

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

enum class SafetyAction { Pass, Clamped, Hold };
std::string to_string(SafetyAction a);

struct SafetyInput {
  geometry::Isometry3d base_from_ee_goal = geometry::Isometry3d::Identity();  // candidate command
  geometry::Isometry3d base_from_ee = geometry::Isometry3d::Identity();       // measured pose
  double now_s = 0.0;                 // current time (s)
  double measurement_time_s = 0.0;    // time of the oldest input the goal was computed from (s)
  bool marker_found = true;           // tracking result of this frame
};

struct SafetyDecision {
  SafetyAction action = SafetyAction::Hold;
  bool send = false;                  // false: send nothing (no finite pose known)
  geometry::Isometry3d command = geometry::Isometry3d::Identity();  // what to send (finite)
  bool non_finite = false;            // goal had NaN / inf
  bool marker_lost = false;           // lost frames > max_lost_frames
  bool stale = false;                 // measurement older than watchdog_s
  bool workspace_clamped = false;
  bool linear_speed_clamped = false;
  bool angular_speed_clamped = false;
  std::string message;                // reasons, comma separated ("ok" when passed)
};

class SafetyFilter {
 public:
  explicit SafetyFilter(SafetyOptions options);
  /// Applies every rule; remembers the command sent for the next call.
  SafetyDecision filter(const SafetyInput& in);
  /// Forgets the previous command and the lost-frame count.
  void reset();
  int lost_frames() const { return lost_frames_; }
  const SafetyOptions& options() const { return opt_; }

 private:
  SafetyOptions opt_;
  int lost_frames_ = 0;
  std::optional<geometry::Isometry3d> last_command_;
  double last_time_s_ = 0.0;
};

}  // namespace mcscan::control
