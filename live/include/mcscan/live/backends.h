#pragma once
// The live runner's back-end interfaces. The session loop (session.h) only sees these, so real
// hardware (a dVRK over CRTK, a video capture card, an ultrasound machine over OpenIGTLink) plugs
// in beside the simulated back-ends without touching the loop.
#include <Eigen/Geometry>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/io/calibration.h"

namespace mcscan::live {

struct StereoFrame {
  std::size_t index = 0;
  double t_s = 0.0;   // acquisition time (session clock)
  double arrival_s = -1.0;  // when the source held the whole frame (session clock); -1 if unknown
  cv::Mat left;       // 8-bit BGR or grey
  cv::Mat right;      // empty when not requested
};

/// A stereo camera (the endoscope).
class StereoSource {
 public:
  virtual ~StereoSource() = default;
  virtual const io::StereoCalibration& calibration() const = 0;
  virtual double fps() const = 0;
  /// Blocks until the next frame. `need_right` = false lets a source skip the right image (only
  /// the left one is used while scanning). Returns false when the stream has ended.
  virtual bool grab(StereoFrame& frame, bool need_right) = 0;
  /// A hint for the next frames: the consumer reads only `raw` of the right image (empty: all
  /// of it). A source may leave the rest black (the simulator renders only there); a camera
  /// delivers whole images and ignores it.
  virtual void set_right_region(const cv::Rect& raw) { (void)raw; }
  /// A hint for the next frames: the consumer reads only `rects` of the left image (nullopt:
  /// all of it; empty: none). A source may leave the rest black until complete_left() (the
  /// simulator still traces it, so the pixels it gives are those of a whole render); a camera
  /// delivers whole images.
  virtual void set_left_read_hint(const std::optional<std::vector<cv::Rect>>& rects) { (void)rects; }
  /// Whether the last frame's left image holds every pixel of `rect` (a camera's always does).
  virtual bool left_has(const cv::Rect& rect) const { (void)rect; return true; }
  /// Fills in the pixels of the last frame's left image the hint left out (before the next grab).
  virtual void complete_left(StereoFrame& frame) { (void)frame; }
  /// True when frames arrive on the wall clock (a camera, a replay, the served simulator): the
  /// supervisor's camera timeout applies. A free-running simulator renders as fast as it can.
  virtual bool real_time() const { return true; }
  /// When the newest complete frame arrived (session clock), for a source that receives frames
  /// on its own threads (may be called from another thread); -1 when it does not know.
  virtual double last_arrival_s() const { return -1.0; }
  /// Why the stream ended or failed (lost connection, stalled topic); "" while it runs.
  virtual std::string stop_reason() const { return ""; }
  /// The longest gap after the last frame a blocking source waits before it reports a stall
  /// (wall clock, s). The supervisor sets it per phase; sources that do not wait ignore it.
  virtual void set_stall_timeout(double timeout_s) { (void)timeout_s; }
};

/// Wall-clock seconds (steady clock): what every watchdog and timeout compares.
double wall_now_s();

struct RobotState {
  Eigen::Isometry3d base_from_ee = Eigen::Isometry3d::Identity();  // measured_cp (mm)
  double t_s = 0.0;  // time of the measurement (session clock)
  bool valid = false;
  double received_wall_s = 0.0;  // wall_now_s() when the measurement arrived (watchdog)
};

/// A Cartesian-controlled arm (CRTK names: measured_cp, servo_cp, hold).
class Robot {
 public:
  virtual ~Robot() = default;
  virtual std::string name() const = 0;
  virtual RobotState measured_cp() = 0;
  /// The measurement nearest in time to `t_s` (session clock); back-ends that keep a history
  /// override it, the default is the newest one.
  virtual RobotState measured_cp_near(double t_s) {
    (void)t_s;
    return measured_cp();
  }
  /// "" when the arm may be driven, else why not (e.g. "not ENABLED", "not homed"): checked
  /// before the first servo_cp.
  virtual std::string not_ready_reason() const { return ""; }
  /// "" while the arm is usable, else why it stopped (stale or non-finite measured_cp, arm
  /// disabled, lost connection); the back-end has then already sent a hold. Checked every cycle.
  virtual std::string stop_reason() const { return ""; }
  /// Sends a goal (already checked by the safety filter: finite, in the workspace, speed-limited).
  virtual void servo_cp(const Eigen::Isometry3d& base_from_ee_goal) = 0;
  /// Stops at the current position.
  virtual void hold() = 0;
};

struct UltrasoundFrame {
  std::size_t index = 0;
  double t_s = 0.0;
  cv::Mat image;  // CV_8UC1 B-mode
};

/// An ultrasound machine streaming B-mode frames.
class UltrasoundSource {
 public:
  virtual ~UltrasoundSource() = default;
  virtual bool grab(UltrasoundFrame& frame) = 0;
  /// The frame acquired nearest to `t_s` (session clock), older ones dropped: pairs a B-mode image
  /// with the camera frame (and robot pose) of the same instant. Streams that queue frames
  /// override it; the default is the next frame.
  virtual bool grab_near(double t_s, UltrasoundFrame& frame) {
    (void)t_s;
    return grab(frame);
  }
  /// Why the stream ended or failed (e.g. connection closed by the server); "" while it runs.
  virtual std::string stop_reason() const { return ""; }
};

/// Names of the back-ends this build provides (`sim` always; hardware back-ends when built).
std::vector<std::string> robot_backends();
std::vector<std::string> camera_backends();
std::vector<std::string> ultrasound_backends();

}  // namespace mcscan::live
