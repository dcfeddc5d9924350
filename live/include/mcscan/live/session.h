#pragma once
// The live scanning session (the paper's flowchart, Fig. 1c), on any back-ends:
//   1 learn   the breathing motion from stereo video with the probe out of view (§2.1),
//   2 plan    the zig-zag over the target region on the reference image (§2.2),
//   3 approach the first waypoint, stabilise there for two breathing cycles (the NCC experiment,
//            §3), then scan the path with motion compensation (Eq. (2)-(4)) and the online phase
//            update,
//   4 record  ultrasound frames with their poses (PLUS sequence, written incrementally),
//   5 segment, mesh and compare the tumour with the ground truth (§2.3).
// A session folder holds everything (docs/formats.md, "Session folder").
#include <Eigen/Geometry>
#include <atomic>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "mcscan/control/safety.h"
#include "mcscan/control/visual_servo.h"
#include "mcscan/sim/scene.h"

namespace mcscan::live {

struct SessionConfig {
  std::string robot = "sim";       // back-end names (robot_backends() etc.)
  std::string camera = "sim";
  std::string ultrasound = "sim";
  sim::SceneOptions scene;         // the simulated world (sim back-ends)
  bool compensation = true;        // false: --no-compensation
  std::string out_dir;

  double learn_s = 12.0;           // stereo video for learning the motion (>= 2 cycles of the slowest profile)
  double stabilise_cycles = 2.0;   // hold at the first waypoint this many breathing cycles (NCC)
  double scan_speed_mm_s = 4.0;    // speed along the planned path (mm/s)
  double approach_s = 2.0;         // kinematic approach to the hover pose above the first waypoint
  double settle_s = 1.0;           // visual servoing down onto the first waypoint before recording
  double hover_mm = 3.0;           // hover height above the first waypoint before contact (mm)
  int roi_margin_px = 40;          // automatic target region: the surface above the tumour grown by this along the scan (px)
  std::optional<cv::Rect> roi;     // target region on the reference image (px); default: automatic
  std::optional<cv::Rect> update_roi;  // tissue region for the online phase update; default: automatic
  double line_spacing_mm = 0.0;    // 0: half the transducer width (§2.2)
  double max_scan_length_mm = 40;  // cap on the path length (mm)
  double max_elevation_tilt_deg = 5.0;  // transducer tilt about its array axis from the line's mean normal (deg; 90 = follow the normal)
  double hand_eye_error_mm = 0.5;  // error of the base_from_cam known to the controller (mm)
  double hand_eye_error_deg = 0.3; // and its rotation error (deg)
  double lookahead_frames = 1.5;   // Eq. (4) horizon (camera + robot latency, frames)
  bool online_update = true;       // §2.1 online phase update during the scan
  control::SafetyOptions safety;   // workspace, speed limits, marker loss, watchdog
  std::string probe_file;          // probe YAML (default datasets/probes/linear_intraop.yaml)
  std::string marker_file;         // marker YAML (default datasets/markers/probe_dots.yaml)
  std::string psm_file;            // dVRK PSM.json (default ../shared/data/dvrk/PSM.json)
  std::string tool_file;           // tool json (default LARGE_NEEDLE_DRIVER_400006.json)
  bool save_stereo_video = true;   // stereo video of the learning phase
  /// Tumour segmentation of the scan: "expert" (simulator only) stands in for the paper's manual
  /// segmentation: the tumour's true cross-section in each frame, traced to the pixel; "auto" is
  /// the automatic baseline (reconstruction::AutoSegmenter) seeded at the tumour centre.
  std::string segmentation = "expert";

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Reads a session YAML (keys as the fields above, scene keys under `scene:`) over `base`.
/// Throws FileError naming the file and key.
SessionConfig read_session_config(const std::string& path, SessionConfig base = {});

struct SessionMetrics {
  bool completed = false;          // every phase ran
  std::string stopped_reason;      // "" or why the session stopped early (SIGINT, safety, failure)
  bool compensation = true;
  int profile = 0;
  std::string scene;
  std::string axis;
  // learn
  double tau_frames = 0, b_mm = 0, tau_gt_frames = 0, b_gt_mm = 0;
  // stabilisation (NCC vs the exhale frame, paper §3)
  double ncc_mean = 0, ncc_min = 0, ncc_p05 = 0;
  std::size_t ncc_frames = 0;
  // scan and reconstruction
  std::size_t us_frames = 0, segmented_frames = 0;
  double location_error_mm = -1, diameter_error_mm = -1, diameter_mm = 0, ct_diameter_mm = 0;
  double hausdorff_mm = -1, dice = -1;
  bool mesh_closed = false;
  std::string mesh_method;           // which mesh the fields above describe: "loft" (the paper) or "wrap" (its fallback)
  int mesh_line = -1;                // the zig-zag line whose slices were meshed (the one crossing the most tumour)
  /// Both methods side by side (Table 2), -1 where that method failed.
  double loft_location_error_mm = -1, loft_diameter_error_mm = -1, wrap_location_error_mm = -1, wrap_diameter_error_mm = -1;
  double tracking_error_mm_rms = 0;  // true transducer vs goal carried by the tissue, during the scan
  std::size_t marker_lost_frames = 0, safety_holds = 0, safety_clamps = 0;
  double phase_update_rad = 0;       // total phase correction of the online update
  // timing
  double latency_p50_ms = 0, latency_p99_ms = 0, latency_max_ms = 0;
  double realtime_factor = 0;        // simulated seconds per wall second
  double wall_s = 0;
  std::string session_dir;
};

/// Set by a signal handler (SIGINT) to stop a running session cleanly.
extern std::atomic<bool> g_stop_requested;

class SimWorld;
class StereoSource;
class Robot;
class UltrasoundSource;

/// Runs the session; files are flushed as it goes (a killed session leaves a readable folder).
/// Expected failures (no convergence, marker never found) end the session early with
/// completed = false and the reason; metrics.json is written in every case.
SessionMetrics run_session(const SessionConfig& config);
/// The same on given back-ends (e.g. wrapped to inject faults in tests); `world` provides the
/// scene's ground truth and the probe mounting.
SessionMetrics run_session(const SessionConfig& config, SimWorld& world, StereoSource& camera, Robot& robot,
                           UltrasoundSource& ultrasound);
/// The simulated world a config describes (probe, marker and dVRK files resolved).
std::unique_ptr<SimWorld> make_sim_world(const SessionConfig& config);

std::string to_json(const SessionMetrics& m);

}  // namespace mcscan::live
