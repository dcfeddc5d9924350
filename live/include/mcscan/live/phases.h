#pragma once
// The session's phases (the paper's flowchart, Fig. 1c), each a unit with explicit inputs and
// outputs: learn -> plan -> approach/stabilise/scan -> reconstruct -> report. run_session
// (session.cpp) is their orchestration.
#include <Eigen/Geometry>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/control/visual_servo.h"
#include "mcscan/live/backends.h"
#include "mcscan/live/session.h"
#include "mcscan/live/session_inputs.h"
#include "mcscan/motion/fit.h"
#include "mcscan/planning/zigzag.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::live {

/// What every phase shares: the config, the inputs, the back-ends, the folder and the metrics.
struct SessionContext {
  const SessionConfig& config;
  const SessionInputs& inputs;
  Backends backends;
  std::filesystem::path out;
  SessionMetrics& metrics;
  double t0_s = 0.0;  // session time of the reference (first learning) frame
  double last_t_s = 0.0;  // session time of the newest frame
  double fps = 25.0;
  /// Breathing-model clock (frames since the reference frame) of a session time.
  double t_frames(double t_s) const { return (t_s - t0_s) * fps; }
};

/// An 8-bit BGR or grey image as grey (the same Mat when already grey).
cv::Mat grey_of(const cv::Mat& image);

/// A phase that could not complete: why (the session stops with it).
struct PhaseStop {
  std::string reason;
};

// ---- 1 learn (§2.1) ----
struct LearnResult {
  motion::MotionFit fit;
  cv::Mat ref_left, ref_right;   // the reference pair (t = 0), the plan's image
  cv::Mat peak_left;             // the learning frame farthest from the reference
  double peak_mm = 0.0;          // its displacement (mm)
  std::size_t frames = 0;
  double learn_s = 0.0;          // how long it learned (s): learn_s, longer until learn_cycles were seen
  double cycles_seen = 0.0;      // breathing cycles the learning data shows
  cv::Rect roi;                  // the tissue region the motion was measured on (px)
  std::optional<PhaseStop> stop;
};
LearnResult learn_motion(SessionContext& ctx);
/// model.json: the learned model with `model`'s phase (the online updates' result after the scan).
void write_model_json(const SessionContext& ctx, const LearnResult& learned, const motion::BreathingModel& model);

// ---- 2 plan (§2.2) ----
struct PlanResult {
  planning::ScanPlan plan;        // the path, trimmed to where the marker stays in view
  cv::Rect roi;                   // the target region (px)
  double tumour_crossing_mm = 0;  // the path whose image planes cross the tumour (CT or seed; 0: none)
  double tumour_dropped_mm = 0;   // of it, left out of the plan (the marker would leave the view)
  std::optional<PhaseStop> stop;
};
/// The target region on the reference image: the given one, or grown from a target point.
std::optional<cv::Rect> target_region(const SessionInputs& inputs, const cv::Mat& ref_left, const cv::Mat& ref_right, std::string* why);
PlanResult plan_scan(SessionContext& ctx, const LearnResult& learned);

/// The tissue region for the online phase update (§2.1) with its tracked points.
struct UpdateRegion {
  cv::Rect rect;
  std::vector<cv::Point2f> ref_px;   // features on the reference left image
  std::vector<cv::Point3f> ref_cam;  // their 3D positions (mm, camera frame)
  std::string message;               // why none was found
  bool ok() const { return ref_px.size() >= 8; }
};
UpdateRegion choose_update_region(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan);

/// The region's points on a left frame, tracked from the reference image (pyramidal LK), robust
/// to the endoscope's nuisances (issue 13): the frame's brightness is matched to the reference's
/// over the region (illumination drift), points in or next to saturated pixels (a specular
/// highlight) are dropped, and so are points whose backward track misses their reference pixel
/// (blur, compression, a highlight sliding over them) or whose match error stands out.
class RegionTracker {
 public:
  struct Options {
    double forward_backward_px = 0.5;  // a point tracked back must land this close to its reference pixel
    int saturated_level = 250;         // grey >= this is a highlight: points within the LK window of it are dropped
    double error_factor = 3.0;         // a point whose LK error exceeds this many times the median is dropped
  };
  struct Tracked {
    std::vector<cv::Point2f> image_px;     // the points found on this frame
    std::vector<cv::Point3f> reference_cam;  // their reference 3D positions
    int dropped_saturated = 0, dropped_forward_backward = 0, dropped_error = 0, lost = 0;
    cv::Rect read;  // the pixels of the frame the tracking read (the LK windows at every level)
  };
  RegionTracker(const UpdateRegion& region, const cv::Mat& ref_grey, const io::StereoCalibration& calibration,
                const Eigen::Vector3d& direction_cam, const Options& options);
  RegionTracker(const UpdateRegion& region, const cv::Mat& ref_grey, const io::StereoCalibration& calibration,
                const Eigen::Vector3d& direction_cam)
      : RegionTracker(region, ref_grey, calibration, direction_cam, Options{}) {}
  /// Tracks onto `grey` starting from where the points are if the region moved `z_guess_mm`
  /// along the direction (the last measurement carried by the model).
  Tracked track(const cv::Mat& grey, double z_guess_mm) const;

 private:
  UpdateRegion region_;
  cv::Mat ref_grey_;
  cv::Rect ref_box_;
  cv::Mat K_, D_;
  Eigen::Vector3d direction_;
  Options o_;
};

// ---- 3 approach, stabilise, scan (Eq. (2)-(4)); 4 record ----
/// One recorded sweep frame (the image itself is in the sweep file).
struct SweepFrame {
  double t_s = 0.0;
  Eigen::Isometry3d cam_from_marker = Eigen::Isometry3d::Identity();
  bool pose_ok = false;
  int line = -1;                      // zig-zag line (scan only)
  std::optional<Eigen::Isometry3d> cam_from_transducer_true;  // with a ground-truth observer
};
struct ScanRecord {
  std::vector<SweepFrame> stabilise, scan;
  motion::BreathingModel final_model;   // after the online updates
  std::vector<double> latency_ms;         // frame in -> servo_cp out (processing), ms
  std::vector<double> stamp_to_servo_ms;  // camera stamp -> servo_cp publish (wall clock; hardware cameras), ms
  std::vector<double> arrival_to_servo_ms;  // the pair complete in the source -> servo_cp publish, ms
  std::optional<PhaseStop> stop;
};
ScanRecord approach_and_scan(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan,
                             const UpdateRegion& region);

// ---- 5 reconstruct (§2.3) ----
/// The tumour seed for automatic segmentation: the given point, else the CT mesh's centroid.
std::optional<Eigen::Vector3d> tumour_seed_cam(const SessionInputs& inputs);
/// Segments the scan sweep ("expert" through the observer, or "auto").
reconstruction::Contours segment_scan(SessionContext& ctx, const ScanRecord& scan, const control::CompensationModel& motion);
struct ReconstructResult {
  std::optional<reconstruction::CompareResult> loft, wrap;  // against the CT mesh (when given)
  std::string method;        // "loft" or "wrap": the mesh reported (tumour.stl)
  int line = -1;
  std::optional<PhaseStop> stop;
};
ReconstructResult reconstruct_tumour(SessionContext& ctx, const ScanRecord& scan, const reconstruction::Contours& contours,
                                     const control::CompensationModel& motion);

// ---- report ----
/// NCC of the stabilisation frames against the exhale frame (§3, Fig. 4) into the metrics.
void report_ncc(SessionContext& ctx, const ScanRecord& scan);
/// The chosen mesh's comparison with the CT (and both methods side by side) into the metrics.
void report_reconstruction(SessionContext& ctx, const ReconstructResult& r);

}  // namespace mcscan::live
