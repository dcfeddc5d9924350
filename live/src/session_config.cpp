// Session settings: validation (with the allowed range in every error), the session YAML, metrics JSON.
#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/io/yaml_fields.h"
#include "mcscan/live/backends.h"
#include "mcscan/live/session.h"

namespace fs = std::filesystem;

namespace mcscan::live {

namespace {

void in_range(double v, double lo, double hi, const char* field, const char* unit, bool lo_open = false) {
  const bool ok = std::isfinite(v) && (lo_open ? v > lo : v >= lo) && v <= hi;
  if (!ok)
    throw InvalidArgument(field, "must be in " + std::string(lo_open ? "(" : "[") + std::to_string(lo) + ", " +
                                     std::to_string(hi) + "] " + unit + " (got " + fmt::format("{}", v) + ")");  // 1e-06, not 0.000001
}

std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& n : v) s += (s.empty() ? "" : ", ") + n;
  return s;
}

}  // namespace

void SupervisorOptions::validate() const {
  in_range(robot_watchdog_s, 0.001, 1.0, "safety.watchdog_s", "s");
  in_range(camera_timeout_s, 0.04, 10.0, "safety.camera_timeout_s", "s");
  in_range(camera_hold_s, 0.02, 10.0, "safety.camera_hold_s", "s");
  in_range(marker_lost_stop_s, 0.04, 30.0, "safety.marker_lost_stop_s", "s");
  in_range(max_servo_error_mm, 0.0, 100.0, "safety.max_servo_error_mm", "mm", true);
  in_range(max_measurement_skew_s, 0.001, 1.0, "safety.max_measurement_skew_s", "s");
}

void SessionConfig::validate() const {
  scene.validate();
  auto known = [](const std::string& name, const std::vector<std::string>& names, const char* field) {
    if (std::find(names.begin(), names.end(), name) == names.end())
      throw InvalidArgument(field, "unknown back-end '" + name + "' (this build has: " + joined(names) + ")");
  };
  known(robot, robot_backends(), "robot");
  known(camera, camera_backends(), "camera");
  known(ultrasound, ultrasound_backends(), "ultrasound");
  if (out_dir.empty()) throw InvalidArgument("out", "a session folder is required");
  in_range(learn_s, 0.0, 120.0, "learn_s", "s", true);
  in_range(learn_cycles, 0.0, 10.0, "learn_cycles", "cycles (0: learn exactly learn_s)");
  in_range(learn_max_s, 0.0, 300.0, "learn_max_s", "s (learning stops at max(learn_s, learn_max_s))", true);
  if (online_update_mode != "phase" && online_update_mode != "adaptive")
    throw InvalidArgument("online_update_mode", "must be 'phase' (the paper's) or 'adaptive' (got '" + online_update_mode + "')");
  if (tissue_feedback != "model" && tissue_feedback != "measured" && tissue_feedback != "truth")
    throw InvalidArgument("tissue_feedback", "must be 'model' (the paper's), 'measured' or 'truth' (simulator only) (got '" + tissue_feedback + "')");
  if (tissue_feedback == "truth" && robot != "sim")
    throw InvalidArgument("tissue_feedback", "'truth' needs the simulator (the true tissue trajectory)");
  if (tissue_feedback_frames < 1 || tissue_feedback_frames > 25)
    throw InvalidArgument("tissue_feedback_frames", "must be in [1, 25] frames (got " + std::to_string(tissue_feedback_frames) + ")");
  if (!(tissue_feedback_gate_mm > 0 && tissue_feedback_gate_mm <= 5))
    throw InvalidArgument("tissue_feedback_gate_mm", "must be in (0, 5] mm (got " + std::to_string(tissue_feedback_gate_mm) + ")");
  in_range(stabilise_cycles, 0.0, 20.0, "stabilise_cycles", "cycles");
  in_range(scan_speed_mm_s, 0.0, 30.0, "scan_speed_mm_s", "mm/s", true);
  in_range(approach_s, 0.0, 60.0, "approach_s", "s", true);
  in_range(settle_s, 0.0, 30.0, "settle_s", "s");
  in_range(hover_mm, 0.0, 49.9, "hover_mm", "mm");
  if (roi_margin_px < 0 || roi_margin_px > 400) throw InvalidArgument("roi_margin_px", "must be in [0, 400] px");
  in_range(max_scan_length_mm, 0.0, 500.0, "max_scan_length_mm", "mm", true);
  in_range(max_elevation_tilt_deg, 0.0, 90.0, "max_elevation_tilt_deg", "deg");
  in_range(hand_eye_error_mm, 0.0, 50.0, "hand_eye_error_mm", "mm");
  in_range(hand_eye_error_deg, 0.0, 30.0, "hand_eye_error_deg", "deg");
  in_range(lookahead_frames, 0.0, 24.99, "lookahead_frames", "frames");
  in_range(line_spacing_mm, 0.0, 50.0, "line_spacing_mm", "mm");
  in_range(servo_rate_hz, 0.0, 1000.0, "servo_rate_hz", "Hz (0: one goal per camera frame)");
  const int sims = (robot == "sim") + (camera == "sim") + (ultrasound == "sim");
  if (sims != 0 && sims != 3)
    throw InvalidArgument("robot", "the simulator's back-ends run together (robot, camera and ultrasound all 'sim'); serve the "
                                   "simulator with 'mcscan serve sim-dvrk' to use it with the hardware back-ends");
  if (hardware.dry_run && robot != "crtk") throw InvalidArgument("dry_run", "a dry run is for the crtk robot (the simulator needs none)");
  if (servo_rate_hz > 0 && robot == "sim")
    throw InvalidArgument("servo_rate_hz", "the in-process simulator steps its arm once per camera frame; interpolated goals need "
                                           "a real-time arm (a dVRK, or 'mcscan serve sim-dvrk')");
  if (segmentation != "expert" && segmentation != "auto") throw InvalidArgument("segmentation", "must be 'expert' or 'auto'");
  if (sim_clock != "free" && sim_clock != "wall") throw InvalidArgument("sim_clock", "must be 'free' or 'wall'");
  safety.validate();
  in_range(safety.max_linear_speed_mm_s, 0.0, 100.0, "safety.max_linear_speed_mm_s", "mm/s", true);
  in_range(safety.max_angular_speed_rad_s, 0.0, 3.0, "safety.max_angular_speed_rad_s", "rad/s", true);
  if (safety.max_lost_frames < 0 || safety.max_lost_frames > 250)
    throw InvalidArgument("safety.max_lost_frames", "must be in [0, 250] frames (got " + std::to_string(safety.max_lost_frames) + ")");
  supervisor.validate();
  if (robot != "sim" || camera != "sim" || ultrasound != "sim") {
    // The ros camera has its camera_info, a replayed bag its camera_info and a replayed folder its
    // recording.yaml; a capture device has none.
    if (inputs.calibration.empty() && camera != "ros" && camera != "replay")
      throw InvalidArgument("calibration", "a stereo calibration file is required with the '" + camera + "' camera");
    if (inputs.hand_eye.empty()) throw InvalidArgument("hand_eye", "a hand-eye calibration file is required with real back-ends");
  }
  if (!inputs.empty() || inputs.target.roi || inputs.target.point_px || inputs.target.point_cam) inputs.target.validate();
  if (segmentation == "expert" && (robot != "sim" || camera != "sim" || ultrasound != "sim"))
    throw InvalidArgument("segmentation", "'expert' needs the simulator's ground truth; use 'auto' on real back-ends");
}

void apply_keep(SessionConfig& c, const std::string& list, const std::string& field) {
  c.save_stereo_video = c.keep_stabilise = c.keep_pictures = false;
  std::size_t p = 0;
  while (p <= list.size()) {
    const std::size_t q = std::min(list.find(',', p), list.size());
    const std::string item = list.substr(p, q - p);
    if (item == "learn-video" || item == "learn_video") c.save_stereo_video = true;
    else if (item == "stabilise" || item == "stabilize") c.keep_stabilise = true;
    else if (item == "pictures") c.keep_pictures = true;
    else if (item == "all") c.save_stereo_video = c.keep_stabilise = c.keep_pictures = true;
    else if (item != "none" && !(item.empty() && list.empty()))
      throw InvalidArgument(field, "'" + item + "' is not one of learn-video, stabilise, pictures, all, none");
    p = q + 1;
  }
}

SessionConfig read_session_config(const std::string& path, SessionConfig c) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const std::exception& e) {
    throw FileError(path, std::string("cannot read session YAML: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(path, "expected a map of session settings");
  const fs::path base = fs::absolute(fs::path(path)).parent_path();
  const io::YamlFields fields(path);
  auto check_keys = [&](const YAML::Node& n, const std::vector<std::string>& keys, const std::string& where) {
    fields.check_keys(n, keys, where);
  };
  auto get = [&](const YAML::Node& n, const char* key, auto& value, const std::string& where = "") {
    fields.get(n, key, value, where);
  };
  auto file = [&](const YAML::Node& n, const char* key, std::string& value, const std::string& where = "") {
    std::string v;
    get(n, key, v, where);
    if (!v.empty()) value = fs::path(v).is_absolute() ? v : (base / v).string();
  };
  auto vec = [&](const YAML::Node& n, const char* key, std::size_t size, const std::string& where) {
    std::vector<double> v;
    try {
      v = n[key].as<std::vector<double>>();
    } catch (const std::exception&) {
    }
    if (v.size() != size || !std::all_of(v.begin(), v.end(), [](double x) { return std::isfinite(x); }))
      throw FileError(path, "key '" + where + key + "' must be a list of " + std::to_string(size) + " finite numbers");
    return v;
  };
  auto rect = [&](const YAML::Node& n, const char* key, const std::string& where) {
    const std::vector<double> v = vec(n, key, 4, where);
    if (v[2] <= 0 || v[3] <= 0) throw FileError(path, "key '" + where + key + "' must be [x, y, w, h] with w, h > 0");
    return cv::Rect(static_cast<int>(v[0]), static_cast<int>(v[1]), static_cast<int>(v[2]), static_cast<int>(v[3]));
  };
  check_keys(root,
             {"robot", "camera", "ultrasound", "compensation", "learn_s", "learn_cycles", "learn_max_s", "stabilise_cycles", "scan_speed_mm_s", "approach_s",
              "settle_s", "hover_mm", "roi_margin_px", "roi", "update_roi", "line_spacing_mm", "max_scan_length_mm",
              "max_elevation_tilt_deg", "hand_eye_error_mm", "hand_eye_error_deg", "lookahead_frames", "online_update", "online_update_mode", "tissue_feedback", "tissue_feedback_frames", "tissue_feedback_gate_mm",
              "servo_rate_hz", "sim_clock", "calibration", "hand_eye", "probe", "marker", "probe_file", "marker_file", "target",
              "ct", "tumour_seed_cam", "tumour_echo", "hardware", "psm_file", "tool_file", "save_stereo_video", "keep", "segmentation", "scene", "safety"},
             "");
  get(root, "robot", c.robot);
  get(root, "camera", c.camera);
  get(root, "ultrasound", c.ultrasound);
  get(root, "compensation", c.compensation);
  get(root, "learn_s", c.learn_s);
  get(root, "learn_cycles", c.learn_cycles);
  get(root, "learn_max_s", c.learn_max_s);
  get(root, "stabilise_cycles", c.stabilise_cycles);
  get(root, "scan_speed_mm_s", c.scan_speed_mm_s);
  get(root, "approach_s", c.approach_s);
  get(root, "settle_s", c.settle_s);
  get(root, "hover_mm", c.hover_mm);
  get(root, "roi_margin_px", c.roi_margin_px);
  get(root, "line_spacing_mm", c.line_spacing_mm);
  get(root, "max_scan_length_mm", c.max_scan_length_mm);
  get(root, "max_elevation_tilt_deg", c.max_elevation_tilt_deg);
  get(root, "hand_eye_error_mm", c.hand_eye_error_mm);
  get(root, "hand_eye_error_deg", c.hand_eye_error_deg);
  get(root, "lookahead_frames", c.lookahead_frames);
  get(root, "online_update", c.online_update);
  get(root, "online_update_mode", c.online_update_mode);
  get(root, "tissue_feedback", c.tissue_feedback);
  get(root, "tissue_feedback_frames", c.tissue_feedback_frames);
  get(root, "tissue_feedback_gate_mm", c.tissue_feedback_gate_mm);
  get(root, "servo_rate_hz", c.servo_rate_hz);
  get(root, "sim_clock", c.sim_clock);
  get(root, "save_stereo_video", c.save_stereo_video);
  if (const YAML::Node k = root["keep"]) {  // a list or a comma string
    std::string list;
    try {
      if (k.IsSequence())
        for (const auto& e : k) list += (list.empty() ? "" : ",") + e.as<std::string>();
      else
        list = k.as<std::string>();
      apply_keep(c, list);
    } catch (const InvalidArgument& e) {
      throw FileError(path, e.what());
    } catch (const YAML::Exception&) {
      throw FileError(path, "'keep': expected a list of learn-video, stabilise, pictures (or all, none)");
    }
  }
  get(root, "segmentation", c.segmentation);
  file(root, "psm_file", c.psm_file);
  file(root, "tool_file", c.tool_file);
  // The files a real user has (relative to this YAML).
  file(root, "calibration", c.inputs.calibration);
  file(root, "hand_eye", c.inputs.hand_eye);
  file(root, "probe", c.inputs.probe);
  file(root, "probe_file", c.inputs.probe);
  file(root, "marker", c.inputs.marker);
  file(root, "marker_file", c.inputs.marker);
  c.inputs.base_dir = base.string();
  if (root["roi"]) {
    c.inputs.target = {};
    c.inputs.target.roi = rect(root, "roi", "");
  }
  if (const YAML::Node t = root["target"]) {
    if (!t.IsMap()) throw FileError(path, "key 'target' must be a map with one of roi, point_px, point_cam");
    check_keys(t, {"roi", "point_px", "point_cam", "size_mm"}, "target.");
    c.inputs.target = {};
    if (t["roi"]) c.inputs.target.roi = rect(t, "roi", "target.");
    if (t["point_px"]) {
      const auto v = vec(t, "point_px", 2, "target.");
      c.inputs.target.point_px = Eigen::Vector2d(v[0], v[1]);
    }
    if (t["point_cam"]) {
      const auto v = vec(t, "point_cam", 3, "target.");
      c.inputs.target.point_cam = Eigen::Vector3d(v[0], v[1], v[2]);
    }
    get(t, "size_mm", c.inputs.target.size_mm, "target.");
  }
  if (const YAML::Node ct = root["ct"]) {
    if (!ct.IsMap()) throw FileError(path, "key 'ct' must be a map with mesh and cam_from_ct");
    check_keys(ct, {"mesh", "cam_from_ct"}, "ct.");
    file(ct, "mesh", c.inputs.ct_mesh, "ct.");
    file(ct, "cam_from_ct", c.inputs.cam_from_ct, "ct.");
  }
  if (root["tumour_seed_cam"]) {
    const auto v = vec(root, "tumour_seed_cam", 3, "");
    c.inputs.tumour_seed_cam = Eigen::Vector3d(v[0], v[1], v[2]);
  }
  get(root, "tumour_echo", c.inputs.tumour_echo);
  if (root["update_roi"]) c.update_roi = rect(root, "update_roi", "");
  if (const YAML::Node s = root["scene"]) {
    check_keys(s, {"name", "profile", "axis", "seed", "noise", "period_jitter", "amplitude_jitter", "deformation_mm",
                   "motion_trace", "motion_trace_start_s", "motion_trace_amplitude_mm", "specular", "motion_blur",
                   "motion_blur_samples", "jpeg_quality", "illumination_drift", "illumination_period_s"},
               "scene.");
    try {
      if (s["name"]) {
        const sim::SceneName n = sim::parse_scene_name(s["name"].as<std::string>());
        c.scene.kind = n.kind;
        c.scene.variant = n.variant;
      }
      get(s, "profile", c.scene.profile, "scene.");
      if (s["axis"]) c.scene.axis = sim::parse_axis(s["axis"].as<std::string>());
      get(s, "seed", c.scene.seed, "scene.");
      get(s, "noise", c.scene.image_noise_sigma, "scene.");
      get(s, "period_jitter", c.scene.period_jitter, "scene.");
      get(s, "amplitude_jitter", c.scene.amplitude_jitter, "scene.");
      get(s, "deformation_mm", c.scene.deformation_mm, "scene.");
      // A trace file relative to this YAML when it exists there, else a name under the data
      // folder ("breathing/X.csv", as --motion-trace).
      if (s["motion_trace"]) {
        const std::string v = s["motion_trace"].as<std::string>();
        const fs::path rel = base / v;
        c.scene.motion_trace = (!fs::path(v).is_absolute() && fs::exists(rel)) ? rel.string() : v;
      }
      get(s, "motion_trace_start_s", c.scene.motion_trace_start_s, "scene.");
      get(s, "motion_trace_amplitude_mm", c.scene.motion_trace_amplitude_mm, "scene.");
      get(s, "specular", c.scene.specular, "scene.");
      get(s, "motion_blur", c.scene.motion_blur, "scene.");
      get(s, "motion_blur_samples", c.scene.motion_blur_samples, "scene.");
      get(s, "jpeg_quality", c.scene.jpeg_quality, "scene.");
      get(s, "illumination_drift", c.scene.illumination_drift, "scene.");
      get(s, "illumination_period_s", c.scene.illumination_period_s, "scene.");
      c.scene.validate();
    } catch (const YAML::Exception& e) {
      throw FileError(path, std::string("scene: ") + e.what());
    } catch (const InvalidArgument& e) {
      throw FileError(path, std::string("scene.") + e.what());
    }
  }
  if (const YAML::Node h = root["hardware"]) {
    check_keys(h, {"arm", "dry_run", "left_image", "right_image", "left_info", "right_info", "capture_left", "capture_right",
                   "capture_gstreamer", "capture_side_by_side", "replay", "igtl", "igtl_device"},
               "hardware.");
    HardwareConfig& hw = c.hardware;
    get(h, "arm", hw.arm, "hardware.");
    get(h, "dry_run", hw.dry_run, "hardware.");
    get(h, "left_image", hw.left_image, "hardware.");
    get(h, "right_image", hw.right_image, "hardware.");
    get(h, "left_info", hw.left_info, "hardware.");
    get(h, "right_info", hw.right_info, "hardware.");
    get(h, "capture_left", hw.capture_left, "hardware.");
    get(h, "capture_right", hw.capture_right, "hardware.");
    get(h, "capture_gstreamer", hw.capture_gstreamer, "hardware.");
    get(h, "capture_side_by_side", hw.capture_side_by_side, "hardware.");
    file(h, "replay", hw.replay, "hardware.");
    get(h, "igtl", hw.igtl, "hardware.");
    get(h, "igtl_device", hw.igtl_device, "hardware.");
  }
  if (const YAML::Node s = root["safety"]) {
    check_keys(s, {"max_linear_speed_mm_s", "max_angular_speed_rad_s", "max_lost_frames", "watchdog_s", "camera_timeout_s",
                   "camera_hold_s", "marker_lost_stop_s", "max_servo_error_mm", "max_measurement_skew_s"},
               "safety.");
    get(s, "max_linear_speed_mm_s", c.safety.max_linear_speed_mm_s, "safety.");
    get(s, "max_angular_speed_rad_s", c.safety.max_angular_speed_rad_s, "safety.");
    get(s, "max_lost_frames", c.safety.max_lost_frames, "safety.");
    get(s, "watchdog_s", c.supervisor.robot_watchdog_s, "safety.");
    get(s, "camera_timeout_s", c.supervisor.camera_timeout_s, "safety.");
    get(s, "camera_hold_s", c.supervisor.camera_hold_s, "safety.");
    get(s, "marker_lost_stop_s", c.supervisor.marker_lost_stop_s, "safety.");
    get(s, "max_servo_error_mm", c.supervisor.max_servo_error_mm, "safety.");
    get(s, "max_measurement_skew_s", c.supervisor.max_measurement_skew_s, "safety.");
  }
  try {
    SessionConfig probe = c;
    if (probe.out_dir.empty()) probe.out_dir = "-";
    probe.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  }
  return c;
}

std::string to_json(const SessionMetrics& m) {
  nlohmann::ordered_json j;
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr); };
  auto opt = [&](double v) { return v >= 0 ? num(v) : nlohmann::ordered_json(nullptr); };
  j["completed"] = m.completed;
  j["stopped_reason"] = m.stopped_reason;
  j["compensation"] = m.compensation;
  j["profile"] = m.profile;
  j["scene"] = m.scene;
  j["axis"] = m.axis;
  j["ground_truth"] = m.ground_truth;
  j["learn_s"] = num(m.learn_s);
  j["learn_cycles_seen"] = num(m.learn_cycles_seen);
  j["tau_frames"] = num(m.tau_frames);
  j["b_mm"] = num(m.b_mm);
  j["tau_gt_frames"] = m.ground_truth ? num(m.tau_gt_frames) : nullptr;
  j["b_gt_mm"] = m.ground_truth ? num(m.b_gt_mm) : nullptr;
  j["ncc_mean"] = num(m.ncc_mean);
  j["ncc_min"] = num(m.ncc_min);
  j["ncc_p05"] = num(m.ncc_p05);
  j["ncc_frames"] = m.ncc_frames;
  j["us_frames"] = m.us_frames;
  j["segmented_frames"] = m.segmented_frames;
  j["location_error_mm"] = opt(m.location_error_mm);
  j["diameter_error_mm"] = opt(m.diameter_error_mm);
  j["diameter_mm"] = num(m.diameter_mm);
  j["ct_diameter_mm"] = num(m.ct_diameter_mm);
  j["hausdorff_mm"] = opt(m.hausdorff_mm);
  j["dice"] = opt(m.dice);
  j["mesh_closed"] = m.mesh_closed;
  j["mesh_method"] = m.mesh_method;
  j["mesh_line"] = m.mesh_line;
  j["loft_location_error_mm"] = opt(m.loft_location_error_mm);
  j["loft_diameter_error_mm"] = opt(m.loft_diameter_error_mm);
  j["wrap_location_error_mm"] = opt(m.wrap_location_error_mm);
  j["wrap_diameter_error_mm"] = opt(m.wrap_diameter_error_mm);
  j["tracking_error_mm_rms"] = opt(m.tracking_error_mm_rms);
  j["compensation_residual_mm_rms"] = opt(m.compensation_residual_mm_rms);
  j["region_error_mm_rms"] = opt(m.region_error_mm_rms);
  j["region_scale"] = opt(m.region_scale);
  j["region_frames_measured"] = m.region_frames_measured;
  j["region_frames_lost"] = m.region_frames_lost;
  j["region_points_dropped"] = m.region_points_dropped;
  j["tissue_feedback_rejected"] = m.tissue_feedback_rejected;
  j["servo_error_mm_rms"] = opt(m.servo_error_mm_rms);
  j["plan_tumour_crossing_mm"] = opt(m.plan_tumour_crossing_mm);
  j["plan_tumour_dropped_mm"] = opt(m.plan_tumour_dropped_mm);
  j["marker_lost_frames"] = m.marker_lost_frames;
  j["safety_holds"] = m.safety_holds;
  j["camera_holds"] = m.camera_holds;
  j["safety_clamps"] = m.safety_clamps;
  j["phase_update_rad"] = num(m.phase_update_rad);
  j["latency_p50_ms"] = num(m.latency_p50_ms);
  j["latency_p99_ms"] = num(m.latency_p99_ms);
  j["latency_max_ms"] = num(m.latency_max_ms);
  j["stamp_to_servo_p50_ms"] = opt(m.stamp_to_servo_p50_ms);
  j["stamp_to_servo_p99_ms"] = opt(m.stamp_to_servo_p99_ms);
  j["stamp_to_servo_max_ms"] = opt(m.stamp_to_servo_max_ms);
  j["arrival_to_servo_p50_ms"] = opt(m.arrival_to_servo_p50_ms);
  j["arrival_to_servo_p99_ms"] = opt(m.arrival_to_servo_p99_ms);
  j["arrival_to_servo_max_ms"] = opt(m.arrival_to_servo_max_ms);
  j["realtime_factor"] = num(m.realtime_factor);
  j["wall_s"] = num(m.wall_s);
  j["warnings"] = m.warnings;
  j["dry_run"] = m.dry_run;
  j["session_dir"] = m.session_dir;
  return j.dump(2);
}

}  // namespace mcscan::live
