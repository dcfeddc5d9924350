// The live session (session.h): the paper's flowchart (Fig. 1c) as an orchestration of phases
// (phases.h), on any back-ends. The real-time part is the control loop (control_loop.cpp).
#include "mcscan/live/session.h"

#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/spdlog.h>

#include <filesystem>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/live/ground_truth.h"
#include "mcscan/live/hardware_setup.h"
#include "mcscan/live/phases.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/live/supervisor.h"

namespace fs = std::filesystem;

namespace mcscan::live {

namespace {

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

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double idx = p * static_cast<double>(v.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(idx));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (idx - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

void report_latency(SessionMetrics& m, const ScanRecord& scan) {
  const std::vector<double>& l = scan.latency_ms;
  m.latency_p50_ms = percentile(l, 0.5);
  m.latency_p99_ms = percentile(l, 0.99);
  m.latency_max_ms = l.empty() ? 0.0 : *std::max_element(l.begin(), l.end());
  if (const std::vector<double>& s = scan.stamp_to_servo_ms; !s.empty()) {
    m.stamp_to_servo_p50_ms = percentile(s, 0.5);
    m.stamp_to_servo_p99_ms = percentile(s, 0.99);
    m.stamp_to_servo_max_ms = *std::max_element(s.begin(), s.end());
  }
  if (const std::vector<double>& s = scan.arrival_to_servo_ms; !s.empty()) {
    m.arrival_to_servo_p50_ms = percentile(s, 0.5);
    m.arrival_to_servo_p99_ms = percentile(s, 0.99);
    m.arrival_to_servo_max_ms = *std::max_element(s.begin(), s.end());
  }
}

/// A session folder is new, or cleared with `overwrite`: no output mixes with another session's.
void prepare_out_dir(const SessionConfig& cfg) {
  const fs::path out(cfg.out_dir);
  std::error_code ec;
  if (fs::exists(out, ec) && !fs::is_directory(out, ec)) throw InvalidArgument("out", "'" + cfg.out_dir + "' is a file, not a folder");
  if (fs::is_directory(out, ec) && !fs::is_empty(out, ec)) {
    if (!cfg.overwrite)
      throw InvalidArgument("out", "'" + cfg.out_dir + "' is not empty (a session or other files); choose a new folder or --overwrite");
    fs::remove_all(out, ec);
    if (ec) throw FileError(cfg.out_dir, "cannot clear the folder: " + ec.message());
  }
  fs::create_directories(out, ec);
  if (ec) throw FileError(cfg.out_dir, "cannot create the session folder: " + ec.message());
}

}  // namespace

SessionMetrics run_session(const SessionConfig& cfg, const SessionInputs& inputs, const Backends& b) {
  cfg.validate();
  if (!b.camera || !b.robot || !b.ultrasound) throw InvalidArgument("backends", "camera, robot and ultrasound are required");
  const fs::path out(cfg.out_dir);
  if (fs::exists(out / "metrics.json")) throw InvalidArgument("out", "'" + cfg.out_dir + "' holds a finished session");
  fs::create_directories(out);
  SessionLog log((out / "session.log").string());
  const double wall0 = wall_now_s();
  SessionMetrics m;
  m.compensation = cfg.compensation;
  m.session_dir = fs::absolute(out).string();
  if (cfg.robot == "sim") m.profile = cfg.scene.profile, m.scene = cfg.scene.scene_name(), m.axis = sim::to_string(cfg.scene.axis);
  if (b.truth) m.ground_truth = true, m.tau_gt_frames = b.truth->motion_model().tau_frames, m.b_gt_mm = b.truth->motion_model().b_mm;
  if (cfg.lookahead_frames > 6) m.warnings.push_back("lookahead_frames " + std::to_string(cfg.lookahead_frames) + " is far beyond the camera + robot latency (1-3 frames): compensation may be worse than none");
  SessionContext ctx{cfg, inputs, b, out, m};
  ctx.fps = b.camera->fps();
  auto finish = [&](const std::string& reason) {
    m.stopped_reason = reason;
    m.wall_s = wall_now_s() - wall0;
    if (m.realtime_factor == 0) m.realtime_factor = (ctx.last_t_s - ctx.t0_s + 1.0 / ctx.fps) / std::max(1e-9, m.wall_s);
    io::write_text_atomic((out / "metrics.json").string(), to_json(m) + "\n");
    if (!reason.empty()) spdlog::warn("session stopped: {}", reason);
    return m;
  };
  spdlog::info("session on {} / {} / {}, compensation {}{}", cfg.robot, cfg.camera, cfg.ultrasound, cfg.compensation ? "on" : "off",
               b.truth ? " (ground truth observed)" : "");
  if (const std::string why = b.robot->not_ready_reason(); !why.empty()) {
    spdlog::error("refusing to start: the robot is not ready: {}", why);
    return finish("refused to start: the robot is not ready: " + why);
  }
  try {
    // 1 learn the motion, probe out of view (§2.1)
    const LearnResult learned = learn_motion(ctx);
    if (learned.stop) return finish(learned.stop->reason);
    spdlog::info("learned: tau {:.2f} frames ({:.2f} s), b {:.2f} mm", m.tau_frames, learned.fit.fit.model.tau_s(), m.b_mm);
    // 2 plan on the reference image (§2.2), and the tissue region of the online update
    const PlanResult planned = plan_scan(ctx, learned);
    if (planned.stop) return finish(planned.stop->reason);
    UpdateRegion region;
    if (cfg.compensation && cfg.online_update) {
      region = choose_update_region(ctx, learned, planned.plan);
      if (region.ok()) spdlog::info("online phase update on {}x{} at ({}, {}), {} points", region.rect.width, region.rect.height, region.rect.x, region.rect.y, region.ref_px.size());
      else spdlog::warn("online phase update disabled: {}", region.message);
    }
    // 3 approach, stabilise (NCC), scan with compensation (Eq. (2)-(4)); 4 record
    const ScanRecord scan = approach_and_scan(ctx, learned, planned.plan, region);
    report_latency(m, scan);
    // Session seconds per wall second over learning and the control loop (not the post-processing).
    m.realtime_factor = (ctx.last_t_s - ctx.t0_s + 1.0 / ctx.fps) / std::max(1e-9, wall_now_s() - wall0);
    if (scan.stop) return finish(scan.stop->reason);
    if (cfg.hardware.dry_run) {  // learn, plan and tracking ran; nothing was sent on servo_cp
      m.dry_run = m.completed = true;
      return finish("");
    }
    // A stop signal after the scan (the arm holds already) ends the post-processing between its
    // steps: the session is not "completed" and metrics.json says why (issue 15).
    auto interrupted = [&](const char* step) {
      const std::string why = stop_requested_reason();
      if (why.empty()) return std::string();
      b.robot->hold();
      return why + " after the scan (during the " + step + ")";
    };
    if (std::string why = interrupted("post-processing"); !why.empty()) return finish(why);
    write_model_json(ctx, learned, scan.final_model);  // the phase the reconstruction uses
    report_ncc(ctx, scan);
    if (std::string why = interrupted("NCC report"); !why.empty()) return finish(why);
    if (!cfg.keep_stabilise) {  // measured (metrics.json); kept only when asked (--keep stabilise)
      std::error_code ec;
      fs::remove(ctx.out / "stabilise.igs.mhd", ec);
      fs::remove(ctx.out / "stabilise.raw", ec);
    }
    // 5 segment, mesh, compare with the CT (§2.3)
    const control::CompensationModel motion{scan.final_model, learned.fit.pca.direction_cam};
    const reconstruction::Contours contours = segment_scan(ctx, scan, motion);
    if (std::string why = interrupted("segmentation"); !why.empty()) return finish(why);
    const ReconstructResult rec = reconstruct_tumour(ctx, scan, contours, motion);
    if (rec.stop) return finish(rec.stop->reason);
    report_reconstruction(ctx, rec);
    if (std::string why = interrupted("reconstruction"); !why.empty()) return finish(why);
    m.completed = true;
    return finish("");
  } catch (const std::exception& e) {
    b.robot->hold();
    return finish(std::string("error: ") + e.what());
  }
}

SessionMetrics run_session(const SessionConfig& cfg) {
  cfg.validate();
  prepare_out_dir(cfg);
  if (cfg.robot == "sim") {
    SimSetup sim = make_sim_setup(cfg);
    return run_session(cfg, sim.inputs, sim.backends());
  }
  SessionConfig c = cfg;
  HardwareSetup hw = make_hardware_setup(c);
  return run_session(c, hw.inputs, hw.backends());
}

}  // namespace mcscan::live
