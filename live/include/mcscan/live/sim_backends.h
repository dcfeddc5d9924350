#pragma once
// The simulated back-ends: one SimWorld (scene, endoscope, PSM holding the probe, ultrasound
// simulator, a clock advanced one camera frame per grab) behind the StereoSource, Robot and
// UltrasoundSource interfaces, plus the ground truth the session's metrics are computed from.
#include <memory>
#include <optional>

#include <chrono>
#include <deque>
#include <mutex>
#include <thread>

#include "mcscan/live/backends.h"
#include "mcscan/live/ground_truth.h"
#include "mcscan/live/session.h"
#include "mcscan/live/session_inputs.h"
#include "mcscan/sim/probe_overlay.h"
#include "mcscan/sim/psm.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan/sim/ultrasound_sim.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::live {

struct SimWorldOptions {
  sim::SceneOptions scene;
  ultrasound::LinearProbe probe;
  tracking::MarkerPattern marker;
  std::string psm_file, tool_file;
  sim::SimulatedPsmOptions psm;
  /// The probe as mounted on the tool: the transducer this far along the tool tip's z (mm).
  double ee_to_transducer_mm = 10.0;
};

class SimWorld {
 public:
  /// Threads rendering the endoscope images and the probe overlay: at most this many, fewer when
  /// the thread budget is smaller (thread_budget: MCSCAN_THREADS, set by `evaluate --jobs`, or
  /// the CPUs of the process); the images do not depend on it.
  static constexpr int kMaxRenderThreads = 2;

  explicit SimWorld(const SimWorldOptions& options);

  const sim::Scene& scene() const { return scene_; }
  const io::StereoCalibration& calibration() const { return calib_; }
  double fps() const { return scene_.options().fps; }
  /// Frames since the start (the breathing model's clock).
  double t_frames() const { return static_cast<double>(frame_); }
  double t_s() const { return t_frames() / fps(); }

  /// Renders the current frame (left always, right when asked), then advances the clock and the
  /// robot by one frame period.
  void grab(StereoFrame& frame, bool need_right);
  /// The right image's pixels rendered from now on (empty: all; StereoRenderer::set_region).
  void set_right_region(const cv::Rect& raw) { renderer_->set_region(1, raw); }
  /// The left image's pixels shaded from now on (StereoRenderer::set_shade_rects), whether the
  /// last left image has a rect, and its completion.
  void set_left_shade(const std::optional<std::vector<cv::Rect>>& rects) { renderer_->set_shade_rects(0, rects); }
  bool left_has(const cv::Rect& rect) const { return renderer_->shaded(0, rect); }
  void complete_left(cv::Mat& left) { renderer_->complete(0, left); }
  /// B-mode image for the true transducer pose at the current frame.
  cv::Mat ultrasound_image();
  /// What the simulated scanner acquired at a camera frame: the frame, its time and the true
  /// transducer pose on the tissue then (grab() keeps the last kUsHistory of them).
  struct UsAcquisition {
    std::size_t frame = 0;
    double t_s = 0;
    Eigen::Isometry3d surface_from_transducer = Eigen::Isometry3d::Identity();
  };
  static constexpr std::size_t kUsHistory = 4096;
  /// The acquisition nearest to t_s (older ones dropped; the latest if none yet: the current
  /// frame); thread-safe against grab().
  UsAcquisition us_acquisition_near(double t_s);
  /// The B-mode image of an acquisition (its frame seeds the noise): the image ultrasound_image()
  /// gave at that frame. Const, for a thread other than grab()'s.
  cv::Mat ultrasound_image(const UsAcquisition& a) const;
  /// For a wall-clock driver (mcscan serve sim-dvrk) that steps psm() itself on its own thread:
  /// the stereo frame at time t_frames with the probe at cam_from_transducer, and the B-mode image
  /// for it. Neither advances the clock nor touches the robot (call them without the robot's
  /// lock); render_at is for one thread, ultrasound_image_at for one (other) thread.
  void render_at(double t_frames, const Eigen::Isometry3d& cam_from_transducer, StereoFrame& frame, bool need_right);
  cv::Mat ultrasound_image_at(double t_frames, const Eigen::Isometry3d& cam_from_transducer, std::uint64_t noise_seed) const;

  sim::SimulatedPsm& psm() { return *psm_; }
  /// Mounting: ee_from_transducer and ee_from_marker (exact, "measured" by calibration).
  const Eigen::Isometry3d& ee_from_transducer() const { return ee_from_transducer_; }
  Eigen::Isometry3d ee_from_marker() const;
  /// The true hand-eye transform (the controller gets a perturbed copy).
  const Eigen::Isometry3d& base_from_cam() const { return base_from_cam_; }
  Eigen::Isometry3d cam_from_transducer_true() const;
  void set_probe_visible(bool v) { overlay_->set_visible(v); }
  const ultrasound::LinearProbe& probe() const { return probe_; }
  const tracking::MarkerPattern& marker() const { return marker_; }

 private:
  sim::Scene scene_;
  io::StereoCalibration calib_;
  ultrasound::LinearProbe probe_;
  tracking::MarkerPattern marker_;
  std::unique_ptr<sim::StereoRenderer> renderer_;
  std::unique_ptr<sim::ProbeOverlay> overlay_;
  std::unique_ptr<sim::SimulatedPsm> psm_;
  std::unique_ptr<sim::UltrasoundSimulator> us_;
  Eigen::Isometry3d ee_from_transducer_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d base_from_cam_ = Eigen::Isometry3d::Identity();
  std::size_t frame_ = 0;
  bool started_ = false;
  std::mutex us_mu_;
  std::deque<UsAcquisition> us_history_;  // one a grab, oldest first
};

/// The endoscope. Free-running (as fast as it renders: evaluation) or on the wall clock (each
/// frame delivered at its time, as a real camera: the served simulator and real-time tests).
class SimStereoSource : public StereoSource {
 public:
  explicit SimStereoSource(SimWorld& w, bool wall_clock = false) : w_(w), wall_clock_(wall_clock) {}
  const io::StereoCalibration& calibration() const override { return w_.calibration(); }
  double fps() const override { return w_.fps(); }
  bool real_time() const override { return wall_clock_; }
  bool grab(StereoFrame& frame, bool need_right) override {
    w_.grab(frame, need_right);
    if (wall_clock_) {
      const auto now = std::chrono::steady_clock::now();
      if (!start_) start_ = now - std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(frame.t_s));
      std::this_thread::sleep_until(*start_ + std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(frame.t_s)));
    }
    return true;
  }
  void set_right_region(const cv::Rect& raw) override { w_.set_right_region(raw); }
  void set_left_read_hint(const std::optional<std::vector<cv::Rect>>& rects) override { w_.set_left_shade(rects); }
  bool left_has(const cv::Rect& rect) const override { return w_.left_has(rect); }
  void complete_left(StereoFrame& frame) override { w_.complete_left(frame.left); }

 private:
  SimWorld& w_;
  bool wall_clock_;
  std::optional<std::chrono::steady_clock::time_point> start_;
};

class SimRobot : public Robot {
 public:
  explicit SimRobot(SimWorld& w) : w_(w) {}
  std::string name() const override { return "sim-psm"; }
  RobotState measured_cp() override { return {w_.psm().measured_cp(), w_.t_s(), true, wall_now_s()}; }
  void servo_cp(const Eigen::Isometry3d& goal) override {
    w_.set_probe_visible(true);  // parked out of view until first commanded
    last_ok_ = w_.psm().servo_cp(goal).accepted;
  }
  void hold() override { w_.psm().servo_jp(w_.psm().measured_js()); }
  bool last_accepted() const { return last_ok_; }

 private:
  SimWorld& w_;
  bool last_ok_ = true;
};

/// The simulated scanner: acquires at every camera frame (the true pose then) and forms the image
/// when it is asked for, on the asking thread (the session's recorder pairs images with frames on
/// its own thread, as with a streaming scanner): grab_near(t) gives the image acquired nearest t.
class SimUltrasoundSource : public UltrasoundSource {
 public:
  explicit SimUltrasoundSource(SimWorld& w) : w_(w) {}
  bool grab(UltrasoundFrame& f) override {
    f.index = n_++;
    f.t_s = w_.t_s();
    f.image = w_.ultrasound_image();
    return true;
  }
  bool grab_near(double t_s, UltrasoundFrame& f) override {
    const SimWorld::UsAcquisition a = w_.us_acquisition_near(t_s);
    f.index = n_++;
    f.t_s = a.t_s;
    f.image = w_.ultrasound_image(a);
    return true;
  }

 private:
  SimWorld& w_;
  std::size_t n_ = 0;
};

/// The simulator's ground truth, for the session's metrics only.
class SimGroundTruth : public GroundTruth {
 public:
  /// `tumour`: index of the scanned tumour in the scene (the one the written target names).
  SimGroundTruth(SimWorld& w, std::size_t tumour) : w_(w), tumour_(tumour) {}
  motion::BreathingModel motion_model() const override { return w_.scene().truth(); }
  Eigen::Isometry3d cam_from_transducer() const override { return w_.cam_from_transducer_true(); }
  Eigen::Vector3d tissue_displacement_in_cam(double t_s) const override { return w_.scene().displacement_in_cam(t_s * w_.fps()); }
  std::vector<Eigen::Vector2d> expert_contour_px(const Eigen::Isometry3d& cam_from_transducer, double t_s,
                                                 const geometry::TransducerFromUsImage& transducer_from_us_image, int width,
                                                 int height) const override;

 private:
  SimWorld& w_;
  std::size_t tumour_;
};

/// Settings of the files the simulator writes for its world.
struct SimInputOptions {
  int roi_margin_px = 40;          // target region: the surface above the tumour grown by this along the scan (px)
  double hand_eye_error_mm = 0.5;  // error put into the written hand-eye calibration (mm)
  double hand_eye_error_deg = 0.3; // and its rotation (deg)
  std::uint64_t seed = 1;          // of that error's direction
  std::string probe_file, marker_file;  // the files the world was made from (copied)
};

struct SimInputs {
  SessionInputFiles files;  // what was written (absolute paths)
  std::size_t tumour = 0;   // the target tumour (for SimGroundTruth)
};

/// Writes what a real user would have for this world into `dir`: calibration.yaml, hand_eye.yaml
/// (with the set calibration error), probe.yaml, marker.yaml, ct_tumour.stl (in its own CT frame)
/// + cam_from_ct.txt, and session_inputs.yaml naming them with the target region (the surface
/// above the tumour nearest the image centre, as a surgeon points the endoscope) and the tumour
/// seed. Throws FileError when a file cannot be written.
SimInputs write_sim_inputs(const SimWorld& world, const SimInputOptions& options, const std::string& dir);

/// The simulated world a config describes (probe, marker and dVRK files resolved from the data
/// folder), the probe parked out of the camera's view until the arm is first commanded.
std::unique_ptr<SimWorld> make_sim_world(const SessionConfig& config);

/// Everything a simulated session runs on: the world, the input files it wrote (read back as a
/// real user's), the back-ends and the ground-truth observer.
struct SimSetup {
  std::unique_ptr<SimWorld> world;
  SimInputs written;
  SessionInputs inputs;
  std::unique_ptr<SimStereoSource> camera;
  std::unique_ptr<SimRobot> robot;
  std::unique_ptr<SimUltrasoundSource> ultrasound;
  std::unique_ptr<SimGroundTruth> truth;
  /// The back-ends, with or without the observer.
  Backends backends(bool with_truth = true) const { return {camera.get(), robot.get(), ultrasound.get(), with_truth ? truth.get() : nullptr}; }
};
/// Makes the world, writes its inputs into `<out_dir>/inputs/` and reads them back.
SimSetup make_sim_setup(const SessionConfig& config);

/// Closed triangulated ellipsoid (a simulated tumour's "CT" surface) in the tumour's own frame.
reconstruction::Mesh ellipsoid_mesh(const Eigen::Vector3d& radii_mm, int stacks = 48, int slices = 96);

}  // namespace mcscan::live
