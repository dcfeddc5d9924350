// Phase 1, learn (§2.1): stereo video with the probe out of view -> per-frame tissue motion ->
// PCA + Eq. (1). Pipelined: frame k is estimated on a worker while the camera delivers k+1.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <future>
#include <nlohmann/json.hpp>

#include "mcscan/core/progress.h"
#include "mcscan/core/threads.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan/live/phases.h"
#include "mcscan/live/supervisor.h"
#include "mcscan/motion/cycles.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/motion/pca.h"

namespace mcscan::live {

namespace {
// Breathing cycles the learning data shows so far (as fit-motion's gate: the principal motion,
// a period candidate in the physiological 1.5-15 s, mid-level crossings with hysteresis).
motion::CycleStats cycles_seen(const std::vector<double>& t, const std::vector<Eigen::Vector3d>& d, double fps) {
  if (t.size() < 20) return {};
  const motion::PcaResult pca = motion::principal_motion(d);
  const std::vector<double> c = motion::period_candidates(t, pca.projection_mm, 1.5 * fps, 15.0 * fps);
  if (c.empty()) return {};
  return motion::detect_cycles(t, pca.projection_mm, c.front());
}

// A person's breaths vary (period and depth +-20 %): two of them are not a model. Measured on the
// real ExtMarker traces driving the simulator (docs/motion.md, "How long to learn"): 4 cycles
// instead of 2 halved the compensation residual (1.43 -> 0.68 mm RMS, LAC and UAC), while on a
// motor's regular cycles 2 are exact and more only delay the scan. So irregular breathing (period
// or amplitude varying by more than kIrregularCv between the cycles seen, once seen) learns twice
// learn_cycles. A motor's cycles, estimated from stereo, vary by < 0.5 %.
constexpr double kIrregularCv = 0.02;
bool irregular(const motion::CycleStats& s) { return s.period_cv() > kIrregularCv || s.amplitude_cv() > kIrregularCv; }
}  // namespace

void write_model_json(const SessionContext& ctx, const LearnResult& r, const motion::BreathingModel& model) {
  const motion::MotionFit& mf = r.fit;
  nlohmann::ordered_json j;
  j["converged"] = mf.fit.converged;
  j["message"] = mf.fit.message;
  j["tau_frames"] = mf.fit.model.tau_frames;
  j["tau_s"] = mf.fit.model.tau_s();
  j["b_mm"] = mf.fit.model.b_mm;
  j["z0_mm"] = mf.fit.model.z0_mm;
  j["phi_rad"] = model.phi_rad;  // after the online phase updates once the scan has run
  j["phi_learned_rad"] = mf.fit.model.phi_rad;
  j["n"] = mf.fit.model.n;
  j["fps"] = ctx.fps;
  j["t0_s"] = ctx.t0_s;
  j["direction_cam"] = {mf.pca.direction_cam.x(), mf.pca.direction_cam.y(), mf.pca.direction_cam.z()};
  j["explained_variance"] = mf.pca.explained_variance;
  j["rms_residual_mm"] = mf.fit.rms_residual_mm;
  j["frames"] = r.frames;
  j["learn_s"] = r.learn_s;
  j["cycles_seen"] = r.cycles_seen;
  j["roi"] = {r.roi.x, r.roi.y, r.roi.width, r.roi.height};
  io::write_text_atomic((ctx.out / "model.json").string(), j.dump(2) + "\n");
}

LearnResult learn_motion(SessionContext& ctx) {
  const SessionConfig& cfg = ctx.config;
  StereoSource& camera = *ctx.backends.camera;
  const io::StereoCalibration& calib = ctx.inputs.calibration;
  LearnResult r;
  // At least learn_s; then until the data shows learn_cycles breathing cycles (checked every
  // second), at most learn_max_s: a person's 4-7 s breaths need more than the motor's 12 s.
  const std::size_t min_frames = static_cast<std::size_t>(std::lround(cfg.learn_s * ctx.fps));
  const std::size_t max_frames =
      cfg.learn_cycles > 0 ? std::max(min_frames, static_cast<std::size_t>(std::lround(cfg.learn_max_s * ctx.fps))) : min_frames;
  std::size_t learn_frames = max_frames;
  bool irregular_seen = false;
  auto needed = [&] { return irregular_seen ? 2.0 * cfg.learn_cycles : cfg.learn_cycles; };
  const std::size_t check_every = std::max<std::size_t>(1, static_cast<std::size_t>(std::lround(ctx.fps)));
  motion::MotionEstimator estimator(calib);
  std::unique_ptr<io::RecordingWriter> video;
  if (cfg.save_stereo_video) {
    io::RecordingWriterOptions ro;
    ro.dir = (ctx.out / "learn").string();
    ro.fps = ctx.fps;
    ro.source = "mcscan live (learning phase, probe out of view)";
    video = std::make_unique<io::RecordingWriter>(ro, calib);
  }
  std::vector<double> t_learn;
  std::vector<Eigen::Vector3d> d_learn;
  // Total: the most frames learning may take; it ends at 100 % when enough cycles were seen sooner.
  ProgressBar bar(max_frames > min_frames ? fmt::format("1/5 learn (at least {:g} s, until {:g} cycles, at most {:g} s)", cfg.learn_s,
                                                        cfg.learn_cycles, static_cast<double>(max_frames) / ctx.fps)
                                          : fmt::format("1/5 learn ({:g} s)", cfg.learn_s));
  // The source need deliver only the right-image pixels the estimator reads (StereoSource::
  // set_right_region; the simulator then renders only those): the raw pixels the last frame's
  // right window read, grown by kRightMarginPx, moved when the window comes within kRightSlackPx
  // of the hint's edge (the window follows the tissue by a few pixels a frame; frame k+1 is
  // hinted from frame k-1's window, two frames of motion). A frame whose window read past the
  // pixels it was delivered is dropped (its disparities came from missing pixels) and the hint
  // given up. Whole frames while a learning video is written.
  // With the estimate in line (one thread) the left image too is shaded only where the next
  // estimate reads it (StereoSource::set_left_read_hint: its flow window, known once the frame
  // before is estimated); a frame that becomes the peak is completed (the online region's check
  // reads it whole). Whole left images while a learning video is written.
  constexpr int kRightMarginPx = 48, kRightSlackPx = 16;
  cv::Rect right_hint;             // in force for the next grab (empty: whole images)
  cv::Rect last_right_read;        // written by the worker (read after finish_pending)
  bool hint_broken = false;        // written by the worker (read after finish_pending)
  bool hint_off = static_cast<bool>(video);
  std::size_t hint_dropped = 0;
  struct ClearHint {
    StereoSource& camera;
    ~ClearHint() {
      camera.set_right_region(cv::Rect());
      camera.set_left_read_hint(std::nullopt);
    }
  } clear_hint{camera};
  const cv::Rect image_rect(cv::Point(0, 0), calib.image_size);
  auto grown = [&](const cv::Rect& r, int m) { return cv::Rect(r.x - m, r.y - m, r.width + 2 * m, r.height + 2 * m) & image_rect; };
  StereoFrame f;
  std::future<void> pending;
  // Each frame's estimate overlaps the next grab on a second core; with a one-thread budget
  // (evaluate --threads-per-job 1, taskset -c N) it runs in this thread when awaited: the same
  // estimates in the same order.
  const std::launch overlap = thread_budget(2) > 1 ? std::launch::async : std::launch::deferred;
  const bool left_hint = overlap == std::launch::deferred && !video;
  bool new_peak = false;  // written by the worker (read after finish_pending)
  std::size_t left_hinted = 0, left_completed = 0;
  auto finish_pending = [&] {
    if (pending.valid()) pending.get();  // rethrows the worker's exception
  };
  cv::Rect left_read;  // the left pixels the next estimate reads, hinted for the next grab
  auto hint_left = [&] {
    if (!left_hint) return;
    left_read = estimator.left_raw_next_read();
    camera.set_left_read_hint(std::vector<cv::Rect>{left_read});
  };
  for (std::size_t k = 0; k < learn_frames; ++k) {
    if (const std::string why = stop_requested_reason(); !why.empty()) {
      if (pending.valid()) pending.wait();
      r.stop = PhaseStop{why + " while learning"};
      return r;
    }
    // The first frame may take the stream's start-up time. The arm is not servoing while
    // learning: a late frame only delays the learning (frames carry their stamps), so a gap up to
    // kLearnStallS is waited out even when camera_timeout_s (for the servoed phases) is tighter.
    constexpr double kLearnStallS = 0.5;
    const double timeout_s = std::max(k == 0 ? 5.0 : kLearnStallS, cfg.supervisor.camera_timeout_s);
    if (const std::string why = grab_with_timeout(camera, f, true, timeout_s); !why.empty()) {
      if (pending.valid()) pending.wait();
      r.stop = PhaseStop{why + " while learning"};
      return r;
    }
    // A back-end fault (arm stopped, ultrasound connection lost) ends the session here already.
    if (const std::string why = Supervisor::check_faults(*ctx.backends.robot, *ctx.backends.ultrasound); !why.empty()) {
      if (pending.valid()) pending.wait();
      r.stop = PhaseStop{why + " while learning"};
      return r;
    }
    ctx.last_t_s = f.t_s;
    if (k == 0) {
      ctx.t0_s = f.t_s;
      r.ref_left = f.left.clone();
      r.ref_right = f.right.clone();
      estimator.set_reference(f.left, f.right);
      hint_left();
      t_learn.push_back(0.0);
      d_learn.push_back(Eigen::Vector3d::Zero());
    } else {
      finish_pending();
      if (left_hint) {
        ++left_hinted;
        if (!camera.left_has(left_read)) {
          camera.complete_left(f);
          ++left_completed;
        }
      }
      const cv::Rect used = last_right_read;  // frame k-1's (the worker is done)
      if (hint_broken && !hint_off) {
        hint_off = true;
        right_hint = cv::Rect();
        camera.set_right_region(right_hint);
      }
      // In line the estimate runs before the next grab: the frame's own pixels, not copies.
      pending = std::async(overlap, [&, hint = right_hint, left = left_hint ? f.left : f.left.clone(),
                                                right = left_hint ? f.right : f.right.clone(), t = ctx.t_frames(f.t_s)]() {
        const motion::FrameMotion fm = estimator.estimate(left, right);
        const cv::Rect read = estimator.right_raw_read();
        last_right_read = read;
        if (!hint.empty() && (read & hint) != read) {
          ++hint_dropped;
          hint_broken = true;
          return;
        }
        if (!fm.valid) return;
        t_learn.push_back(t);
        d_learn.push_back(fm.d_mm);
        // The frame farthest from the reference: the online-update region is checked to move.
        if (fm.d_mm.norm() > r.peak_mm) {
          r.peak_mm = fm.d_mm.norm();
          r.peak_left = left;
          new_peak = true;
        }
      });
      if (!hint_off && !used.empty()) {
        const cv::Rect need = grown(used, kRightSlackPx);
        if (right_hint.empty() || (need & right_hint) != need) {
          right_hint = grown(used, kRightMarginPx);
          camera.set_right_region(right_hint);
        }
      }
      if (left_hint) {  // frame k now, before frame k + 1 is shaded where the estimate after it reads
        new_peak = false;
        finish_pending();
        if (new_peak) {
          camera.complete_left(f);
          ++left_completed;
          r.peak_left = f.left.clone();
        }
        hint_left();
      }
    }
    if (video) video->write(f.left, f.right);
    bar.update(k + 1, learn_frames);
    if (k + 1 >= min_frames && k + 1 < max_frames && (k + 1 - min_frames) % check_every == 0) {
      finish_pending();
      const motion::CycleStats cs = cycles_seen(t_learn, d_learn, ctx.fps);
      r.cycles_seen = cs.cycles;
      if (cs.periods >= 2 && irregular(cs) && !irregular_seen) {
        irregular_seen = true;
        spdlog::info("learn: breathing varies (period {:.1f} %, amplitude {:.1f} % over {} cycles): learning {:g} cycles",
                     100 * cs.period_cv(), 100 * cs.amplitude_cv(), cs.cycles, 2 * cfg.learn_cycles);
      }
      if (cfg.learn_cycles <= 0 || r.cycles_seen >= needed()) {
        bar.update(k + 1, k + 1, fmt::format("{:.1f} cycles seen", r.cycles_seen));
        break;
      }
    }
  }
  finish_pending();
  if (video) video->finish();
  if (left_hint) spdlog::info("learn: left images of {} frames hinted to the pixels read, {} completed (new peaks)", left_hinted, left_completed);
  if (hint_dropped > 0)
    ctx.metrics.warnings.push_back(fmt::format("learning: {} frame(s) read right-image pixels outside the region the camera was "
                                               "asked for (the tissue moved > {} px in two frames): dropped; whole images since",
                                               hint_dropped, kRightSlackPx));
  r.frames = t_learn.size();
  r.learn_s = f.t_s - ctx.t0_s + 1.0 / ctx.fps;
  const motion::CycleStats cs = cycles_seen(t_learn, d_learn, ctx.fps);
  r.cycles_seen = cs.cycles;
  ctx.metrics.learn_s = r.learn_s;
  ctx.metrics.learn_cycles_seen = r.cycles_seen;
  spdlog::info("learn: {:.0f} cycles in {:.1f} s, period varying {:.1f} %, amplitude {:.1f} %", cs.cycles, r.learn_s, 100 * cs.period_cv(),
               100 * cs.amplitude_cv());
  if (cfg.learn_cycles > 0 && r.cycles_seen < needed())
    ctx.metrics.warnings.push_back(fmt::format("learning stopped at learn_max_s {:.0f} s with {:.0f} breathing cycles seen ({:g} needed: "
                                               "learn_cycles {:g}, period varying {:.0f} %, amplitude {:.0f} %)",
                                               cfg.learn_max_s, r.cycles_seen, needed(), cfg.learn_cycles,
                                               100 * cs.period_cv(), 100 * cs.amplitude_cv()));
  r.fit = motion::fit_motion(t_learn, d_learn, ctx.fps);
  ctx.metrics.tau_frames = r.fit.fit.model.tau_frames;
  ctx.metrics.b_mm = r.fit.fit.model.b_mm;
  r.roi = estimator.roi_raw();
  write_model_json(ctx, r, r.fit.fit.model);
  if (!r.fit.fit.converged) r.stop = PhaseStop{"motion model did not converge: " + r.fit.fit.message};
  return r;
}

}  // namespace mcscan::live
