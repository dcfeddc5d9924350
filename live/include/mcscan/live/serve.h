#pragma once
// `mcscan serve sim-dvrk`: the simulated world (SimWorld) run in wall-clock time and served the way
// the real devices serve it (docs/live.md "Served simulator"):
//   the PSM as CRTK topics under /PSM1 (measured_cp, setpoint_cp at measured_rate_hz;
//     operating_state; subscribes servo_cp, hold, state_command),
//   the endoscope as two sensor_msgs/Image topics + camera_info at the scene's frame rate,
//   the B-mode images over OpenIGTLink as PlusServer (IMAGE, device Image_Reference, timestamps).
// Faults on request: scheduled (options), as lines on stdin, or on the ROS topic /sim_dvrk/fault
// (std_msgs/String): "drop-measured-cp [s]", "disable-arm", "close-igtl [s]", "stall-camera [s]",
// "clear" (s: how long; default until cleared).
#include <atomic>
#include <string>
#include <vector>

#include "mcscan/sim/scene.h"

namespace mcscan::live {

struct Fault {
  std::string kind;        // drop-measured-cp, disable-arm, close-igtl, stall-camera
  double at_s = 0.0;       // seconds after the start (scheduled faults)
  double for_s = 0.0;      // 0: until "clear"
};
/// "kind", "kind@at" or "kind@at+for" (seconds); throws InvalidArgument naming the fault.
Fault parse_fault(const std::string& spec);

struct SimDvrkServeOptions {
  sim::SceneOptions scene;
  std::string probe_file, marker_file, psm_file, tool_file;  // "" = the datasets/ defaults
  std::string arm = "/PSM1";
  std::string camera_ns = "/jhu_daVinci";     // <ns>/{left,right}/{image_raw,camera_info}
  int igtl_port = 18944;
  std::string igtl_device = "Image_Reference";
  double measured_rate_hz = 200.0;            // measured_cp / setpoint_cp / robot step rate
  double ultrasound_fps = 25.0;
  bool start_disabled = false;                // operating_state DISABLED, not homed (until enable + home)
  bool serve_ros = true, serve_igtl = true;   // either part alone
  double duration_s = 0.0;                    // 0: until stop
  std::vector<Fault> faults;                  // scheduled
  bool faults_from_stdin = true;
  /// When set: the files a session on the served world needs, as a real set-up has them, written
  /// here at start: calibration.yaml (stereo, OpenCV keys) and hand_eye.yaml (base_from_cam and
  /// ee_from_marker, exact). The probe and marker files are the datasets/ defaults.
  std::string inputs_dir;
  void validate() const;
};

/// Serves until `stop` (e.g. SIGINT) or duration_s. Prints "sim-dvrk: ready" on stdout once every
/// topic and the IGTL port are up, and one line per event ("hold received", "fault ..."); throws
/// HardwareError when a part cannot start (no ROS master, port in use, part not built).
void serve_sim_dvrk(const SimDvrkServeOptions& options, std::atomic<bool>& stop);

}  // namespace mcscan::live
