#pragma once
// The live scanning session (the paper's flowchart, Fig. 1c), on any back-ends:
//   1 learn   the breathing motion from stereo video with the probe out of view (§2.1),
//   2 plan    the zig-zag over the target region on the reference image (§2.2),
//   3 approach the first waypoint, stabilise there for two breathing cycles (the NCC experiment,
//            §3), then scan the path with motion compensation (Eq. (2)-(4)) and the online phase
//            update,
//   4 record  ultrasound frames with their poses (PLUS sequence, written incrementally),
//   5 segment, mesh and compare the tumour with the ground truth (§2.3).
// A session folder holds everything (docs/formats.md, "Session folder"). The session sees only the
// back-end interfaces (backends.h) and the files a real user has (session_inputs.h); ground truth
// reaches it only through the optional GroundTruth observer (ground_truth.h), for metrics.
#include <Eigen/Geometry>
#include <atomic>
#include <cmath>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "mcscan/control/safety.h"
#include "mcscan/control/visual_servo.h"
#include "mcscan/live/session_inputs.h"
#include "mcscan/sim/scene.h"

namespace mcscan::live {

/// The session's supervisor (the same for every back-end): limits on the wall clock.
struct SupervisorOptions {
  double robot_watchdog_s = 0.05;   // hold and stop when the newest robot measurement is older (wall clock, s)
  double camera_timeout_s = 0.5;    // hold and stop when no camera frame arrives for this long (wall clock, s)
  double camera_hold_s = 0.08;      // hardware arm: hold (and resume when frames return) after this long without a frame (wall clock, s)
  double marker_lost_stop_s = 1.0;  // hold and stop after the marker has been lost this long (session clock, s)
  double max_servo_error_mm = 15.0; // stop when the tracked marker is this far from its goal during the scan (mm)
  double max_measurement_skew_s = 0.1;  // a robot measurement farther in time from the frame is refused (s)
  /// Throws InvalidArgument naming the field and its allowed range.
  void validate() const;
};

/// The hardware back-ends' settings (docs/robot.md "Running on a dVRK"; YAML under `hardware:`).
struct HardwareConfig {
  std::string arm = "/PSM1";                 // crtk: ROS namespace of the arm
  bool dry_run = false;                      // crtk: learn, plan and track, but publish nothing on servo_cp
  std::string left_image = "/jhu_daVinci/left/image_raw", right_image = "/jhu_daVinci/right/image_raw";  // ros camera
  std::string left_info = "/jhu_daVinci/left/camera_info", right_info = "/jhu_daVinci/right/camera_info";
  std::string capture_left, capture_right, capture_gstreamer;  // capture camera: devices or a pipeline
  bool capture_side_by_side = false;
  std::string replay;                        // replay camera: a recording folder
  std::string igtl = "localhost:18944";      // igtl: PlusServer host:port
  std::string igtl_device = "Image_Reference";
};

struct SessionConfig {
  std::string robot = "sim";       // back-end names (robot_backends() etc.)
  std::string camera = "sim";
  std::string ultrasound = "sim";
  bool compensation = true;        // false: --no-compensation
  std::string out_dir;
  bool overwrite = false;          // an existing non-empty out_dir is refused unless set (then it is cleared)

  double learn_s = 12.0;           // stereo video for learning the motion, at least (>= 2 cycles of the slowest profile)
  // ... then learning goes on until the data shows learn_cycles breathing cycles (detected by
  // mid-level crossings, as fit-motion's gate; a real breath is 4-7 s), at most learn_max_s.
  double learn_cycles = 2.0;       // 0: exactly learn_s
  double learn_max_s = 60.0;
  double stabilise_cycles = 2.0;   // hold at the first waypoint this many breathing cycles (NCC)
  double scan_speed_mm_s = 4.0;    // speed along the planned path (mm/s)
  double approach_s = 2.0;         // kinematic approach to the hover pose above the first waypoint
  double settle_s = 1.0;           // visual servoing down onto the first waypoint before recording
  double hover_mm = 3.0;           // hover height above the first waypoint before contact (mm)
  std::optional<cv::Rect> update_roi;  // tissue region for the online phase update; default: automatic
  double line_spacing_mm = 0.0;    // 0: half the transducer width (§2.2)
  double max_scan_length_mm = 40;  // cap on the path length (mm)
  double max_elevation_tilt_deg = 5.0;  // transducer tilt about its array axis from the line's mean normal (deg; 90 = follow the normal)
  double lookahead_frames = 1.5;   // Eq. (4) horizon (camera + robot latency, frames)
  bool online_update = true;       // §2.1 online phase update during the scan
  // "phase": the paper's (phi only); "adaptive": phi, exhale offset z0, amplitude b and period
  // tau (+-25 %) from the last 2 cycles, for a person's drifting, varying breathing (issue 13).
  std::string online_update_mode = "phase";
  // What carries the goal with the tissue during the scan (issue 13): "measured" (default): the
  // online-update region's displacement along the learned direction, measured on this frame, the
  // model bridging only the lookahead (and carrying the goal where the region is not measured);
  // "model" (the paper's: Eq. (1) x_t - x_ref); "truth": the simulator's true tissue trajectory
  // (and Eq. (4) dx from it), the ideal bound.
  std::string tissue_feedback = "measured";
  int tissue_feedback_frames = 3;  // "measured": the model residual is a line through the last this many frames (1: a constant)
  double tissue_feedback_gate_mm = 0.3;  // "measured": a frame whose residual is farther than this from the line is rejected
  control::SafetyOptions safety;   // workspace, speed limits, marker loss, measurement age
  SupervisorOptions supervisor;    // wall-clock watchdogs and stop rules (safety: keys too)
  double servo_rate_hz = 0.0;      // servo_cp goals interpolated between camera frames at this rate (0: one per frame)
  HardwareConfig hardware;         // the hardware back-ends (robot/camera/ultrasound not "sim")
  /// The files a real user has (calibrations, probe, marker, target, CT). With the simulator
  /// back-ends they are written by the simulator into <out>/inputs/ and read back from there.
  SessionInputFiles inputs;
  /// What a session keeps beyond its results (`keep:` / `--keep`, docs/live.md "Disk use"): the
  /// learning phase's stereo video (learn/, lossless, ~400 MB), the stabilisation sweep (its NCC
  /// is in metrics.json either way) and the debug pictures (first_view.png, marker_lost.png).
  bool save_stereo_video = false;  // keep: learn-video
  bool keep_stabilise = false;     // keep: stabilise
  bool keep_pictures = false;      // keep: pictures
  /// Tumour segmentation of the scan: "expert" (needs a ground-truth observer: the simulator)
  /// stands in for the paper's manual segmentation; "auto" is segment_sweep seeded at the tumour
  /// seed (inputs.tumour_seed_cam, else the CT mesh's centroid).
  std::string segmentation = "expert";

  // The simulated world (sim back-ends only).
  sim::SceneOptions scene;
  std::string sim_clock = "free";  // "free": as fast as it can (evaluation); "wall": real time
  int roi_margin_px = 40;          // the simulator's target region: the surface above the tumour grown by this along the scan (px)
  double hand_eye_error_mm = 0.5;  // error of the hand-eye calibration the simulator writes (mm)
  double hand_eye_error_deg = 0.3; // and its rotation error (deg)
  std::string psm_file;            // dVRK PSM.json (default datasets/dvrk/PSM.json)
  std::string tool_file;           // tool json (default datasets/dvrk/LARGE_NEEDLE_DRIVER_400006.json)

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Sets the keep_* flags from a comma list of learn-video, stabilise, pictures, all, none.
/// Throws InvalidArgument(`field`) naming the valid items.
void apply_keep(SessionConfig& c, const std::string& list, const std::string& field = "keep");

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
  bool ground_truth = false;         // a ground-truth observer was present (the *_gt and tracking metrics)
  double tracking_error_mm_rms = -1; // true transducer vs goal carried by the tissue, during the scan (truth only)
  double learn_s = NAN;               // learning time (s) and the breathing cycles it saw
  double learn_cycles_seen = NAN;
  double region_error_mm_rms = -1, region_scale = -1;  // online-update region's z vs the true tissue's (truth only)
  std::size_t region_frames_measured = 0, region_frames_lost = 0;  // frames the online-update region was / was not measured on
  std::size_t region_points_dropped = 0;  // its points dropped by the tracker (highlight, forward-backward, match error, lost), all frames
  std::size_t tissue_feedback_rejected = 0;  // "measured": frames whose measurement disagreed with the residual line or the model
  double compensation_residual_mm_rms = -1;  // true transducer motion vs true tissue motion while stabilised (truth only)
  double servo_error_mm_rms = -1;    // tracked marker vs its goal during the scan (no truth needed)
  /// The plan's tumour-crossing path (the line whose image planes pass within 1 mm of the CT
  /// tumour, or the seed, first to last; mm) and how much of it the kept waypoints leave out
  /// because the marker would leave the camera's view (mm; > 0.25 also warns); -1 before planning.
  double plan_tumour_crossing_mm = -1, plan_tumour_dropped_mm = -1;
  std::vector<std::string> warnings; // settings or results that need a look (e.g. a lookahead worse than none)
  bool dry_run = false;              // nothing was sent on servo_cp (learn, plan and tracking only)
  std::size_t marker_lost_frames = 0, safety_holds = 0, safety_clamps = 0;
  std::size_t camera_holds = 0;      // holds while the camera was late (hardware arm; resumed when frames returned)
  double phase_update_rad = 0;       // total phase correction of the online update
  // timing
  double latency_p50_ms = 0, latency_p99_ms = 0, latency_max_ms = 0;  // frame in -> servo_cp (processing)
  /// Camera header stamp -> servo_cp publish on the wall clock (hardware cameras only, whose stamps
  /// are UTC: transport + queueing + processing); -1 with the simulator.
  double stamp_to_servo_p50_ms = -1, stamp_to_servo_p99_ms = -1, stamp_to_servo_max_ms = -1;
  /// The session's own share of it: the pair complete in the camera back-end -> servo_cp publish
  /// (queueing behind the previous cycle + processing); the rest is the camera and its transport.
  double arrival_to_servo_p50_ms = -1, arrival_to_servo_p99_ms = -1, arrival_to_servo_max_ms = -1;
  double realtime_factor = 0;        // simulated seconds per wall second
  double wall_s = 0;
  std::string session_dir;
};

/// Set by a signal handler (SIGINT, SIGTERM, SIGHUP) to stop a running session cleanly: the
/// session holds the robot, writes metrics.json with the reason and returns completed = false.
extern std::atomic<int> g_stop_signal;
/// Installs the handlers for SIGINT, SIGTERM and SIGHUP (restored by the destructor).
class StopSignals {
 public:
  StopSignals();
  ~StopSignals();
  StopSignals(const StopSignals&) = delete;
  StopSignals& operator=(const StopSignals&) = delete;
};

class StereoSource;
class Robot;
class UltrasoundSource;
class GroundTruth;

/// The back-ends a session runs on. `truth` is optional (metrics only).
struct Backends {
  StereoSource* camera = nullptr;
  Robot* robot = nullptr;
  UltrasoundSource* ultrasound = nullptr;
  GroundTruth* truth = nullptr;
};

/// Runs the session on the back-ends the config names (the simulator: it writes its input files
/// into <out>/inputs/ first). Files are flushed as it goes (a killed session leaves a readable
/// folder). Expected failures end the session early with completed = false and the reason;
/// metrics.json is written in every case. Refuses an out_dir that holds a finished session.
SessionMetrics run_session(const SessionConfig& config);
/// The session on given back-ends and inputs (e.g. wrapped to inject faults in tests).
SessionMetrics run_session(const SessionConfig& config, const SessionInputs& inputs, const Backends& backends);

std::string to_json(const SessionMetrics& m);

}  // namespace mcscan::live
