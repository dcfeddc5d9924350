// The live session loop (see session.h). Real-time part: the per-frame cycle of phase 3
// (track -> Eq. (2)-(4) -> safety -> servo_cp); everything else is offline work around it.
#include "mcscan/live/session.h"

#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <yaml-cpp/yaml.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>
#include <map>
#include <optional>
#include <random>

#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/motion/online_update.h"
#include "mcscan/planning/lift.h"
#include "mcscan/planning/zigzag.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/ultrasound/ncc.h"
#include "mcscan/ultrasound/sequence.h"

namespace fs = std::filesystem;

namespace mcscan::live {

std::atomic<bool> g_stop_requested{false};

void SessionConfig::validate() const {
  scene.validate();
  auto known = [](const std::string& name, const std::vector<std::string>& names, const char* field) {
    for (const auto& n : names)
      if (n == name) return;
    std::string list;
    for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
    throw InvalidArgument(field, "unknown back-end '" + name + "' (this build has: " + list + ")");
  };
  known(robot, robot_backends(), "robot");
  known(camera, camera_backends(), "camera");
  known(ultrasound, ultrasound_backends(), "ultrasound");
  if (out_dir.empty()) throw InvalidArgument("out", "a session folder is required");
  auto pos = [](double v) { return std::isfinite(v) && v > 0; };
  if (!pos(learn_s) || learn_s > 120) throw InvalidArgument("learn_s", "must be in (0, 120] s");
  if (!(std::isfinite(stabilise_cycles) && stabilise_cycles >= 0 && stabilise_cycles <= 20))
    throw InvalidArgument("stabilise_cycles", "must be in [0, 20]");
  if (!pos(scan_speed_mm_s) || scan_speed_mm_s > 30) throw InvalidArgument("scan_speed_mm_s", "must be in (0, 30] mm/s");
  if (!pos(approach_s)) throw InvalidArgument("approach_s", "must be > 0");
  if (!(std::isfinite(settle_s) && settle_s >= 0)) throw InvalidArgument("settle_s", "must be >= 0");
  if (!(std::isfinite(hover_mm) && hover_mm >= 0 && hover_mm < 50)) throw InvalidArgument("hover_mm", "must be in [0, 50) mm");
  if (roi_margin_px < 0) throw InvalidArgument("roi_margin_px", "must be >= 0");
  if (!pos(max_scan_length_mm)) throw InvalidArgument("max_scan_length_mm", "must be > 0");
  if (!(std::isfinite(max_elevation_tilt_deg) && max_elevation_tilt_deg >= 0 && max_elevation_tilt_deg <= 90))
    throw InvalidArgument("max_elevation_tilt_deg", "must be in [0, 90] deg");
  if (!(std::isfinite(hand_eye_error_mm) && hand_eye_error_mm >= 0)) throw InvalidArgument("hand_eye_error_mm", "must be >= 0");
  if (!(std::isfinite(hand_eye_error_deg) && hand_eye_error_deg >= 0)) throw InvalidArgument("hand_eye_error_deg", "must be >= 0");
  if (!(std::isfinite(lookahead_frames) && lookahead_frames >= 0 && lookahead_frames < 25))
    throw InvalidArgument("lookahead_frames", "must be in [0, 25)");
  if (!(std::isfinite(line_spacing_mm) && line_spacing_mm >= 0)) throw InvalidArgument("line_spacing_mm", "must be >= 0");
  if (segmentation != "expert" && segmentation != "auto") throw InvalidArgument("segmentation", "must be 'expert' or 'auto'");
  safety.validate();
}

SessionConfig read_session_config(const std::string& path, SessionConfig c) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const std::exception& e) {
    throw FileError(path, std::string("cannot read session YAML: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(path, "expected a map of session settings");
  auto get = [&](const char* key, auto& value) {
    if (!root[key]) return;
    try {
      value = root[key].as<std::decay_t<decltype(value)>>();
    } catch (const std::exception&) {
      throw FileError(path, std::string("key '") + key + "' has the wrong type");
    }
  };
  static const std::vector<std::string> keys{
      "robot", "camera", "ultrasound", "compensation", "learn_s", "stabilise_cycles", "scan_speed_mm_s",
      "approach_s", "settle_s", "hover_mm", "roi_margin_px", "roi", "update_roi", "line_spacing_mm",
      "max_scan_length_mm", "max_elevation_tilt_deg", "hand_eye_error_mm", "hand_eye_error_deg", "lookahead_frames", "online_update",
      "probe_file", "marker_file", "psm_file", "tool_file", "save_stereo_video", "segmentation", "scene", "safety"};
  for (const auto& kv : root) {
    const std::string k = kv.first.as<std::string>();
    if (std::find(keys.begin(), keys.end(), k) == keys.end()) throw FileError(path, "unknown key '" + k + "'");
  }
  get("robot", c.robot);
  get("camera", c.camera);
  get("ultrasound", c.ultrasound);
  get("compensation", c.compensation);
  get("learn_s", c.learn_s);
  get("stabilise_cycles", c.stabilise_cycles);
  get("scan_speed_mm_s", c.scan_speed_mm_s);
  get("approach_s", c.approach_s);
  get("settle_s", c.settle_s);
  get("hover_mm", c.hover_mm);
  get("roi_margin_px", c.roi_margin_px);
  get("line_spacing_mm", c.line_spacing_mm);
  get("max_scan_length_mm", c.max_scan_length_mm);
  get("max_elevation_tilt_deg", c.max_elevation_tilt_deg);
  get("hand_eye_error_mm", c.hand_eye_error_mm);
  get("hand_eye_error_deg", c.hand_eye_error_deg);
  get("lookahead_frames", c.lookahead_frames);
  get("online_update", c.online_update);
  get("probe_file", c.probe_file);
  get("marker_file", c.marker_file);
  get("psm_file", c.psm_file);
  get("tool_file", c.tool_file);
  get("save_stereo_video", c.save_stereo_video);
  get("segmentation", c.segmentation);
  auto rect = [&](const char* key, std::optional<cv::Rect>& r) {
    if (!root[key]) return;
    std::vector<int> v;
    try {
      v = root[key].as<std::vector<int>>();
    } catch (const std::exception&) {
    }
    if (v.size() != 4 || v[2] <= 0 || v[3] <= 0) throw FileError(path, std::string("key '") + key + "' must be [x, y, w, h] with w, h > 0");
    r = cv::Rect(v[0], v[1], v[2], v[3]);
  };
  rect("roi", c.roi);
  rect("update_roi", c.update_roi);
  if (const YAML::Node s = root["scene"]) {
    try {
      if (s["name"]) {
        const sim::SceneName n = sim::parse_scene_name(s["name"].as<std::string>());
        c.scene.kind = n.kind;
        c.scene.variant = n.variant;
      }
      if (s["profile"]) c.scene.profile = s["profile"].as<int>();
      if (s["axis"]) c.scene.axis = sim::parse_axis(s["axis"].as<std::string>());
      if (s["seed"]) c.scene.seed = s["seed"].as<std::uint64_t>();
      if (s["noise"]) c.scene.image_noise_sigma = s["noise"].as<double>();
      if (s["period_jitter"]) c.scene.period_jitter = s["period_jitter"].as<double>();
      if (s["amplitude_jitter"]) c.scene.amplitude_jitter = s["amplitude_jitter"].as<double>();
      if (s["deformation_mm"]) c.scene.deformation_mm = s["deformation_mm"].as<double>();
    } catch (const YAML::Exception& e) {
      throw FileError(path, std::string("scene: ") + e.what());
    } catch (const InvalidArgument& e) {
      throw FileError(path, std::string("scene.") + e.what());
    }
  }
  if (const YAML::Node s = root["safety"]) {
    try {
      if (s["max_linear_speed_mm_s"]) c.safety.max_linear_speed_mm_s = s["max_linear_speed_mm_s"].as<double>();
      if (s["max_angular_speed_rad_s"]) c.safety.max_angular_speed_rad_s = s["max_angular_speed_rad_s"].as<double>();
      if (s["max_lost_frames"]) c.safety.max_lost_frames = s["max_lost_frames"].as<int>();
      if (s["watchdog_s"]) c.safety.watchdog_s = s["watchdog_s"].as<double>();
    } catch (const YAML::Exception& e) {
      throw FileError(path, std::string("safety: ") + e.what());
    }
  }
  return c;
}

std::string to_json(const SessionMetrics& m) {
  nlohmann::ordered_json j;
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr); };
  j["completed"] = m.completed;
  j["stopped_reason"] = m.stopped_reason;
  j["compensation"] = m.compensation;
  j["profile"] = m.profile;
  j["scene"] = m.scene;
  j["axis"] = m.axis;
  j["tau_frames"] = num(m.tau_frames);
  j["b_mm"] = num(m.b_mm);
  j["tau_gt_frames"] = num(m.tau_gt_frames);
  j["b_gt_mm"] = num(m.b_gt_mm);
  j["ncc_mean"] = num(m.ncc_mean);
  j["ncc_min"] = num(m.ncc_min);
  j["ncc_p05"] = num(m.ncc_p05);
  j["ncc_frames"] = m.ncc_frames;
  j["us_frames"] = m.us_frames;
  j["segmented_frames"] = m.segmented_frames;
  j["location_error_mm"] = m.location_error_mm >= 0 ? num(m.location_error_mm) : nullptr;
  j["diameter_error_mm"] = m.diameter_error_mm >= 0 ? num(m.diameter_error_mm) : nullptr;
  j["diameter_mm"] = num(m.diameter_mm);
  j["ct_diameter_mm"] = num(m.ct_diameter_mm);
  j["hausdorff_mm"] = m.hausdorff_mm >= 0 ? num(m.hausdorff_mm) : nullptr;
  j["dice"] = m.dice >= 0 ? num(m.dice) : nullptr;
  j["mesh_closed"] = m.mesh_closed;
  j["mesh_method"] = m.mesh_method;
  j["mesh_line"] = m.mesh_line;
  auto opt = [&](double v) { return v >= 0 ? num(v) : nlohmann::ordered_json(nullptr); };
  j["loft_location_error_mm"] = opt(m.loft_location_error_mm);
  j["loft_diameter_error_mm"] = opt(m.loft_diameter_error_mm);
  j["wrap_location_error_mm"] = opt(m.wrap_location_error_mm);
  j["wrap_diameter_error_mm"] = opt(m.wrap_diameter_error_mm);
  j["tracking_error_mm_rms"] = num(m.tracking_error_mm_rms);
  j["marker_lost_frames"] = m.marker_lost_frames;
  j["safety_holds"] = m.safety_holds;
  j["safety_clamps"] = m.safety_clamps;
  j["phase_update_rad"] = num(m.phase_update_rad);
  j["latency_p50_ms"] = num(m.latency_p50_ms);
  j["latency_p99_ms"] = num(m.latency_p99_ms);
  j["latency_max_ms"] = num(m.latency_max_ms);
  j["realtime_factor"] = num(m.realtime_factor);
  j["wall_s"] = num(m.wall_s);
  j["session_dir"] = m.session_dir;
  return j.dump(2);
}

namespace {

double now_s() {
  using namespace std::chrono;
  return duration<double>(steady_clock::now().time_since_epoch()).count();
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double idx = p * static_cast<double>(v.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(idx));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (idx - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

/// The planned marker goals as a path parametrised by arc length of the transducer positions.
class PathFollower {
 public:
  explicit PathFollower(const std::vector<planning::Waypoint>& wps) {
    for (const auto& w : wps) {
      const double s = goals_.empty() ? 0.0 : s_.back() + (w.cam_from_transducer_goal.translation() - last_).norm();
      goals_.push_back(w.cam_from_marker_goal);
      lines_.push_back(w.line);
      s_.push_back(s);
      last_ = w.cam_from_transducer_goal.translation();
    }
  }
  double length() const { return s_.empty() ? 0.0 : s_.back(); }
  Eigen::Isometry3d at(double s) const {
    if (s <= 0 || goals_.size() == 1) return goals_.front();
    if (s >= length()) return goals_.back();
    const auto it = std::upper_bound(s_.begin(), s_.end(), s);
    const std::size_t i = static_cast<std::size_t>(it - s_.begin());
    const double f = (s - s_[i - 1]) / std::max(1e-9, s_[i] - s_[i - 1]);
    return geometry::interpolate(goals_[i - 1], goals_[i], f);
  }
  /// The zig-zag line at arc length s (of the waypoint segment it lies on).
  int line_at(double s) const {
    if (s <= 0 || lines_.size() == 1) return lines_.front();
    if (s >= length()) return lines_.back();
    const auto it = std::upper_bound(s_.begin(), s_.end(), s);
    return lines_[static_cast<std::size_t>(it - s_.begin()) - 1];
  }

 private:
  std::vector<Eigen::Isometry3d> goals_;
  std::vector<int> lines_;
  std::vector<double> s_;
  Eigen::Vector3d last_ = Eigen::Vector3d::Zero();
};

/// Closed triangulated ellipsoid (the "CT" surface of a simulated tumour) in the camera frame.
reconstruction::Mesh ellipsoid_mesh(const sim::Tumour& t, const Eigen::Isometry3d& cam_from_surface, int stacks = 48, int slices = 96) {
  reconstruction::Mesh m;
  const Eigen::Isometry3d cam_from_tumour = cam_from_surface * t.surface_from_tumour;
  m.vertices.push_back(cam_from_tumour * Eigen::Vector3d(0, 0, t.radii_mm.z()));
  for (int i = 1; i < stacks; ++i) {
    const double th = M_PI * i / stacks;
    for (int j = 0; j < slices; ++j) {
      const double ph = 2 * M_PI * j / slices;
      m.vertices.push_back(cam_from_tumour * Eigen::Vector3d(t.radii_mm.x() * std::sin(th) * std::cos(ph),
                                                             t.radii_mm.y() * std::sin(th) * std::sin(ph),
                                                             t.radii_mm.z() * std::cos(th)));
    }
  }
  m.vertices.push_back(cam_from_tumour * Eigen::Vector3d(0, 0, -t.radii_mm.z()));
  const int south = static_cast<int>(m.vertices.size()) - 1;
  auto ring = [&](int i, int j) { return 1 + (i - 1) * slices + (j % slices); };
  for (int j = 0; j < slices; ++j) m.triangles.push_back({0, ring(1, j), ring(1, j + 1)});
  for (int i = 1; i + 1 < stacks; ++i)
    for (int j = 0; j < slices; ++j) {
      m.triangles.push_back({ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)});
      m.triangles.push_back({ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)});
    }
  for (int j = 0; j < slices; ++j) m.triangles.push_back({south, ring(stacks - 1, j + 1), ring(stacks - 1, j)});
  return m;
}

cv::Rect project_box(const io::StereoCalibration& calib, const std::vector<Eigen::Vector3d>& pts_cam) {
  std::vector<cv::Point3d> p;
  for (const auto& q : pts_cam) p.emplace_back(q.x(), q.y(), q.z());
  std::vector<cv::Point2d> px;
  cv::projectPoints(p, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
  return cv::boundingRect(std::vector<cv::Point2f>(px.begin(), px.end()));
}

/// Session log: the default logger writes to the terminal and session.log while the session runs.
class SessionLog {
 public:
  explicit SessionLog(const std::string& path) : previous_(spdlog::default_logger()) {
    auto file = std::make_shared<spdlog::sinks::basic_file_sink_mt>(path, true);
    std::vector<spdlog::sink_ptr> sinks = previous_->sinks();
    sinks.push_back(file);
    auto logger = std::make_shared<spdlog::logger>("session", sinks.begin(), sinks.end());
    logger->set_level(previous_->level());
    logger->flush_on(spdlog::level::info);
    spdlog::set_default_logger(logger);
  }
  ~SessionLog() { spdlog::set_default_logger(previous_); }

 private:
  std::shared_ptr<spdlog::logger> previous_;
};

void write_text(const fs::path& p, const std::string& text) {
  std::ofstream f(p);
  f << text << '\n';
  if (!f) throw FileError(p.string(), "cannot write");
}

ultrasound::FrameTransform ft(const Eigen::Isometry3d& t, bool valid = true) {
  ultrasound::FrameTransform f;
  f.matrix = t.matrix();
  f.valid = valid;
  return f;
}

}  // namespace

std::unique_ptr<SimWorld> make_sim_world(const SessionConfig& cfg) {
  SimWorldOptions wo;
  wo.scene = cfg.scene;
  wo.probe = ultrasound::read_probe(cfg.probe_file.empty() ? data_path("probes/linear_intraop.yaml") : cfg.probe_file);
  wo.marker = tracking::read_marker_pattern(cfg.marker_file.empty() ? data_path("markers/probe_dots.yaml") : cfg.marker_file);
  wo.psm_file = cfg.psm_file.empty() ? data_path("dvrk/PSM.json") : cfg.psm_file;
  wo.tool_file = cfg.tool_file.empty() ? data_path("dvrk/LARGE_NEEDLE_DRIVER_400006.json") : cfg.tool_file;
  return std::make_unique<SimWorld>(wo);
}

SessionMetrics run_session(const SessionConfig& cfg) {
  cfg.validate();
  std::unique_ptr<SimWorld> world = make_sim_world(cfg);
  SimStereoSource camera(*world);
  SimRobot robot(*world);
  SimUltrasoundSource us(*world);
  return run_session(cfg, *world, camera, robot, us);
}

SessionMetrics run_session(const SessionConfig& cfg, SimWorld& world, StereoSource& camera, Robot& robot,
                           UltrasoundSource& us) {
  cfg.validate();
  const fs::path out(cfg.out_dir);
  fs::create_directories(out);
  SessionLog log((out / "session.log").string());
  const double wall0 = now_s();
  SessionMetrics m;
  m.compensation = cfg.compensation;
  m.profile = cfg.scene.profile;
  m.scene = cfg.scene.scene_name();
  m.axis = sim::to_string(cfg.scene.axis);
  m.session_dir = fs::absolute(out).string();

  auto finish = [&](const std::string& reason) {
    m.stopped_reason = reason;
    m.wall_s = now_s() - wall0;
    write_text(out / "metrics.json", to_json(m));
    if (!reason.empty()) spdlog::warn("session stopped: {}", reason);
    return m;
  };
  spdlog::info("session: scene {} profile {} axis {} seed {}, compensation {}", m.scene, m.profile, m.axis,
               cfg.scene.seed, cfg.compensation ? "on" : "off");
  const io::StereoCalibration& calib = world.calibration();
  const double fps = camera.fps();
  m.tau_gt_frames = world.scene().truth().tau_frames;
  m.b_gt_mm = world.scene().truth().b_mm;

  // ---- phase 1: learn the motion, probe out of view (§2.1) ----
  world.set_probe_visible(false);
  const std::size_t learn_frames = static_cast<std::size_t>(std::lround(cfg.learn_s * fps));
  motion::MotionEstimator estimator(calib);
  std::unique_ptr<io::RecordingWriter> learn_video;
  if (cfg.save_stereo_video) {
    io::RecordingWriterOptions ro;
    ro.dir = (out / "learn").string();
    ro.fps = fps;
    ro.source = "mcscan live (learning phase, probe out of view)";
    learn_video = std::make_unique<io::RecordingWriter>(ro, calib);
  }
  std::vector<double> t_learn;
  std::vector<Eigen::Vector3d> d_learn;
  cv::Mat ref_left, ref_right, peak_left;
  double peak_mm = 0.0;
  {
    ProgressBar bar("1/5 learn");
    StereoFrame f;
    std::future<void> pending;
    for (std::size_t k = 0; k < learn_frames; ++k) {
      if (g_stop_requested) {
        if (pending.valid()) pending.wait();
        return finish("interrupted (SIGINT) while learning");
      }
      camera.grab(f, true);
      if (k == 0) {
        ref_left = f.left.clone();
        ref_right = f.right.clone();
        estimator.set_reference(f.left, f.right);
        t_learn.push_back(0.0);
        d_learn.push_back(Eigen::Vector3d::Zero());
      } else {
        // Pipelined: frame k is estimated on a worker while the camera delivers frame k+1 (as a
        // real camera does, free-running); one estimate at a time, in frame order.
        if (pending.valid()) pending.get();  // rethrows the worker's exception
        pending = std::async(std::launch::async, [&, left = f.left.clone(), right = f.right.clone(), index = f.index]() {
          const motion::FrameMotion fm = estimator.estimate(left, right);
          if (fm.valid) {
            t_learn.push_back(static_cast<double>(index));
            d_learn.push_back(fm.d_mm);
            // The frame farthest from the reference: the online-update region is checked to move.
            if (fm.d_mm.norm() > peak_mm) {
              peak_mm = fm.d_mm.norm();
              peak_left = left;
            }
          }
        });
      }
      if (learn_video) learn_video->write(f.left, f.right);
      bar.update(k + 1, learn_frames);
    }
    if (pending.valid()) pending.get();
    if (learn_video) learn_video->finish();
  }
  const motion::MotionFit mf = motion::fit_motion(t_learn, d_learn, fps);
  m.tau_frames = mf.fit.model.tau_frames;
  m.b_mm = mf.fit.model.b_mm;
  {
    nlohmann::ordered_json j;
    j["converged"] = mf.fit.converged;
    j["message"] = mf.fit.message;
    j["tau_frames"] = mf.fit.model.tau_frames;
    j["tau_s"] = mf.fit.model.tau_s();
    j["b_mm"] = mf.fit.model.b_mm;
    j["z0_mm"] = mf.fit.model.z0_mm;
    j["phi_rad"] = mf.fit.model.phi_rad;
    j["n"] = mf.fit.model.n;
    j["fps"] = fps;
    j["direction_cam"] = {mf.pca.direction_cam.x(), mf.pca.direction_cam.y(), mf.pca.direction_cam.z()};
    j["explained_variance"] = mf.pca.explained_variance;
    j["rms_residual_mm"] = mf.fit.rms_residual_mm;
    j["frames"] = t_learn.size();
    j["roi"] = {estimator.roi_raw().x, estimator.roi_raw().y, estimator.roi_raw().width, estimator.roi_raw().height};
    write_text(out / "model.json", j.dump(2));
  }
  if (!mf.fit.converged) return finish("motion model did not converge: " + mf.fit.message);
  spdlog::info("learned: tau {:.2f} frames ({:.2f} s), b {:.2f} mm (truth {:.0f} frames, {:.1f} mm)", m.tau_frames,
               mf.fit.model.tau_s(), m.b_mm, m.tau_gt_frames, m.b_gt_mm);

  // ---- phase 2: plan on the reference image (§2.2) ----
  // The target: the tumour seen nearest the image centre (the surgeon points the endoscope at it).
  const sim::Tumour* target = nullptr;
  {
    double best = 1e18;
    for (const auto& t : world.scene().tumours()) {
      const cv::Rect r = project_box(calib, {world.scene().cam_from_surface(0.0) * t.surface_from_tumour.translation()});
      const double d = std::hypot(r.x - calib.image_size.width / 2.0, r.y - calib.image_size.height / 2.0);
      if (d < best) {
        best = d;
        target = &t;
      }
    }
  }
  if (!target) return finish("the scene has no tumour to scan");
  const sim::Tumour& tumour = *target;
  cv::Rect roi;
  if (cfg.roi) {
    roi = *cfg.roi;
  } else {
    // The user's target region: the tumour's footprint on the reference image (from pre-operative
    // imaging), grown by the margin so that the sweep starts and ends beyond it.
    // The surface above the tumour (along the surface normal, where the probe will stand), not
    // the tumour's own projection: the camera looks at the tissue obliquely.
    std::vector<Eigen::Vector3d> pts;
    const Eigen::Isometry3d cam_from_surface0 = world.scene().cam_from_surface(0.0);
    for (int i = 0; i < 64; ++i) {
      const double a = 2 * M_PI * i / 64;
      for (const double e : {-1.0, 0.0, 1.0}) {
        const Eigen::Vector3d p_in_surface = tumour.surface_from_tumour *
            Eigen::Vector3d(tumour.radii_mm.x() * std::cos(a), tumour.radii_mm.y() * std::sin(a), e * tumour.radii_mm.z());
        pts.push_back(cam_from_surface0 * world.scene().surface_point(p_in_surface.x(), p_in_surface.y()));
      }
    }
    roi = project_box(calib, pts);
    // Grown along the scan direction (toward the image centre, see below) so that the sweep
    // starts and ends beyond the tumour; across it one line's footprint covers the tumour.
    const bool along_y = planning::lines_toward_centre(roi, calib.image_size) == planning::PlanOptions::LineAxis::ImageY;
    const int along = cfg.roi_margin_px, across = 4;
    const int gx = along_y ? across : along, gy = along_y ? along : across;
    roi.x -= gx;
    roi.y -= gy;
    roi.width += 2 * gx;
    roi.height += 2 * gy;
  }
  roi &= cv::Rect(0, 0, calib.image_size.width, calib.image_size.height);
  if (roi.area() <= 0) return finish("the target region lies outside the image");
  const cv::Mat points = planning::points_in_cam(calib, ref_left, ref_right, roi);
  planning::PlanOptions po;
  po.transducer_width_mm = world.probe().footprint_width_mm;
  po.line_spacing_mm = cfg.line_spacing_mm;
  po.press_mm = 2.0;  // pressed into the soft tissue for contact
  po.max_elevation_tilt_deg = cfg.max_elevation_tilt_deg;
  // Scan lines toward the image centre keep the probe (and its marker, which parallax pushes
  // outward) inside the view: lines along y when the region is off-centre mostly in x.
  po.lines_along = planning::lines_toward_centre(roi, calib.image_size);
  const Eigen::Isometry3d transducer_from_marker = world.probe().marker_from_transducer.inverse();
  // The marker must stay in view along the whole path (the servo loop runs on it): a waypoint
  // counts when every dot, at both ends of the breathing excursion, projects at least a dot
  // radius plus 6 px inside the left image, and the plate faces the camera within 70 deg.
  const std::vector<cv::Point3f> dots = world.marker().object_points();
  auto view_angle_deg = [](const planning::Waypoint& w) {
    const Eigen::Vector3d to_cam = -w.cam_from_marker_goal.translation().normalized();
    return std::acos(std::min(1.0, std::abs(w.cam_from_marker_goal.linear().col(2).dot(to_cam)))) * 180.0 / M_PI;
  };
  auto marker_in_view = [&](const planning::Waypoint& w) {
    // Seen at most 70 deg off its normal (a grid foreshortened further is often not detected).
    if (view_angle_deg(w) > 70.0) return false;
    std::vector<cv::Point3d> p;
    for (const double s : {0.0, 1.0, -1.0}) {
      const Eigen::Vector3d shift = s * mf.fit.model.b_mm * mf.pca.direction_cam;
      for (const auto& d : dots) {
        const Eigen::Vector3d q = w.cam_from_marker_goal * Eigen::Vector3d(d.x, d.y, d.z) + shift;
        if (q.z() <= 1.0) return false;
        p.emplace_back(q.x(), q.y(), q.z());
      }
    }
    std::vector<cv::Point2d> px;
    cv::projectPoints(p, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
    const double f = calib.M1.at<double>(0, 0);
    const double margin = 0.5 * world.marker().dot_diameter_mm * f / w.cam_from_marker_goal.translation().z() + 6.0;
    for (const auto& q : px)
      if (q.x < margin || q.y < margin || q.x > calib.image_size.width - 1 - margin || q.y > calib.image_size.height - 1 - margin)
        return false;
    return true;
  };
  auto cap_length = [&](planning::ScanPlan& p) {
    double len = 0;
    std::size_t keep = 1;
    for (; keep < p.waypoints.size(); ++keep) {
      len += (p.waypoints[keep].p_in_cam - p.waypoints[keep - 1].p_in_cam).norm();
      if (len > cfg.max_scan_length_mm) break;
    }
    p.waypoints.resize(std::min(keep, p.waypoints.size()));
  };
  // The path may start at any corner of the region: take the one whose (capped) path keeps the
  // marker in view longest from its start, ties to the corner nearest the image centre.
  planning::ScanPlan plan;
  std::size_t best_run = 0;
  double best_centre = 1e18;
  // Both ways round about the beam (the marker on either side), from each corner.
  for (const bool flip : {false, true})
  for (const cv::Point2d corner : {cv::Point2d(roi.x, roi.y), cv::Point2d(roi.x + roi.width - 1, roi.y),
                                   cv::Point2d(roi.x, roi.y + roi.height - 1), cv::Point2d(roi.x + roi.width - 1, roi.y + roi.height - 1)}) {
    planning::PlanOptions pf = po;
    pf.flip_lateral = flip;
    planning::ScanPlan p = planning::plan_zigzag(points, planning::rect_region(roi), corner, transducer_from_marker, pf);
    if (!p.ok) {
      if (!plan.ok) plan = p;  // keep the message
      continue;
    }
    cap_length(p);
    std::size_t run = 0;
    while (run < p.waypoints.size() && marker_in_view(p.waypoints[run])) ++run;
    const double centre = std::hypot(corner.x - calib.image_size.width / 2.0, corner.y - calib.image_size.height / 2.0);
    if (!plan.ok || run > best_run || (run == best_run && centre < best_centre)) {
      plan = std::move(p);
      best_run = run;
      best_centre = centre;
    }
  }
  if (!plan.ok) return finish("planning failed: " + plan.message);
  if (best_run < 2) return finish("planning failed: the probe's marker would leave the camera's view at the start of every path over the region");
  if (best_run < plan.waypoints.size()) {
    spdlog::warn("plan: the marker would leave the view after {} of {} waypoints; the scan ends there", best_run, plan.waypoints.size());
    plan.waypoints.resize(best_run);
  }
  plan.path_length_mm = planning::path_length_mm(plan.waypoints);
  write_text(out / "plan.json", planning::to_json(plan));
  cv::imwrite((out / "plan.png").string(), planning::draw_plan(ref_left, plan));
  const PathFollower path(plan.waypoints);
  double view_min = 180, view_max = 0;
  for (const auto& w : plan.waypoints) {
    view_min = std::min(view_min, view_angle_deg(w));
    view_max = std::max(view_max, view_angle_deg(w));
  }
  spdlog::info("plan: {} ({} waypoints kept, {:.1f} mm; the marker seen {:.0f}-{:.0f} deg off its normal)", plan.message,
               plan.waypoints.size(), path.length(), view_min, view_max);

  // ---- the controller ----
  control::ServoOptions so;
  so.ee_from_marker = world.ee_from_marker();
  so.marker_from_transducer = world.probe().marker_from_transducer;
  so.compensation = cfg.compensation;
  so.lookahead_frames = cfg.lookahead_frames;
  so.reference_frame = 0.0;
  std::optional<control::CompensationModel> cm;
  if (cfg.compensation) cm = control::CompensationModel{mf.fit.model, mf.pca.direction_cam};
  control::VisualServo servo(so, cm);

  // The hand-eye calibration known to the controller, with a seeded error.
  std::mt19937_64 rng(cfg.scene.seed * 7919 + 17);
  std::normal_distribution<double> nd(0.0, 1.0);
  const Eigen::Vector3d he_t = Eigen::Vector3d(nd(rng), nd(rng), nd(rng)).normalized() * cfg.hand_eye_error_mm;
  const Eigen::Vector3d he_r = Eigen::Vector3d(nd(rng), nd(rng), nd(rng)).normalized() * cfg.hand_eye_error_deg * M_PI / 180;
  const Eigen::Isometry3d base_from_cam_est = world.base_from_cam() * geometry::make_isometry(he_r, he_t);

  // Safety: the workspace box spans the parked pose and the planned path (base frame), grown by 30 mm.
  control::SafetyOptions sopt = cfg.safety;
  {
    Eigen::AlignedBox3d box;
    box.extend(robot.measured_cp().base_from_ee.translation());
    const Eigen::Isometry3d marker_from_ee = so.ee_from_marker.inverse();
    for (const auto& w : plan.waypoints) box.extend((base_from_cam_est * w.cam_from_marker_goal * marker_from_ee).translation());
    sopt.workspace_min_mm = box.min() - Eigen::Vector3d::Constant(30.0);
    sopt.workspace_max_mm = box.max() + Eigen::Vector3d::Constant(30.0);
  }
  control::SafetyFilter safety(sopt);
  tracking::TrackerOptions topt;
  topt.pattern = world.marker();
  tracking::MarkerTracker tracker(topt, {calib.M1, calib.D1});

  // Online phase update (§2.1): a textured tissue region away from the probe's path.
  std::optional<motion::OnlinePhaseUpdater> updater;
  std::vector<cv::Point2f> region_ref_px, region_px;
  std::vector<cv::Point3f> region_ref_3d;
  cv::Mat ref_grey;
  cv::cvtColor(ref_left, ref_grey, cv::COLOR_BGR2GRAY);
  if (cfg.compensation && cfg.online_update) {
    // Stereo depth of the reference frame (one band SGBM over the image, reused for every candidate).
    const cv::Mat scene_pts = planning::points_in_cam(calib, ref_left, ref_right, cv::Rect(0, 8, ref_left.cols, ref_left.rows - 16));
    cv::Rect ur;
    if (cfg.update_roi) {
      ur = *cfg.update_roi & cv::Rect(0, 0, ref_left.cols, ref_left.rows);
    } else {
      // Candidates on a coarse grid; keep the most textured one that the probe never covers.
      // The probe's image footprint over the path (its body, up to the marker plate, plus the
      // breathing excursion), as a mask.
      // The probe body's silhouette (convex hull of its projected box) at every waypoint, grown
      // by the breathing excursion plus 2 mm.
      cv::Mat covered = cv::Mat::zeros(ref_left.size(), CV_8U);
      const double f = calib.M1.at<double>(0, 0);
      int grow = 0;
      for (const auto& w : plan.waypoints) {
        std::vector<cv::Point3d> body;
        for (const double x : {-21.0, 21.0})
          for (const double y : {-7.0, 7.0})
            for (const double z : {0.0, -13.0}) {
              const Eigen::Vector3d p = w.cam_from_transducer_goal * Eigen::Vector3d(x, y, z);
              body.emplace_back(p.x(), p.y(), p.z());
            }
        std::vector<cv::Point2d> px;
        cv::projectPoints(body, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
        std::vector<cv::Point> pts_i, hull;
        for (const auto& q : px) pts_i.emplace_back(cvRound(q.x), cvRound(q.y));
        cv::convexHull(pts_i, hull);
        cv::fillConvexPoly(covered, hull, cv::Scalar(255));
        grow = std::max(grow, static_cast<int>(f * (mf.fit.model.b_mm + 2.0) / w.p_in_cam.z()));
      }
      cv::dilate(covered, covered, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * grow + 1, 2 * grow + 1)));
      // The region must move with the tissue: its features, tracked from the reference to the
      // learning frame farthest from it, move at least a third of the expected image motion.
      cv::Mat peak_grey;
      if (!peak_left.empty()) cv::cvtColor(peak_left, peak_grey, cv::COLOR_BGR2GRAY);
      auto moves_with_tissue = [&](const cv::Rect& c) {
        if (peak_grey.empty()) return false;
        std::vector<cv::Point2f> a, b;
        cv::Mat mask = cv::Mat::zeros(ref_grey.size(), CV_8U);
        mask(c).setTo(255);
        cv::goodFeaturesToTrack(ref_grey, a, 30, 0.01, 6, mask);
        if (a.size() < 8) return false;
        std::vector<uchar> st;
        std::vector<float> err;
        cv::calcOpticalFlowPyrLK(ref_grey, peak_grey, a, b, st, err, cv::Size(21, 21), 3);
        std::vector<double> d;
        for (std::size_t i = 0; i < a.size(); ++i)
          if (st[i]) d.push_back(cv::norm(b[i] - a[i]));
        if (d.size() < 8) return false;
        std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
        const cv::Vec3d p = scene_pts.at<cv::Vec3d>(c.y + c.height / 2, c.x + c.width / 2);
        const double z = std::isfinite(p[2]) ? p[2] : plan.waypoints.front().p_in_cam.z();
        return d[d.size() / 2] > f * peak_mm / z / 3.0;
      };
      double best = -1;
      const cv::Size cs(64, 64);
      for (int y = 8; y + cs.height < ref_left.rows - 8; y += 16)
        for (int x = 8; x + cs.width < ref_left.cols - 8; x += 16) {
          const cv::Rect c(cv::Point(x, y), cs);
          if (cv::countNonZero(covered(c)) > 0) continue;
          int valid = 0, samples = 0;
          for (int v = c.y; v < c.y + c.height; v += 8)
            for (int u = c.x; u < c.x + c.width; u += 8, ++samples) valid += std::isfinite(scene_pts.at<cv::Vec3d>(v, u)[2]);
          if (valid < 0.7 * samples) continue;
          const double score = motion::texture_score(ref_left(c));
          if (score > best && moves_with_tissue(c)) {
            best = score;
            ur = c;
          }
        }
    }
    if (ur.area() > 0) {
      const cv::Mat& pts = scene_pts;
      std::vector<cv::Point2f> corners;
      cv::Mat mask = cv::Mat::zeros(ref_grey.size(), CV_8U);
      mask(ur).setTo(255);
      cv::goodFeaturesToTrack(ref_grey, corners, 60, 0.01, 8, mask);
      for (const auto& c : corners) {
        const cv::Vec3d p = pts.at<cv::Vec3d>(cvRound(c.y), cvRound(c.x));
        if (!std::isfinite(p[2])) continue;
        region_ref_px.push_back(c);
        region_ref_3d.emplace_back(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2]));
      }
      region_px = region_ref_px;
      if (region_ref_px.size() >= 8) {
        updater.emplace(mf.fit.model, mf.pca.direction_cam, cv::Matx33d(calib.M1), calib.D1);
        spdlog::info("online phase update on region {}x{} at ({}, {}) with {} points", ur.width, ur.height, ur.x, ur.y, region_ref_px.size());
      } else {
        spdlog::warn("online phase update disabled: too few trackable points in the region");
      }
    } else {
      spdlog::warn("online phase update disabled: no textured tissue region clear of the probe");
    }
  }

  // ---- phase 3: approach, stabilise, scan; phase 4: record ----
  ultrasound::Sequence layout;
  layout.width = world.probe().width_px;
  layout.height = world.probe().height_px;
  layout.spacing_mm = Eigen::Vector3d(world.probe().spacing_u_mm(), world.probe().spacing_v_mm(), 1.0);
  layout.orientation = "MF";
  layout.header["BreathingModel"] = ultrasound::format_breathing_model(mf.fit.model);
  layout.header["ImageToTransducerTransform"] = geometry::format_matrix_row_major(world.probe().transducer_from_us_image().matrix());
  ultrasound::SequenceWriter stab_writer((out / "stabilise.mhd").string(), layout);
  ultrasound::SequenceWriter scan_writer((out / "scan.mhd").string(), layout);
  std::ofstream robot_log(out / "robot_log.csv");
  robot_log << "frame,t_s,phase,marker_found,reprojection_px,safety,ee_x,ee_y,ee_z,goal_x,goal_y,goal_z,cmd_x,cmd_y,cmd_z,"
               "true_transducer_err_mm,latency_ms\n";

  world.set_probe_visible(true);
  enum class Phase { Approach, Settle, Stabilise, Scan };
  auto phase_name = [](Phase p) {
    switch (p) {
      case Phase::Approach: return "approach";
      case Phase::Settle: return "settle";
      case Phase::Stabilise: return "stabilise";
      default: return "scan";
    }
  };
  const Eigen::Isometry3d ee_from_transducer = so.ee_from_marker * so.marker_from_transducer;
  const Eigen::Isometry3d start_pose = robot.measured_cp().base_from_ee;
  Eigen::Isometry3d hover = plan.waypoints.front().cam_from_transducer_goal;
  hover.translation() -= hover.linear().col(2) * cfg.hover_mm;
  const Eigen::Isometry3d base_from_ee_hover = base_from_cam_est * hover * ee_from_transducer.inverse();

  // The approach lasts until the arm is at the hover pose (at least approach_s, at most 15 s).
  const int approach_min_frames = std::max(1, static_cast<int>(std::lround(cfg.approach_s * fps)));
  const int approach_max_frames = static_cast<int>(std::lround(15.0 * fps));
  int approach_frames = approach_max_frames;
  const int settle_frames = static_cast<int>(std::lround(cfg.settle_s * fps));
  const int stab_frames = static_cast<int>(std::lround(cfg.stabilise_cycles * mf.fit.model.tau_frames));
  const int scan_frames = static_cast<int>(std::ceil(path.length() / cfg.scan_speed_mm_s * fps)) + 1;
  std::vector<double> latency_ms;
  std::vector<double> track_err;
  std::vector<std::size_t> scan_frame_ids;
  std::vector<Eigen::Isometry3d> scan_cam_from_marker;
  std::vector<bool> scan_pose_ok;
  std::vector<double> scan_t_frames;
  std::vector<int> scan_line;  // zig-zag line of each scan frame
  std::vector<Eigen::Isometry3d> scan_true_pose;
  std::vector<cv::Mat> scan_images;
  Eigen::Isometry3d last_candidate = start_pose;
  const double phi0 = mf.fit.model.phi_rad;
  int next_update = 0;
  std::string stop;
  {
    ProgressBar bar("3/5 approach+scan");
    StereoFrame f;
    for (int k = 0; k < approach_frames + settle_frames + stab_frames + scan_frames; ++k) {
      if (g_stop_requested) {
        stop = "interrupted (SIGINT) during the scan";
        break;
      }
      const Phase phase = k < approach_frames ? Phase::Approach
                          : k < approach_frames + settle_frames ? Phase::Settle
                          : k < approach_frames + settle_frames + stab_frames ? Phase::Stabilise
                                                                              : Phase::Scan;
      try {
      camera.grab(f, false);
      const double t_frames = static_cast<double>(f.index);
      const double c0 = now_s();
      // --- the real-time cycle: frame in -> command out ---
      tracking::MarkerDetection det;
      const RobotState rs = robot.measured_cp();
      Eigen::Isometry3d goal_ref = path.at(0.0);
      const double s_path = cfg.scan_speed_mm_s * (k - approach_frames - settle_frames - stab_frames) / fps;
      if (phase == Phase::Scan) goal_ref = path.at(s_path);
      Eigen::Isometry3d candidate;
      bool marker_ok = true;
      if (phase == Phase::Approach) {
        // Kinematic approach through the hand-eye estimate (the marker may not be in view yet),
        // speed-limited by the safety filter; done when the arm has arrived.
        candidate = geometry::interpolate(start_pose, base_from_ee_hover, std::min(1.0, static_cast<double>(k + 1) / approach_min_frames));
        const geometry::PoseError pe = geometry::pose_error(rs.base_from_ee, base_from_ee_hover);
        if (k + 1 >= approach_min_frames && pe.translation_mm < 0.5 && pe.rotation_deg < 0.5) approach_frames = k + 1;
        if (k + 1 == approach_max_frames && approach_frames == approach_max_frames) {
          stop = "the arm did not reach the hover pose above the first waypoint (" + std::to_string(pe.translation_mm) +
                 " mm, " + std::to_string(pe.rotation_deg) + " deg away)";
          break;
        }
      } else {
        det = tracker.track(f.left);
        marker_ok = det.found;
        if (k == approach_frames) {
          cv::imwrite((out / "first_view.png").string(), f.left);  // the probe arriving
          const geometry::PoseError pe = geometry::pose_error(world.cam_from_transducer_true(), hover);
          spdlog::info("approach done: transducer {:.2f} mm / {:.2f} deg from the hover pose", pe.translation_mm, pe.rotation_deg);
        }
        if (det.found) {
          const control::ServoOutput so_out = servo.compute({rs.base_from_ee, det.cam_from_marker, goal_ref, t_frames});
          candidate = so_out.base_from_ee_goal;
          last_candidate = candidate;
        } else {
          candidate = last_candidate;  // hold the last goal; the safety filter stops after a few frames
          if (m.marker_lost_frames++ == 0) {
            cv::imwrite((out / "marker_lost.png").string(), f.left);  // the first frame without the marker
            spdlog::warn("marker lost at frame {} ({}): {}", f.index, phase_name(phase), det.message);
          }
        }
      }
      const control::SafetyDecision dec = safety.filter({candidate, rs.base_from_ee, f.t_s, rs.t_s, marker_ok});
      if (dec.send) robot.servo_cp(dec.command);
      if (dec.action == control::SafetyAction::Hold) ++m.safety_holds;
      if (dec.action == control::SafetyAction::Clamped) ++m.safety_clamps;
      if (phase == Phase::Approach) last_candidate = dec.command;
      const double lat = (now_s() - c0) * 1e3;
      if (phase != Phase::Approach) latency_ms.push_back(lat);
      // --- end of the real-time cycle ---

      // Online phase update: track the region (LK from the reference image) and refit phi.
      if (updater && phase != Phase::Approach) {
        cv::Mat grey;
        cv::cvtColor(f.left, grey, cv::COLOR_BGR2GRAY);
        std::vector<uchar> st;
        std::vector<float> err;
        std::vector<cv::Point2f> now = region_px;
        cv::calcOpticalFlowPyrLK(ref_grey, grey, region_ref_px, now, st, err, cv::Size(21, 21), 3,
                                 cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 20, 0.01),
                                 cv::OPTFLOW_USE_INITIAL_FLOW);
        std::vector<cv::Point2f> ip;
        std::vector<cv::Point3f> op;
        for (std::size_t i = 0; i < st.size(); ++i)
          if (st[i]) {
            ip.push_back(now[i]);
            op.push_back(region_ref_3d[i]);
            region_px[i] = now[i];
          }
        if (ip.size() >= 6) updater->add_frame(t_frames, ip, op);
        if (k >= next_update && updater->window_size() > 0) {
          next_update = k + static_cast<int>(mf.fit.model.tau_frames / 2);
          const motion::PhaseUpdate pu = updater->update();
          if (pu.converged) {
            servo.set_model(pu.model);
            m.phase_update_rad = pu.phi_after_rad - phi0;
          }
        }
      }

      // Ground truth: where the transducer should be (the goal carried by the true tissue motion).
      const Eigen::Isometry3d cam_from_transducer_true = world.cam_from_transducer_true();
      Eigen::Isometry3d want = goal_ref * so.marker_from_transducer;
      want.translation() += world.scene().displacement_in_cam(t_frames);
      const double terr = (cam_from_transducer_true.translation() - want.translation()).norm();
      if (phase == Phase::Scan || phase == Phase::Stabilise) track_err.push_back(terr);

      // Record the ultrasound frame with its poses.
      if (phase == Phase::Stabilise || phase == Phase::Scan) {
        UltrasoundFrame uf;
        us.grab(uf);
        ultrasound::SequenceFrame sf;
        sf.image = uf.image;
        sf.timestamp_s = f.t_s;
        sf.transforms["MarkerToCamera"] = ft(det.found ? det.cam_from_marker : Eigen::Isometry3d::Identity(), det.found);
        sf.transforms["EeToBase"] = ft(rs.base_from_ee);
        sf.transforms["TrueTransducerToCamera"] = ft(cam_from_transducer_true);
        sf.fields["TissueOffset"] = std::to_string(world.scene().offset_mm(t_frames));
        sf.fields["FrameTime"] = std::to_string(t_frames);
        if (phase == Phase::Stabilise) {
          stab_writer.append(sf);
        } else {
          scan_writer.append(sf);
          scan_images.push_back(uf.image);
          scan_cam_from_marker.push_back(det.cam_from_marker);
          scan_pose_ok.push_back(det.found);
          scan_t_frames.push_back(t_frames);
          scan_line.push_back(path.line_at(s_path));
          scan_true_pose.push_back(cam_from_transducer_true);
        }
      }
      const Eigen::Vector3d e = rs.base_from_ee.translation(), g = candidate.translation(), c = dec.command.translation();
      robot_log << f.index << ',' << f.t_s << ',' << phase_name(phase) << ',' << (phase == Phase::Approach ? -1 : int(marker_ok)) << ','
                << det.reprojection_rms_px << ',' << control::to_string(dec.action) << ',' << e.x() << ',' << e.y() << ',' << e.z() << ','
                << g.x() << ',' << g.y() << ',' << g.z() << ',' << c.x() << ',' << c.y() << ',' << c.z() << ',' << terr << ',' << lat << '\n';
      if (k % 25 == 0) robot_log.flush();
      bar.update(static_cast<std::size_t>(k + 1), static_cast<std::size_t>(approach_frames + settle_frames + stab_frames + scan_frames), phase_name(phase));
      } catch (const std::exception& e) {
        // Nothing from a failed cycle reaches the robot: hold and stop safely.
        robot.hold();
        stop = std::string("error in the control loop: ") + e.what();
        break;
      }
    }
  }
  robot.hold();
  robot_log.flush();
  stab_writer.close();
  scan_writer.close();
  m.latency_p50_ms = percentile(latency_ms, 0.5);
  m.latency_p99_ms = percentile(latency_ms, 0.99);
  m.latency_max_ms = latency_ms.empty() ? 0.0 : *std::max_element(latency_ms.begin(), latency_ms.end());
  double se = 0;
  for (const double e : track_err) se += e * e;
  m.tracking_error_mm_rms = track_err.empty() ? 0 : std::sqrt(se / static_cast<double>(track_err.size()));
  m.us_frames = stab_writer.frames_written() + scan_writer.frames_written();
  const double sim_s = world.t_s();
  auto set_rt = [&] { m.realtime_factor = sim_s / std::max(1e-9, now_s() - wall0); };
  set_rt();
  // PLUS / 3D Slicer files of both sweeps.
  for (const char* name : {"stabilise", "scan"}) {
    const ultrasound::Sequence seq = ultrasound::read_sequence((out / (std::string(name) + ".mhd")).string());
    if (!seq.frames.empty()) ultrasound::write_sequence((out / (std::string(name) + ".igs.mha")).string(), seq);
  }
  if (!stop.empty()) return finish(stop);

  // NCC of the stabilisation frames against the exhale frame (paper §3, Fig. 4).
  {
    const ultrasound::Sequence seq = ultrasound::read_sequence((out / "stabilise.igs.mha").string());
    ultrasound::NccOptions no;
    no.reference = ultrasound::parse_reference("exhale");
    no.model = servo.model() ? servo.model()->model : mf.fit.model;
    const ultrasound::NccResult r = ultrasound::compute_ncc(seq, no);
    m.ncc_mean = r.summary.mean;
    m.ncc_min = r.summary.min;
    m.ncc_p05 = r.summary.p05;
    m.ncc_frames = r.summary.frames;
  }

  // ---- phase 5: segment, mesh, compare (§2.3) ----
  if (scan_images.size() < 3) return finish("too few scan frames to reconstruct");
  reconstruction::Contours contours;
  {
    contours.width = layout.width;
    contours.height = layout.height;
    if (cfg.segmentation == "expert") {
      // The stand-in for the paper's manual segmentation: the tumour's cross-section with the
      // true image plane, traced on the pixel grid (as an annotator would trace it).
      contours.method = "expert (simulated manual segmentation)";
      for (std::size_t i = 0; i < scan_images.size(); ++i) {
        const Eigen::Isometry3d tumour_from_transducer =
            (world.scene().cam_from_surface(scan_t_frames[i]) * tumour.surface_from_tumour).inverse() * scan_true_pose[i];
        const Eigen::Matrix4d a = world.probe().transducer_from_us_image().matrix();
        // p_in_tumour(u, v) = o + u du + v dv, scaled by the radii.
        const Eigen::Vector3d inv_r = tumour.radii_mm.cwiseInverse();
        const Eigen::Vector3d o = (tumour_from_transducer * Eigen::Vector3d(a.block<3, 1>(0, 3))).cwiseProduct(inv_r);
        const Eigen::Vector3d du = (tumour_from_transducer.linear() * a.block<3, 1>(0, 0)).cwiseProduct(inv_r);
        const Eigen::Vector3d dv = (tumour_from_transducer.linear() * a.block<3, 1>(0, 1)).cwiseProduct(inv_r);
        cv::Mat mask(layout.height, layout.width, CV_8U);
        for (int v = 0; v < mask.rows; ++v) {
          uchar* row = mask.ptr<uchar>(v);
          for (int u = 0; u < mask.cols; ++u) row[u] = (o + u * du + v * dv).squaredNorm() <= 1.0 ? 255 : 0;
        }
        reconstruction::FrameContour fc;
        fc.frame = i;
        if (cv::countNonZero(mask) >= 30) {
          fc.points_px = reconstruction::outer_contour(mask);
          fc.found = fc.points_px.size() >= 3;
        }
        if (!fc.found) fc.message = "the tumour is not in this frame";
        contours.frames.push_back(std::move(fc));
      }
    } else {
      // Seed: the tumour centre (known from pre-operative imaging, as a user's click) in the
      // frame whose image plane passes nearest to it; segment_sweep tracks it from there toward
      // both ends of the sweep.
      std::size_t seed_frame = 0;
      double nearest = 1e18;
      Eigen::Vector3d c_in_d = Eigen::Vector3d::Zero();
      for (std::size_t i = 0; i < scan_images.size(); ++i) {
        const Eigen::Vector3d c = scan_true_pose[i].inverse() *
                                  (world.scene().cam_from_surface(scan_t_frames[i]) * tumour.surface_from_tumour.translation());
        if (std::abs(c.y()) < nearest) {
          nearest = std::abs(c.y());
          seed_frame = i;
          c_in_d = c;
        }
      }
      const geometry::UsPixel seed = world.probe().transducer_from_us_image().pixel_of(c_in_d);
      reconstruction::AutoSegmentOptions ao;
      ao.polarity = tumour.echogenicity > 1 ? reconstruction::AutoSegmentOptions::Polarity::bright
                                            : reconstruction::AutoSegmentOptions::Polarity::dark;
      const Eigen::Vector2d seed_px(std::clamp(seed.u, 0.0, layout.width - 1.0), std::clamp(seed.v, 0.0, layout.height - 1.0));
      contours.method = "auto";
      contours.frames = reconstruction::segment_sweep(scan_images, seed_frame, seed_px, ao);
    }
    reconstruction::write_contours_json((out / "contours.json").string(), contours);
    m.segmented_frames = contours.found_count();
  }
  // Contours to the camera frame with the tracked marker poses, then back to the reference
  // (exhale) tissue position with the learned motion: p_ref = p - (x_t - x_0).
  // A zig-zag crosses the tumour once per line: mesh the slices of the line with the most of
  // them (a loft needs one monotonic sweep; lines overlap, they do not add to one another).
  std::map<int, std::size_t> per_line;
  for (const auto& fc : contours.frames)
    if (fc.found && scan_pose_ok[fc.frame]) ++per_line[scan_line[fc.frame]];
  int mesh_line = -1;
  std::size_t most = 0;
  for (const auto& [line, n] : per_line)
    if (n > most) {
      most = n;
      mesh_line = line;
    }
  if (per_line.size() > 1) spdlog::info("reconstruct: the tumour is crossed by {} lines; meshing line {} ({} slices)", per_line.size(), mesh_line, most);
  m.mesh_line = mesh_line;
  reconstruction::SweepSlices sweep;
  const geometry::TransducerFromUsImage t_from_u = world.probe().transducer_from_us_image();
  const motion::BreathingModel final_model = servo.model() ? servo.model()->model : mf.fit.model;
  const control::CompensationModel comp{final_model, mf.pca.direction_cam};
  for (const auto& fc : contours.frames) {
    if (!fc.found || !scan_pose_ok[fc.frame] || scan_line[fc.frame] != mesh_line) continue;
    const double t = scan_t_frames[fc.frame];
    const Eigen::Vector3d back_to_ref = comp.tissue_offset_in_cam(t) - comp.tissue_offset_in_cam(0.0);
    reconstruction::Contour3d c;
    for (const auto& p : fc.points_px)
      c.push_back(scan_cam_from_marker[fc.frame] * (so.marker_from_transducer * (t_from_u * geometry::UsPixel{p.x(), p.y()})) - back_to_ref);
    sweep.slices.push_back(std::move(c));
    sweep.frames.push_back(fc.frame);
  }
  if (sweep.slices.size() < 3) return finish("segmentation found the tumour in only " + std::to_string(sweep.slices.size()) + " frames");
  // Both meshes (Table 2 reports them side by side): the paper's loft, and the CGAL alpha wrap.
  const reconstruction::Mesh ct = ellipsoid_mesh(tumour, world.scene().cam_from_surface(0.0));
  reconstruction::write_mesh((out / "ct_tumour.stl").string(), ct);
  std::optional<reconstruction::CompareResult> loft_cr, wrap_cr;
  std::optional<reconstruction::Mesh> loft_mesh, wrap_mesh;
  for (const auto method : {reconstruction::MeshMethod::loft, reconstruction::MeshMethod::wrap}) {
    const bool loft = method == reconstruction::MeshMethod::loft;
    try {
      reconstruction::MeshReport r = reconstruction::reconstruct_mesh(sweep, method);
      reconstruction::write_mesh((out / (loft ? "tumour_loft.stl" : "tumour_wrap.stl")).string(), r.mesh);
      const reconstruction::CompareResult c = reconstruction::compare(r.mesh, ct);
      write_text(out / (loft ? "compare_loft.json" : "compare_wrap.json"), reconstruction::to_json(c));
      (loft ? loft_cr : wrap_cr) = c;
      (loft ? loft_mesh : wrap_mesh) = std::move(r.mesh);
      (loft ? m.loft_location_error_mm : m.wrap_location_error_mm) = c.location_error_mm;
      if (c.diameter_error_mm) (loft ? m.loft_diameter_error_mm : m.wrap_diameter_error_mm) = *c.diameter_error_mm;
    } catch (const Error& e) {
      spdlog::warn("{} mesh failed: {}", loft ? "loft" : "alpha-wrap", e.what());
    }
  }
  if (!loft_cr && !wrap_cr) return finish("neither the loft nor the alpha wrap gave a mesh");
  // The loft (the paper's method) unless it failed or folded through itself; then the wrap.
  const bool use_loft = loft_cr && (loft_cr->diameter_mm || !wrap_cr);
  if (loft_cr && !use_loft) spdlog::warn("the loft has no valid volume ({}); reporting the alpha wrap", loft_cr->self_intersecting ? "self-intersecting" : "open");
  m.mesh_method = use_loft ? "loft" : "wrap";
  const reconstruction::CompareResult& cr = use_loft ? *loft_cr : *wrap_cr;
  reconstruction::write_mesh((out / "tumour.stl").string(), use_loft ? *loft_mesh : *wrap_mesh);
  write_text(out / "compare.json", reconstruction::to_json(cr));
  m.mesh_closed = cr.closed;
  m.location_error_mm = cr.location_error_mm;
  if (cr.diameter_error_mm) m.diameter_error_mm = *cr.diameter_error_mm;
  if (cr.diameter_mm) m.diameter_mm = *cr.diameter_mm;
  if (cr.ct_diameter_mm) m.ct_diameter_mm = *cr.ct_diameter_mm;
  m.hausdorff_mm = cr.hausdorff_mm;
  if (cr.dice) m.dice = *cr.dice;
  m.completed = true;
  return finish("");
}

}  // namespace mcscan::live
