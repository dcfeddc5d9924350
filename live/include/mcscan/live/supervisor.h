#pragma once
// The session's supervisor, the same for every back-end: signals, wall-clock watchdogs on the
// robot measurement and the camera, marker loss and servo error limits, back-end faults. Each
// check returns "" to go on or the reason to hold and stop.
#include <string>

#include "mcscan/live/backends.h"
#include "mcscan/live/session.h"

namespace mcscan::live {

/// "" or "interrupted (SIGINT)" / "(SIGTERM)" / "(SIGHUP)" once a stop signal arrived.
std::string stop_requested_reason();

/// Grabs a frame; the reason when the stream ended or the frame took longer than `timeout_s`
/// of wall-clock time to arrive.
std::string grab_with_timeout(StereoSource& camera, StereoFrame& frame, bool need_right, double timeout_s);

class Supervisor {
 public:
  explicit Supervisor(const SupervisorOptions& options) : opt_(options) {}
  /// The robot measurement used for a frame taken at `frame_t_s`: valid, finite, fresh on the
  /// wall clock, and near the frame in time.
  std::string check_robot(const RobotState& state, double frame_t_s) const;
  /// Marker loss: stops once the marker has been lost for longer than marker_lost_stop_s.
  std::string check_marker(bool found, double t_s);
  /// Tracked marker vs its goal during the scan.
  std::string check_servo_error(double error_mm) const;
  /// Connection faults the back-ends report.
  static std::string check_faults(Robot& robot, UltrasoundSource& ultrasound);

 private:
  SupervisorOptions opt_;
  double lost_since_s_ = -1.0;
};

}  // namespace mcscan::live
