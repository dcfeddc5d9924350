#pragma once
// The hardware back-ends (docs/live.md "Back-ends", docs/robot.md "Running on a dVRK"):
//   crtk     a dVRK PSM (or any CRTK arm) over ROS 1: measured_cp / servo_cp / hold / operating_state
//   ros      a stereo endoscope as two sensor_msgs/Image topics + camera_info
//   capture  OpenCV VideoCapture: two devices, one side-by-side device, or a GStreamer pipeline
//   replay   a recording folder (io::open_recording) or a ROS bag (rosbag::open_stereo_bag)
//            delivered at its frame rate in wall-clock time
//   igtl     B-mode IMAGE messages from PlusServer over OpenIGTLink
// Each factory throws mcscan::Error with a clear message when the back-end was not built
// (hardware_backend_built()) or cannot start. Units: metres and ROS/IGTL stamps on the wire,
// millimetres and the session clock (session_clock.h) inside.
#include <memory>
#include <string>

#include "mcscan/rosbag/bag.h"

#include "mcscan/core/error.h"
#include "mcscan/live/backends.h"

namespace mcscan::live {

/// A device or middleware failure (no ROS master, topic silent, connection refused, arm not ready).
class HardwareError : public Error {
 public:
  using Error::Error;
};

/// True when this build has the named back-end ("crtk", "ros", "capture", "replay", "igtl").
bool hardware_backend_built(const std::string& name);

struct CrtkOptions {
  std::string arm = "/PSM1";          // ROS namespace of the arm (dVRK 2.x: the arm's name)
  double watchdog_s = 0.05;           // measured_cp older than this (wall clock, arrival) -> hold + stop
  double connect_timeout_s = 5.0;     // wait this long for the master, operating_state and measured_cp
  bool dry_run = false;               // never publish servo_cp (hold is still sent)
  bool require_homed = true;          // refuse to start unless operating_state.is_homed
  double max_quaternion_error = 1e-3; // | |q| - 1 | above this in measured_cp -> stop (bad data)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};
/// Connects to the arm and waits for its first operating_state and measured_cp (throws
/// HardwareError on timeout, with the topics it waited for). Readiness (ENABLED, homed) is then
/// Robot::not_ready_reason(); a background watchdog holds the arm as soon as measured_cp goes stale.
std::unique_ptr<Robot> make_crtk_robot(const CrtkOptions& options);

struct RosCameraOptions {
  std::string left_image = "/jhu_daVinci/left/image_raw";
  std::string right_image = "/jhu_daVinci/right/image_raw";
  std::string left_info = "/jhu_daVinci/left/camera_info";
  std::string right_info = "/jhu_daVinci/right/camera_info";
  std::string calibration_file;       // OpenCV stereo calibration; "" = from the two camera_info
  double fps = 25.0;                  // nominal frame rate (the session's frame period)
  double sync_tolerance_s = 0.005;    // left/right stamps closer than this form a pair
  double timeout_s = 2.0;             // no pair for this long (and at start: connect) -> stream ends
  void validate() const;
};
std::unique_ptr<StereoSource> make_ros_stereo(const RosCameraOptions& options);

struct CaptureOptions {
  /// "0" / "/dev/video0" / a video file: one device; with `right` also set: two devices, else
  /// side-by-side (left half | right half) when side_by_side, else mono (left only).
  std::string left;
  std::string right;
  std::string gstreamer;              // a GStreamer pipeline ending in appsink (instead of left/right)
  bool side_by_side = false;
  std::string calibration_file;       // OpenCV stereo calibration (required)
  double fps = 25.0;                  // requested frame rate (CAP_PROP_FPS)
  void validate() const;
};
std::unique_ptr<StereoSource> make_capture_stereo(const CaptureOptions& options);

/// A recording folder (or any io::open_recording spec) played at its own frame rate in wall-clock
/// time (frame i is delivered at start + i / fps; a slow reader drops no frame but falls behind).
/// A ROS bag is read on `bag_topics` (the ros camera's topics, rosbag/bag.h).
std::unique_ptr<StereoSource> make_replay_stereo(const std::string& recording, const rosbag::StereoTopics& bag_topics = {});

struct IgtlOptions {
  std::string host = "localhost";
  int port = 18944;                   // PlusServer's default
  std::string device = "Image_Reference";  // IMAGE device name (PlusServer OutputChannel)
  double connect_timeout_s = 5.0;     // retry the connection this long at start
  double timeout_s = 2.0;             // no IMAGE for this long -> stream ends (stop_reason)
  void validate() const;
};
/// Parses "host:port" or "host" into options (port default 18944).
IgtlOptions parse_igtl_address(const std::string& host_port);
/// Connects (retrying until connect_timeout_s) and receives IMAGE messages on a thread. Reconnect
/// policy: none once streaming -- a dropped connection ends the stream with a stop_reason (the
/// session holds and stops: a gap in the sweep would be silently missing slices).
std::unique_ptr<UltrasoundSource> make_igtl_ultrasound(const IgtlOptions& options);

}  // namespace mcscan::live
