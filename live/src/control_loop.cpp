// Phase 3, approach -> settle -> stabilise -> scan; phase 4, record. The real-time cycle is
// frame in -> track -> Eq. (2)-(4) -> safety -> servo_cp; the supervisor holds and stops on any
// stale, non-finite or lost input, and nothing from a failed cycle reaches the robot.
#include <cstdio>
#include <spdlog/spdlog.h>

#include <deque>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "mcscan/control/safety.h"
#include "mcscan/core/progress.h"
#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"
#include "mcscan/live/ground_truth.h"
#include "mcscan/live/measured_tissue.h"
#include "mcscan/live/phases.h"
#include "mcscan/live/session_clock.h"
#include "mcscan/live/supervisor.h"
#include "mcscan/motion/online_update.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/chain.h"
#include "mcscan/ultrasound/ncc.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/live/camera_watch.h"
#include "sweep_recorder.h"

namespace mcscan::live {

namespace {

enum class Phase { Approach, Settle, Stabilise, Scan };
const char* phase_name(Phase p) {
  switch (p) {
    case Phase::Approach: return "approach";
    case Phase::Settle: return "settle";
    case Phase::Stabilise: return "stabilise";
    default: return "scan";
  }
}

/// The planned marker goals as a path parametrised by arc length of the transducer positions.
class PathFollower {
 public:
  explicit PathFollower(const std::vector<planning::Waypoint>& wps) {
    Eigen::Vector3d last = Eigen::Vector3d::Zero();
    for (const auto& w : wps) {
      s_.push_back(goals_.empty() ? 0.0 : s_.back() + (w.cam_from_transducer_goal.translation() - last).norm());
      goals_.push_back(w.cam_from_marker_goal);
      lines_.push_back(w.line);
      last = w.cam_from_transducer_goal.translation();
    }
  }
  double length() const { return s_.empty() ? 0.0 : s_.back(); }
  Eigen::Isometry3d at(double s) const {
    if (s <= 0 || goals_.size() == 1) return goals_.front();
    if (s >= length()) return goals_.back();
    const std::size_t i = segment(s);
    const double f = (s - s_[i - 1]) / std::max(1e-9, s_[i] - s_[i - 1]);
    return geometry::interpolate(goals_[i - 1], goals_[i], f);
  }
  /// The zig-zag line at arc length s (of the waypoint segment it lies on).
  int line_at(double s) const {
    if (s <= 0 || lines_.size() == 1) return lines_.front();
    if (s >= length()) return lines_.back();
    return lines_[segment(s) - 1];
  }

 private:
  std::size_t segment(double s) const { return static_cast<std::size_t>(std::upper_bound(s_.begin(), s_.end(), s) - s_.begin()); }
  std::vector<Eigen::Isometry3d> goals_;
  std::vector<int> lines_;
  std::vector<double> s_;
};

ultrasound::FrameTransform ft(const Eigen::Matrix4d& m, bool valid = true) {
  ultrasound::FrameTransform f;
  f.matrix = m;
  f.valid = valid;
  return f;
}


class ControlLoop {
 public:
  ControlLoop(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan, const UpdateRegion& region);
  ScanRecord run();

 private:
  bool approach();
  bool servo_phase(Phase phase, int frames);
  /// One cycle; false (with rec_.stop set) when the session must stop.
  bool cycle(Phase phase, double s_path, bool* arrived = nullptr);
  /// The online-update region on this frame: its z along the direction (the phi update's window,
  /// and the measured tissue when tissue_feedback is "measured").
  void measure_region(StereoFrame& f, double t_frames, double t_s);
  /// The left-image pixels the next cycle reads (StereoSource::set_left_read_hint): none while
  /// approaching, else the tracker's windows and the online region's LK reach; all when unknown.
  std::optional<std::vector<cv::Rect>> left_read_hint(Phase phase) const;
  /// Makes sure the frame's left image holds `rect` (completes it if the hint left pixels out).
  bool ensure_left(StereoFrame& f, const cv::Rect& rect);
  /// Refits phi (and more in the adaptive mode) every half cycle (§2.1).
  void online_update();
  /// The goal-carrying tissue displacement and Eq. (4) dx that replace the model's (cfg tissue_feedback).
  void tissue_feedback(control::ServoInput& in, double t_s) const;
  /// "" or why the session must stop (the ultrasound stream ended).
  std::string record(Phase phase, const StereoFrame& f, const tracking::MarkerDetection& det, const RobotState& rs, double s_path,
                     const std::optional<Eigen::Isometry3d>& truth_pose);
  bool stop(const std::string& reason) {
    rec_.stop = PhaseStop{reason};
    return false;
  }

  SessionContext& ctx_;
  const SessionConfig& cfg_;
  const LearnResult& learned_;
  const UpdateRegion& region_;
  PathFollower path_;
  control::ServoOptions so_;
  std::optional<control::VisualServo> servo_;
  std::optional<control::SafetyFilter> safety_;
  std::optional<tracking::MarkerTracker> tracker_;
  std::optional<motion::OnlinePhaseUpdater> updater_;
  std::optional<RegionTracker> region_tracker_;
  std::optional<std::pair<double, double>> last_region_z_;  // (t_frames, z_mm) of the last measured frame
  std::optional<cv::Rect> last_region_read_;                 // the pixels the last region tracking read
  int hinted_frames_ = 0, completed_frames_ = 0;             // left images shaded in part, completed
  std::optional<MeasuredTissue> measured_;                   // tissue_feedback "measured"
  Supervisor supervisor_;
  std::optional<ultrasound::SequenceWriter> stab_writer_, scan_writer_;
  std::ofstream log_;
  ScanRecord rec_;
  cv::Mat ref_grey_;
  Eigen::Isometry3d start_pose_ = Eigen::Isometry3d::Identity(), hover_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d base_from_ee_hover_ = Eigen::Isometry3d::Identity(), last_candidate_ = Eigen::Isometry3d::Identity();
  int k_ = 0, approach_frames_ = 0, next_update_ = 0;
  std::size_t total_frames_ = 0;
  std::optional<ProgressBar> bar_;
  std::vector<double> track_err_, servo_err_, comp_res_;
  std::vector<std::pair<double, double>> region_z_;  // (measured, true) z of the online-update region
  std::optional<Eigen::Vector3d> stab_start_true_, stab_start_tissue_;
  std::optional<SweepRecorder> recorder_;  // pairs frames with B-mode images, writes the sweeps
  std::optional<CameraWatch> watch_;  // hardware arm: a late camera holds it (safety.camera_hold_s)
};

ControlLoop::ControlLoop(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan, const UpdateRegion& region)
    : ctx_(ctx), cfg_(ctx.config), learned_(learned), region_(region), path_(plan.waypoints), supervisor_(ctx.config.supervisor) {
  const SessionInputs& in = ctx.inputs;
  const motion::MotionFit& mf = learned.fit;
  so_.ee_from_marker = in.ee_from_marker;
  so_.marker_from_transducer = in.probe.marker_from_transducer;
  so_.compensation = cfg_.compensation;
  so_.lookahead_frames = cfg_.lookahead_frames;
  so_.reference_frame = 0.0;
  std::optional<control::CompensationModel> cm;
  if (cfg_.compensation) cm = control::CompensationModel{mf.fit.model, mf.pca.direction_cam};
  servo_.emplace(so_, cm);
  rec_.final_model = mf.fit.model;

  // Safety: the workspace box spans the parked pose and the planned path (base frame), grown by 30 mm.
  start_pose_ = ctx.backends.robot->measured_cp().base_from_ee;
  control::SafetyOptions sopt = cfg_.safety;
  sopt.watchdog_s = cfg_.supervisor.max_measurement_skew_s;  // session-clock age of the measurement
  Eigen::AlignedBox3d box;
  box.extend(start_pose_.translation());
  const Eigen::Isometry3d marker_from_ee = so_.ee_from_marker.inverse();
  for (const auto& w : plan.waypoints) box.extend((in.base_from_cam * w.cam_from_marker_goal * marker_from_ee).translation());
  sopt.workspace_min_mm = box.min() - Eigen::Vector3d::Constant(30.0);
  sopt.workspace_max_mm = box.max() + Eigen::Vector3d::Constant(30.0);
  safety_.emplace(sopt);
  tracking::TrackerOptions topt;
  topt.pattern = in.marker;
  tracker_.emplace(topt, tracking::CameraIntrinsics{in.calibration.M1, in.calibration.D1});

  ref_grey_ = grey_of(learned.ref_left);
  if (cfg_.compensation && cfg_.online_update && region.ok()) {
    motion::OnlineUpdateSettings us;
    if (cfg_.online_update_mode == "adaptive") us.update_offset = us.update_amplitude = us.update_period = true;
    updater_.emplace(mf.fit.model, mf.pca.direction_cam, cv::Matx33d(in.calibration.M1), in.calibration.D1, us);
    region_tracker_.emplace(region, ref_grey_, in.calibration, mf.pca.direction_cam);
    if (cfg_.tissue_feedback == "measured") {
      MeasuredTissueOptions mo;
      mo.frames = cfg_.tissue_feedback_frames;
      mo.gate_mm = cfg_.tissue_feedback_gate_mm;
      mo.max_residual_mm = std::max(1.0, 0.8 * mf.fit.model.b_mm);
      measured_.emplace(mo);
    }
  }
  if (cfg_.compensation && cfg_.tissue_feedback == "measured" && !updater_)
    spdlog::warn("tissue feedback 'measured' needs the online-update region: the model carries the goal");
  if (cfg_.compensation && cfg_.tissue_feedback == "truth" && !ctx.backends.truth)
    throw InvalidArgument("tissue_feedback", "'truth' needs the simulator's ground truth");

  // The sweeps (PLUS / 3D Slicer sequences, written incrementally) and the robot log.
  ultrasound::Sequence layout;
  layout.width = in.probe.width_px;
  layout.height = in.probe.height_px;
  layout.spacing_mm = Eigen::Vector3d(in.probe.spacing_u_mm(), in.probe.spacing_v_mm(), 1.0);
  layout.orientation = "MF";
  layout.header["BreathingModel"] = ultrasound::format_breathing_model(mf.fit.model);
  layout.header["ImageToTransducerTransform"] = geometry::format_matrix_row_major(in.probe.transducer_from_us_image().matrix());
  layout.header["BreathingDirection"] = std::to_string(mf.pca.direction_cam.x()) + " " + std::to_string(mf.pca.direction_cam.y()) + " " +
                                        std::to_string(mf.pca.direction_cam.z());
  stab_writer_.emplace((ctx.out / "stabilise.igs.mhd").string(), layout);
  scan_writer_.emplace((ctx.out / "scan.igs.mhd").string(), layout);
  log_.open(ctx.out / "robot_log.csv");
  log_ << "frame,t_s,phase,marker_found,reprojection_px,safety,ee_x,ee_y,ee_z,goal_x,goal_y,goal_z,cmd_x,cmd_y,cmd_z,"
          "true_transducer_err_mm,latency_ms\n";

  const Eigen::Isometry3d ee_from_transducer = so_.ee_from_marker * so_.marker_from_transducer;
  hover_ = plan.waypoints.front().cam_from_transducer_goal;
  hover_.translation() -= hover_.linear().col(2) * cfg_.hover_mm;
  base_from_ee_hover_ = in.base_from_cam * hover_ * ee_from_transducer.inverse();
  last_candidate_ = start_pose_;
  // A streaming scanner's image is paired on the recorder's thread: the cycle never waits for it.
  // The simulator's is formed there too (for the pose it acquired at the frame) when the process
  // has a second core; on one core that thread would only preempt the cycle, so it is formed in
  // line after the cycle. A scanner falls behind after 50 frames; the simulator's images cannot be
  // lost (it keeps its last 4096 acquisitions, SimWorld::kUsHistory): its recorder may lag 2048.
  const bool sim_us = cfg_.ultrasound == "sim";
  recorder_.emplace(*ctx.backends.ultrasound, ctx.t0_s, *stab_writer_, *scan_writer_, /*threaded=*/!sim_us || thread_budget(2) > 1,
                    sim_us ? std::size_t{2048} : std::size_t{50});
  if (cfg_.robot != "sim" && ctx.backends.camera->real_time())
    watch_.emplace(*ctx.backends.robot, *ctx.backends.camera, std::min(cfg_.supervisor.camera_hold_s, cfg_.supervisor.camera_timeout_s));
}

ScanRecord ControlLoop::run() {
  const double fps = ctx_.fps;
  const int settle = static_cast<int>(std::lround(cfg_.settle_s * fps));
  const int stab = static_cast<int>(std::lround(cfg_.stabilise_cycles * learned_.fit.fit.model.tau_frames));
  const int scan = static_cast<int>(std::ceil(path_.length() / cfg_.scan_speed_mm_s * fps)) + 1;
  total_frames_ = static_cast<std::size_t>(std::lround(cfg_.approach_s * fps) + settle + stab + scan);
  bar_.emplace("3/5 approach+scan");
  try {
    if (approach() && servo_phase(Phase::Settle, settle) && servo_phase(Phase::Stabilise, stab)) servo_phase(Phase::Scan, scan);
  } catch (const std::exception& e) {
    stop(std::string("error in the control loop: ") + e.what());
  }
  if (watch_) ctx_.metrics.camera_holds = watch_->holds();
  watch_.reset();
  ctx_.backends.robot->hold();  // every exit path ends with a hold
  ctx_.backends.camera->set_left_read_hint(std::nullopt);
  spdlog::info("left images: {} of {} cycles hinted to the pixels read, {} completed", hinted_frames_, k_, completed_frames_);
  recorder_->finish(rec_.stabilise, rec_.scan);  // the last images, if the scanner still sends them
  log_.flush();
  stab_writer_->close();
  scan_writer_->close();
  bar_->finish();
  auto rms = [](const std::vector<double>& v) {
    double s = 0;
    for (const double e : v) s += e * e;
    return v.empty() ? -1.0 : std::sqrt(s / static_cast<double>(v.size()));
  };
  ctx_.metrics.tracking_error_mm_rms = rms(track_err_);
  ctx_.metrics.servo_error_mm_rms = rms(servo_err_);
  ctx_.metrics.compensation_residual_mm_rms = rms(comp_res_);
  if (!region_z_.empty()) {  // the region's z against the truth: RMS error and scale (least squares through 0)
    double e2 = 0, mt = 0, tt = 0;
    for (const auto& [m, t] : region_z_) e2 += (m - t) * (m - t), mt += m * t, tt += t * t;
    ctx_.metrics.region_error_mm_rms = std::sqrt(e2 / static_cast<double>(region_z_.size()));
    if (tt > 0) ctx_.metrics.region_scale = mt / tt;
  }
  ctx_.metrics.us_frames = stab_writer_->frames_written() + scan_writer_->frames_written();
  if (servo_->model()) rec_.final_model = servo_->model()->model;
  return std::move(rec_);
}

bool ControlLoop::approach() {
  // Kinematic, through the hand-eye calibration (the marker may not be in view yet), speed-limited
  // by the safety filter; done when the arm is at the hover pose (at least approach_s, at most 15 s).
  const int min_frames = std::max(1, static_cast<int>(std::lround(cfg_.approach_s * ctx_.fps)));
  const int max_frames = static_cast<int>(std::lround(15.0 * ctx_.fps));
  for (int k = 0; k < max_frames; ++k) {
    bool arrived = false;
    approach_frames_ = min_frames;
    if (!cycle(Phase::Approach, 0.0, &arrived)) return false;
    if ((arrived || cfg_.hardware.dry_run) && k + 1 >= min_frames) {  // a dry run does not move the arm
      approach_frames_ = k + 1;
      return true;
    }
  }
  const geometry::PoseError pe = geometry::pose_error(ctx_.backends.robot->measured_cp().base_from_ee, base_from_ee_hover_);
  return stop("the arm did not reach the hover pose above the first waypoint (" + std::to_string(pe.translation_mm) + " mm, " +
              std::to_string(pe.rotation_deg) + " deg away)");
}

bool ControlLoop::servo_phase(Phase phase, int frames) {
  for (int i = 0; i < frames; ++i) {
    const double s_path = phase == Phase::Scan ? cfg_.scan_speed_mm_s * i / ctx_.fps : 0.0;
    if (!cycle(phase, s_path)) return false;
  }
  return true;
}

bool ControlLoop::cycle(Phase phase, double s_path, bool* arrived) {
  if (const std::string why = stop_requested_reason(); !why.empty()) return stop(why + " during the " + std::string(phase_name(phase)));
  Robot& robot = *ctx_.backends.robot;
  StereoFrame f;
  // The simulator shades only the left pixels this cycle reads (the rest is traced, so the
  // pixels are those of a whole render); a frame read elsewhere is completed first.
  const std::optional<std::vector<cv::Rect>> hint = left_read_hint(phase);
  ctx_.backends.camera->set_left_read_hint(hint);
  hinted_frames_ += hint ? 1 : 0;
  if (const std::string why = grab_with_timeout(*ctx_.backends.camera, f, false, cfg_.supervisor.camera_timeout_s); !why.empty()) return stop(why);
  if (watch_) watch_->frame(f.arrival_s);
  const double t_frames = ctx_.t_frames(f.t_s);
  ctx_.last_t_s = f.t_s;
  const double c0 = wall_now_s();
  // --- the real-time cycle: frame in -> command out ---
  const RobotState rs = robot.measured_cp_near(f.t_s);
  if (std::string why = Supervisor::check_faults(robot, *ctx_.backends.ultrasound); !why.empty()) return stop(why);
  if (std::string why = supervisor_.check_robot(rs, f.t_s); !why.empty()) return stop(why);
  const Eigen::Isometry3d goal_ref = path_.at(s_path);
  tracking::MarkerDetection det;
  Eigen::Isometry3d candidate;
  bool marker_ok = true;
  if (phase == Phase::Approach) {
    const double s = std::min(1.0, static_cast<double>(k_ + 1) / approach_frames_);
    candidate = geometry::interpolate(start_pose_, base_from_ee_hover_, s);
    const geometry::PoseError pe = geometry::pose_error(rs.base_from_ee, base_from_ee_hover_);
    if (arrived) *arrived = pe.translation_mm < 0.5 && pe.rotation_deg < 0.5;
  } else {
    if (hint) {
      tracking::MarkerTracker before = *tracker_;
      det = tracker_->track(f.left);
      if (ensure_left(f, det.search_rect)) {  // it searched beyond the hint: again on the whole image
        *tracker_ = std::move(before);
        det = tracker_->track(f.left);
      }
    } else {
      det = tracker_->track(f.left);
    }
    marker_ok = det.found;
    if (phase == Phase::Settle && k_ == approach_frames_ && ctx_.config.keep_pictures) io::write_image_atomic((ctx_.out / "first_view.png").string(), f.left, /*sync=*/false);  // the probe arriving
    if (det.found) {
      control::ServoInput sin;
      sin.base_from_ee = rs.base_from_ee;
      sin.cam_from_marker = det.cam_from_marker;
      sin.cam_from_marker_goal = goal_ref;
      sin.t_frames = t_frames;
      // The measured tissue is this frame's: the region is measured before the command.
      if (measured_) measure_region(f, t_frames, f.t_s);
      if (cfg_.compensation) tissue_feedback(sin, f.t_s);
      const control::ServoOutput out = servo_->compute(sin);
      candidate = out.base_from_ee_goal;
      last_candidate_ = candidate;
      const double err = (det.cam_from_marker.translation() - out.cam_from_marker_goal_now.translation()).norm();
      if (phase == Phase::Scan || phase == Phase::Stabilise) {
        servo_err_.push_back(err);
        if (std::string why = supervisor_.check_servo_error(err); !why.empty()) {
          robot.hold();
          return stop(why);
        }
      }
    } else {
      candidate = last_candidate_;  // hold the last goal; the safety filter holds after a few frames
      if (ctx_.metrics.marker_lost_frames++ == 0) {
        if (ctx_.config.keep_pictures) io::write_image_atomic((ctx_.out / "marker_lost.png").string(), f.left, /*sync=*/false);  // the first frame without the marker
        spdlog::warn("marker lost at frame {} ({}): {}", f.index, phase_name(phase), det.message);
      }
    }
    if (std::string why = supervisor_.check_marker(det.found, f.t_s); !why.empty()) {
      robot.hold();
      return stop(why);
    }
  }
  const control::SafetyDecision dec = safety_->filter({candidate, rs.base_from_ee, f.t_s, rs.t_s, marker_ok});
  if (dec.send) robot.servo_cp(dec.command);
  if (watch_ && dec.send) watch_->set_active(true);
  // The camera's stamp (UTC on the session clock) to the publish, on the wall clock.
  if (dec.send && phase != Phase::Approach && cfg_.camera != "sim") {
    const double now = session_now_s();
    rec_.stamp_to_servo_ms.push_back((now - f.t_s) * 1e3);
    if (f.arrival_s >= 0) rec_.arrival_to_servo_ms.push_back((now - f.arrival_s) * 1e3);
  }
  if (dec.action == control::SafetyAction::Hold) ++ctx_.metrics.safety_holds;
  if (dec.action == control::SafetyAction::Clamped) ++ctx_.metrics.safety_clamps;
  if (phase == Phase::Approach) last_candidate_ = dec.command;
  const double lat = (wall_now_s() - c0) * 1e3;
  if (phase != Phase::Approach) rec_.latency_ms.push_back(lat);
  // --- end of the real-time cycle ---

  if (updater_ && phase != Phase::Approach) {
    if (!measured_ || !det.found) measure_region(f, t_frames, f.t_s);
    online_update();
  }
  // Ground truth (metrics only): the transducer against the goal carried by the true tissue motion.
  double terr = -1;
  std::optional<Eigen::Isometry3d> truth_pose;
  if (GroundTruth* gt = ctx_.backends.truth) {
    truth_pose = gt->cam_from_transducer();
    Eigen::Isometry3d want = goal_ref * so_.marker_from_transducer;
    const Eigen::Vector3d tissue = gt->tissue_displacement_in_cam(f.t_s - ctx_.t0_s);
    want.translation() += tissue;
    terr = (truth_pose->translation() - want.translation()).norm();
    if (phase == Phase::Scan || phase == Phase::Stabilise) track_err_.push_back(terr);
    if (phase == Phase::Stabilise) {
      if (!stab_start_true_) stab_start_true_ = truth_pose->translation(), stab_start_tissue_ = tissue;
      comp_res_.push_back(((truth_pose->translation() - *stab_start_true_) - (tissue - *stab_start_tissue_)).norm());
    }
  }
  if (phase == Phase::Stabilise || phase == Phase::Scan)
    if (std::string why = record(phase, f, det, rs, s_path, truth_pose); !why.empty()) return stop(why);
  const Eigen::Vector3d e = rs.base_from_ee.translation(), g = candidate.translation(), c = dec.command.translation();
  log_ << f.index << ',' << f.t_s << ',' << phase_name(phase) << ',' << (phase == Phase::Approach ? -1 : int(marker_ok)) << ','
       << det.reprojection_rms_px << ',' << control::to_string(dec.action) << ',' << e.x() << ',' << e.y() << ',' << e.z() << ',' << g.x()
       << ',' << g.y() << ',' << g.z() << ',' << c.x() << ',' << c.y() << ',' << c.z() << ',' << terr << ',' << lat << '\n';
  if (++k_ % 25 == 0) log_.flush();
  bar_->update(std::min<std::size_t>(static_cast<std::size_t>(k_), total_frames_), total_frames_, phase_name(phase));
  return true;
}

std::optional<std::vector<cv::Rect>> ControlLoop::left_read_hint(Phase phase) const {
  if (cfg_.keep_pictures) return std::nullopt;  // first_view.png, marker_lost.png: whole images
  if (phase == Phase::Approach) return std::vector<cv::Rect>{};  // not read
  const cv::Rect marker = tracker_->roi_read_rect();
  if (marker.empty()) return std::nullopt;  // the tracker searches the whole image
  std::vector<cv::Rect> rects{marker};
  if (updater_) {
    if (!last_region_read_) return std::nullopt;
    constexpr int kSlackPx = 24;  // the region's motion in a frame, and more
    const cv::Rect& r = *last_region_read_;
    rects.emplace_back(r.x - kSlackPx, r.y - kSlackPx, r.width + 2 * kSlackPx, r.height + 2 * kSlackPx);
  }
  return rects;
}

bool ControlLoop::ensure_left(StereoFrame& f, const cv::Rect& rect) {
  StereoSource& camera = *ctx_.backends.camera;
  if (camera.left_has(rect)) return false;
  camera.complete_left(f);
  ++completed_frames_;
  return true;
}

void ControlLoop::measure_region(StereoFrame& f, double t_frames, double t_s) {
  const cv::Mat& left = f.left;
  // Track the region (LK from the reference image, from where the last measurement carried by the
  // model puts it) and measure its displacement along the learned direction (§2.1).
  const motion::BreathingModel& m = servo_->model()->model;
  const double z_guess = last_region_z_ ? last_region_z_->second + m.at_frame(t_frames) - m.at_frame(last_region_z_->first)
                                        : m.at_frame(t_frames);
  RegionTracker::Tracked tr = region_tracker_->track(grey_of(left), z_guess);
  if (ensure_left(f, tr.read)) tr = region_tracker_->track(grey_of(left), z_guess);  // read beyond the hint
  last_region_read_ = tr.read;
  ctx_.metrics.region_points_dropped += static_cast<std::size_t>(tr.dropped_saturated + tr.dropped_forward_backward + tr.dropped_error + tr.lost);
  const motion::RegionPose pose = tr.image_px.size() >= 6 ? updater_->add_frame(t_frames, tr.image_px, tr.reference_cam) : motion::RegionPose{};
  if (!pose.found) {
    ++ctx_.metrics.region_frames_lost;
    return;
  }
  ++ctx_.metrics.region_frames_measured;
  last_region_z_ = {t_frames, pose.z_mm};
  if (ctx_.backends.truth) {  // the region's measurement against the true tissue (metrics only)
    const GroundTruth& gt = *ctx_.backends.truth;
    region_z_.emplace_back(pose.z_mm, updater_->direction_cam().dot(gt.tissue_displacement_in_cam(t_s - ctx_.t0_s) -
                                                                     gt.tissue_displacement_in_cam(0.0)));
  }
  if (measured_ && !measured_->add(t_frames, pose.z_mm, [&m](double t) { return m.at_frame(t); })) ++ctx_.metrics.tissue_feedback_rejected;
}

void ControlLoop::online_update() {
  if (k_ >= next_update_ && updater_->window_size() > 0) {
    next_update_ = k_ + static_cast<int>(learned_.fit.fit.model.tau_frames / 2);
    const motion::PhaseUpdate pu = updater_->update();
    if (pu.converged) {
      servo_->set_model(pu.model);
      ctx_.metrics.phase_update_rad = pu.phi_after_rad - learned_.fit.fit.model.phi_rad;
    }
  }
}

void ControlLoop::tissue_feedback(control::ServoInput& in, double t_s) const {
  const control::CompensationModel& cm = *servo_->model();
  if (cfg_.tissue_feedback == "truth") {  // the ideal bound: what a perfect prediction would do
    const GroundTruth& gt = *ctx_.backends.truth;
    const double t = t_s - ctx_.t0_s, h = cfg_.lookahead_frames / ctx_.fps;
    const Eigen::Vector3d now = gt.tissue_displacement_in_cam(t);
    in.tissue_now_cam = now - gt.tissue_displacement_in_cam(0.0);  // from the reference image
    in.dx_cam = gt.tissue_displacement_in_cam(t + h) - now;
  } else if (measured_) {
    // The region's displacement z from the reference image (z = 0 there) against the model: the
    // residual r(t) = z - m(t), a line through the last frames' (a constant on one), carried to
    // now: z(t) ~ m(t) + r(t), dx = m(t+h) - m(t) + r' h. The model then only predicts over the
    // lookahead (the region is measured on this frame), corrected for the phase and amplitude a
    // person's breath departs from it by; a rejected or missing measurement fades to the model.
    const auto [r, slope] = measured_->residual(in.t_frames, [&cm](double t) { return cm.model.at_frame(t); });
    const double t = in.t_frames, h = cfg_.lookahead_frames;
    in.tissue_now_cam = (cm.model.at_frame(t) + r) * cm.direction_cam;
    in.dx_cam = (cm.model.at_frame(t + h) - cm.model.at_frame(t) + slope * h) * cm.direction_cam;
  }
}

std::string ControlLoop::record(Phase phase, const StereoFrame& f, const tracking::MarkerDetection& det, const RobotState& rs, double s_path,
                         const std::optional<Eigen::Isometry3d>& truth_pose) {
  const SessionInputs& in = ctx_.inputs;
  // The per-frame chain a PLUS / 3D Slicer user expects, the camera as the reference.
  const Eigen::Matrix4d image_to_transducer = in.probe.transducer_from_us_image().matrix();
  const Eigen::Matrix4d transducer_to_marker = in.probe.marker_from_transducer.matrix();
  ultrasound::SequenceFrame sf;
  sf.timestamp_s = f.t_s - ctx_.t0_s;  // session-relative: the breathing model's clock is timestamp x fps
  sf.transforms["ImageToTransducer"] = ft(image_to_transducer);
  sf.transforms["TransducerToMarker"] = ft(transducer_to_marker);
  sf.transforms["MarkerToCamera"] = ft(det.found ? det.cam_from_marker.matrix() : Eigen::Matrix4d::Identity(), det.found);
  // ImageToProbe, ProbeToReference (Probe = transducer, Reference = camera) and ImageToReference.
  ultrasound::add_slicer_chain(sf, image_to_transducer,
                               det.found ? Eigen::Matrix4d(det.cam_from_marker.matrix() * transducer_to_marker) : Eigen::Matrix4d::Identity(),
                               det.found);
  sf.transforms["EeToBase"] = ft(rs.base_from_ee.matrix());
  sf.fields["FrameTime"] = std::to_string(ctx_.t_frames(f.t_s));
  SweepFrame sw;
  sw.t_s = f.t_s;
  sw.cam_from_marker = det.cam_from_marker;
  sw.pose_ok = det.found;
  sw.cam_from_transducer_true = truth_pose;
  if (truth_pose) sf.transforms["TrueTransducerToCamera"] = ft(truth_pose->matrix());
  if (phase == Phase::Scan) {
    sw.line = path_.line_at(s_path);
    sf.fields["ScanLine"] = std::to_string(sw.line);
  }
  return recorder_->add(RecordedFrame{phase == Phase::Scan, f.t_s, std::move(sf), std::move(sw)});
}

}  // namespace

cv::Mat grey_of(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat g;
  cv::cvtColor(image, g, cv::COLOR_BGR2GRAY);
  return g;
}

ScanRecord approach_and_scan(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan, const UpdateRegion& region) {
  ControlLoop loop(ctx, learned, plan, region);
  return loop.run();
}

}  // namespace mcscan::live
