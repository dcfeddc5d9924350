#include "mcscan/live/sim_backends.h"

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"

namespace mcscan::live {

// The simulator always; the hardware back-ends this build has (hardware_backends.h).
std::vector<std::string> robot_backends() {
#ifdef MCSCAN_HAVE_ROS1
  return {"sim", "crtk"};
#else
  return {"sim"};
#endif
}
std::vector<std::string> camera_backends() {
#ifdef MCSCAN_HAVE_ROS1
  return {"sim", "ros", "capture", "replay"};
#else
  return {"sim", "capture", "replay"};
#endif
}
std::vector<std::string> ultrasound_backends() {
#ifdef MCSCAN_HAVE_IGTL
  return {"sim", "igtl"};
#else
  return {"sim"};
#endif
}

SimWorld::SimWorld(const SimWorldOptions& o)
    : scene_(o.scene), probe_(o.probe), marker_(o.marker) {
  sim::EndoscopeOptions eo;
  eo.seed = o.scene.seed;
  calib_ = sim::make_endoscope_calibration(eo);
  sim::RenderOptions ro;
  const int render_threads = thread_budget(kMaxRenderThreads);  // no oversubscription under evaluate --jobs
  ro.threads = render_threads;  // row bands: stereo (learning) and left-only (scan) frames alike
  renderer_ = std::make_unique<sim::StereoRenderer>(scene_, calib_, ro);
  overlay_ = std::make_unique<sim::ProbeOverlay>(calib_, marker_, probe_);
  overlay_->set_threads(render_threads);
  renderer_->set_clipped_overlay(overlay_->clipped_overlay());
  renderer_->set_indenter(overlay_->indenter(scene_));  // the tissue yields under the pressed probe

  sim::UltrasoundSimOptions uo;
  uo.probe = probe_;
  uo.seed = o.scene.seed;
  // The probe is pressed 2 mm into the soft tissue (the plan's press_mm) so that its flat face
  // couples over most of its width on the curved dome; a face more than 0.5 mm above the
  // undeformed surface does not couple (the tissue moving away from an uncompensated probe).
  uo.contact_tolerance_mm = 0.5;
  us_ = std::make_unique<sim::UltrasoundSimulator>(sim::Phantom::from_scene(scene_), uo);

  // The probe on the tool: transducer axes along the tool tip's, face ee_to_transducer_mm ahead.
  ee_from_transducer_.setIdentity();
  ee_from_transducer_.translation() = Eigen::Vector3d(0, 0, o.ee_to_transducer_mm);

  // Place the camera so that, with the arm in the middle of its joint ranges, the probe touches
  // the centre of the tissue along its normal with the array across the image rows (how a
  // surgeon sets up port placement): base_from_cam = base_from_transducer_mid * transducer_from_cam.
  sim::PsmKinematics kin = sim::load_psm_kinematics(o.psm_file, o.tool_file);
  const Eigen::VectorXd q_mid = kin.mid_configuration(0.6);
  const Eigen::Isometry3d base_from_transducer_mid = kin.forward(q_mid) * ee_from_transducer_;
  // Nominal probe pose at the tissue centre: beam along the inward normal, array along the
  // image rows' direction (image y), as the planner lays the footprint across its scan lines.
  Eigen::Isometry3d cam_from_transducer_centre = scene_.cam_from_surface_ref() * sim::transducer_on_surface(scene_, 0.0, 0.0, 0.0, 0.5);
  {
    const Eigen::Vector3d z = cam_from_transducer_centre.linear().col(2);
    Eigen::Vector3d x = Eigen::Vector3d::UnitY() - z.y() * z;
    x.normalize();
    cam_from_transducer_centre.linear() << x, z.cross(x), z;
  }
  base_from_cam_ = base_from_transducer_mid * cam_from_transducer_centre.inverse();

  // Start parked out of the camera's view: 25 mm back along the beam and 45 mm to the side.
  Eigen::Isometry3d cam_from_parked = cam_from_transducer_centre;
  cam_from_parked.translation() += cam_from_transducer_centre.linear() * Eigen::Vector3d(0, 0, -25.0) +
                                   Eigen::Vector3d(-45.0, 0.0, 0.0);
  const Eigen::Isometry3d base_from_ee_parked = base_from_cam_ * cam_from_parked * ee_from_transducer_.inverse();
  const sim::IkResult ik = sim::inverse_kinematics(kin, base_from_ee_parked, q_mid);
  if (!ik.converged)
    throw InvariantError("simulated PSM cannot reach the parked pose (position error " +
                         std::to_string(ik.position_error_mm) + " mm)");
  psm_ = std::make_unique<sim::SimulatedPsm>(kin, o.psm, ik.q);
}

Eigen::Isometry3d SimWorld::ee_from_marker() const {
  return ee_from_transducer_ * probe_.marker_from_transducer.inverse();
}

Eigen::Isometry3d SimWorld::cam_from_transducer_true() const {
  return base_from_cam_.inverse() * psm_->true_cp() * ee_from_transducer_;
}

void SimWorld::grab(StereoFrame& frame, bool need_right) {
  if (started_) {
    // The next frame: time and the arm advance by one camera period.
    ++frame_;
    psm_->step(1.0 / fps());
  }
  started_ = true;
  const Eigen::Isometry3d cam_from_transducer = cam_from_transducer_true();
  overlay_->set_pose(cam_from_transducer);
  frame.index = frame_;
  frame.t_s = t_s();
  {
    std::lock_guard<std::mutex> lock(us_mu_);
    us_history_.push_back({frame_, t_s(), scene_.cam_from_surface(t_frames()).inverse() * cam_from_transducer});
    if (us_history_.size() > kUsHistory) us_history_.pop_front();
  }
  if (need_right) {
    renderer_->render(t_frames(), frame.left, frame.right);
  } else {
    renderer_->render_left(t_frames(), frame.left);
    frame.right.release();
  }
}

cv::Mat SimWorld::ultrasound_image() {
  const Eigen::Isometry3d surface_from_transducer = scene_.cam_from_surface(t_frames()).inverse() * cam_from_transducer_true();
  return us_->render(surface_from_transducer, frame_);
}

SimWorld::UsAcquisition SimWorld::us_acquisition_near(double t_s) {
  std::lock_guard<std::mutex> lock(us_mu_);
  if (us_history_.empty()) return {frame_, this->t_s(), scene_.cam_from_surface(t_frames()).inverse() * cam_from_transducer_true()};
  while (us_history_.size() > 1 && std::abs(us_history_[1].t_s - t_s) <= std::abs(us_history_.front().t_s - t_s)) us_history_.pop_front();
  return us_history_.front();
}

cv::Mat SimWorld::ultrasound_image(const UsAcquisition& a) const { return us_->render(a.surface_from_transducer, a.frame); }

void SimWorld::render_at(double t_frames, const Eigen::Isometry3d& cam_from_transducer, StereoFrame& frame,
                         bool need_right) {
  overlay_->set_pose(cam_from_transducer);
  frame.t_s = t_frames / fps();
  if (need_right) {
    renderer_->render(t_frames, frame.left, frame.right);
  } else {
    renderer_->render_left(t_frames, frame.left);
    frame.right.release();
  }
}

cv::Mat SimWorld::ultrasound_image_at(double t_frames, const Eigen::Isometry3d& cam_from_transducer,
                                      std::uint64_t noise_seed) const {
  return us_->render(scene_.cam_from_surface(t_frames).inverse() * cam_from_transducer, noise_seed);
}

}  // namespace mcscan::live

#include <filesystem>

#include "mcscan/core/data_path.h"

namespace mcscan::live {

std::unique_ptr<SimWorld> make_sim_world(const SessionConfig& cfg) {
  SimWorldOptions wo;
  wo.scene = cfg.scene;
  wo.probe = ultrasound::read_probe(cfg.inputs.probe.empty() ? data_path("probes/linear_intraop.yaml") : cfg.inputs.probe);
  wo.marker = tracking::read_marker_pattern(cfg.inputs.marker.empty() ? data_path("markers/probe_dots.yaml") : cfg.inputs.marker);
  wo.psm_file = cfg.psm_file.empty() ? data_path("dvrk/PSM.json") : cfg.psm_file;
  wo.tool_file = cfg.tool_file.empty() ? data_path("dvrk/LARGE_NEEDLE_DRIVER_400006.json") : cfg.tool_file;
  auto w = std::make_unique<SimWorld>(wo);
  w->set_probe_visible(false);
  return w;
}

SimSetup make_sim_setup(const SessionConfig& cfg) {
  SimSetup s;
  s.world = make_sim_world(cfg);
  SimInputOptions o;
  o.roi_margin_px = cfg.roi_margin_px;
  o.hand_eye_error_mm = cfg.hand_eye_error_mm;
  o.hand_eye_error_deg = cfg.hand_eye_error_deg;
  o.seed = cfg.scene.seed;
  o.marker_file = cfg.inputs.marker.empty() ? data_path("markers/probe_dots.yaml") : cfg.inputs.marker;
  s.written = write_sim_inputs(*s.world, o, (std::filesystem::path(cfg.out_dir) / "inputs").string());
  SessionInputFiles files = s.written.files;
  // A target, seed or CT the user gave wins over the simulator's own.
  if (cfg.inputs.target.roi || cfg.inputs.target.point_px || cfg.inputs.target.point_cam) files.target = cfg.inputs.target;
  if (cfg.inputs.tumour_seed_cam) files.tumour_seed_cam = cfg.inputs.tumour_seed_cam;
  s.inputs = read_session_inputs(files);
  s.camera = std::make_unique<SimStereoSource>(*s.world, cfg.sim_clock == "wall");
  s.robot = std::make_unique<SimRobot>(*s.world);
  s.ultrasound = std::make_unique<SimUltrasoundSource>(*s.world);
  s.truth = std::make_unique<SimGroundTruth>(*s.world, s.written.tumour);
  return s;
}

}  // namespace mcscan::live
