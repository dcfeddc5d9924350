#pragma once
// The simulated back-ends: one SimWorld (scene, endoscope, PSM holding the probe, ultrasound
// simulator, a clock advanced one camera frame per grab) behind the StereoSource, Robot and
// UltrasoundSource interfaces, plus the ground truth the session's metrics are computed from.
#include <memory>

#include "mcscan/live/backends.h"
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
  /// Threads rendering the endoscope images and the probe overlay (the machine's two cores;
  /// the images do not depend on it).
  static constexpr int kRenderThreads = 2;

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
  /// B-mode image for the true transducer pose at the current frame.
  cv::Mat ultrasound_image();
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
};

class SimStereoSource : public StereoSource {
 public:
  explicit SimStereoSource(SimWorld& w) : w_(w) {}
  const io::StereoCalibration& calibration() const override { return w_.calibration(); }
  double fps() const override { return w_.fps(); }
  bool grab(StereoFrame& frame, bool need_right) override {
    w_.grab(frame, need_right);
    return true;
  }

 private:
  SimWorld& w_;
};

class SimRobot : public Robot {
 public:
  explicit SimRobot(SimWorld& w) : w_(w) {}
  std::string name() const override { return "sim-psm"; }
  RobotState measured_cp() override { return {w_.psm().measured_cp(), w_.t_s(), true}; }
  void servo_cp(const Eigen::Isometry3d& goal) override { last_ok_ = w_.psm().servo_cp(goal).accepted; }
  void hold() override { w_.psm().servo_jp(w_.psm().measured_js()); }
  bool last_accepted() const { return last_ok_; }

 private:
  SimWorld& w_;
  bool last_ok_ = true;
};

class SimUltrasoundSource : public UltrasoundSource {
 public:
  explicit SimUltrasoundSource(SimWorld& w) : w_(w) {}
  bool grab(UltrasoundFrame& f) override {
    f.index = n_++;
    f.t_s = w_.t_s();
    f.image = w_.ultrasound_image();
    return true;
  }

 private:
  SimWorld& w_;
  std::size_t n_ = 0;
};

}  // namespace mcscan::live
