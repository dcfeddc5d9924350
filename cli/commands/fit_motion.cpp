// mcscan fit-motion: §2.1 on a stereo recording (tracking -> displacement trace) or on a given
// 3D trace: PCA, Eq. (1) fit on a learning window, JSON/CSV/plot. Exit code 0 when the fit
// converged and fits well, 4 when it converged but fits poorly (poor_fit and the reason in the
// JSON), 3 when it did not converge (the JSON still says why), 1 on bad input.
#include <spdlog/spdlog.h>

#include <cmath>
#include <fmt/format.h>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>

#include "../bag_options.h"
#include "../command.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/motion/cycles.h"
#include "mcscan/io/recording.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/motion/plot.h"
#include "mcscan/motion/trace.h"

namespace mcscan::cli {

namespace {

struct FitMotionOptions {
  std::string recording, trace, json, csv, plot, n = "auto", roi, roi_image, window = "auto";
  double fb_threshold_px = -1;
  int grid_step_px = 0;
  bool quiet = false;
  BagStereoOptions bag;
};

cv::Rect parse_roi(const std::string& s) {
  int x, y, w, h;
  char c1, c2, c3;
  std::istringstream in(s);
  if (!(in >> x >> c1 >> y >> c2 >> w >> c3 >> h) || c1 != ',' || c2 != ',' || c3 != ',' || !in.eof())
    throw InvalidArgument("--roi", "expected x,y,w,h in pixels (got '" + s + "')");
  if (w <= 0 || h <= 0) throw InvalidArgument("--roi", "width and height must be > 0 (got '" + s + "')");
  return {x, y, w, h};
}


// --window: "all", "auto" (3 cycles, at least 12 s), N or Ns (seconds), Nc (cycles).
struct Window {
  enum class Kind { All, Auto, Seconds, Cycles } kind = Kind::Auto;
  double value = 0;
};
Window parse_window(const std::string& s) {
  Window w;
  if (s == "all") { w.kind = Window::Kind::All; return w; }
  if (s == "auto") return w;
  std::string num = s;
  w.kind = Window::Kind::Seconds;
  if (!num.empty() && (num.back() == 'c')) { w.kind = Window::Kind::Cycles; num.pop_back(); }
  else if (num.size() > 6 && num.substr(num.size() - 6) == "cycles") { w.kind = Window::Kind::Cycles; num.resize(num.size() - 6); }
  else if (!num.empty() && num.back() == 's') num.pop_back();
  char* end = nullptr;
  w.value = std::strtod(num.c_str(), &end);
  if (num.empty() || end != num.c_str() + num.size() || !(w.value > 0) || !std::isfinite(w.value))
    throw InvalidArgument("--window", "expected all, auto, seconds (15 or 15s) or cycles (3c), got '" + s + "'");
  return w;
}

nlohmann::json cycles_json(const motion::CycleStats& c, double fps) {
  auto num = [](double v) -> nlohmann::json { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  return {{"cycles", c.cycles},
          {"periods_measured", c.periods},
          {"period_median_s", num(c.period_median_frames / fps)},
          {"period_mean_s", num(c.period_mean_frames / fps)},
          {"period_std_s", num(c.period_std_frames / fps)},
          {"period_min_s", num(c.period_min_frames / fps)},
          {"period_max_s", num(c.period_max_frames / fps)},
          {"period_cv", num(c.period_cv())},
          {"amplitude_mean_mm", num(c.amplitude_mean_mm)},
          {"amplitude_std_mm", num(c.amplitude_std_mm)},
          {"amplitude_min_mm", num(c.amplitude_min_mm)},
          {"amplitude_max_mm", num(c.amplitude_max_mm)},
          {"amplitude_cv", num(c.amplitude_cv())}};
}

int run_fit_motion(const FitMotionOptions& o) {
  if (o.recording.empty() == o.trace.empty())
    throw InvalidArgument("RECORDING/--trace", "give exactly one: a recording folder or --trace FILE");
  guard_outputs({o.recording, o.trace}, {{"--json", o.json}, {"--csv", o.csv}, {"--plot", o.plot}, {"--roi-image", o.roi_image}});
  motion::FitSettings fs;
  const Window window = parse_window(o.window);
  if (o.n == "auto") fs.n = 0;
  else {
    try {
      std::size_t pos = 0;
      fs.n = std::stoi(o.n, &pos);
      if (pos != o.n.size()) throw std::invalid_argument(o.n);
    } catch (const std::exception&) {
      throw InvalidArgument("--n", "must be 1..8 or 'auto' (got '" + o.n + "')");
    }
    if (fs.n < 1 || fs.n > 8) throw InvalidArgument("--n", "must be 1..8 or 'auto' (got '" + o.n + "')");
  }

  motion::DisplacementTrace tr;
  nlohmann::json roi_json = nullptr;
  std::string roi_note;
  if (!o.trace.empty()) {
    tr = motion::read_trace(o.trace);
    for (const auto& w : tr.warnings) spdlog::warn("{}: {}", o.trace, w);
  } else {
    auto rec = rosbag::open_stereo_input(o.recording, o.bag.resolved());
    motion::MotionEstimatorSettings ms;
    if (!o.roi.empty()) ms.roi = parse_roi(o.roi);
    if (o.fb_threshold_px > 0) ms.fb_threshold_px = o.fb_threshold_px;
    if (o.grid_step_px > 0) ms.grid_step_px = o.grid_step_px;
    ProgressBar bar("1/2 tracking");
    motion::RecordingMotion rm = motion::estimate_motion(*rec, ms, o.quiet ? ProgressFn() : bar.fn());
    bar.finish();
    tr = std::move(rm.trace);
    if (!o.roi_image.empty()) {
      cv::Mat l, r;
      rec->read(0, l, r);
      if (l.channels() == 1) cv::cvtColor(l, l, cv::COLOR_GRAY2BGR);
      cv::rectangle(l, rm.roi, cv::Scalar(0, 255, 0), 2);
      io::write_image_atomic(o.roi_image, l);
    }
    const cv::Rect& r = rm.roi;
    roi_json = {r.x, r.y, r.width, r.height};
    roi_note = fmt::format("ROI {},{},{},{} (left image, px){}", r.x, r.y, r.width, r.height,
                           rm.roi_automatic ? " chosen automatically: " + rm.roi_reason : " (given)");
    for (const auto& w : tr.warnings) spdlog::warn("{}", w);
  }

  const auto t_frames = tr.t_frames();
  // The learning window: the first samples of the trace.
  double window_frames = INFINITY;
  const double whole = t_frames.back() - t_frames.front();
  double trace_period = 0;  // estimated on the whole trace (for cycle windows and the trace statistics)
  {
    const motion::PcaResult p = motion::principal_motion(tr.d_mm);
    const double lo = std::max(fs.tau_min_frames, fs.period_min_s * tr.fps), hi = std::min(fs.period_max_s * tr.fps, whole);
    if (hi > lo) {
      const auto c = motion::period_candidates(t_frames, p.projection_mm, lo, hi);
      if (!c.empty()) trace_period = c.front();
    }
  }
  switch (window.kind) {
    case Window::Kind::All: break;
    case Window::Kind::Seconds: window_frames = window.value * tr.fps; break;
    case Window::Kind::Cycles:
      if (!(trace_period > 0))
        throw InvalidArgument("--window", "no breathing period found in the trace to count cycles; give seconds or all");
      window_frames = window.value * trace_period;
      break;
    case Window::Kind::Auto: window_frames = std::max(12.0 * tr.fps, trace_period > 0 ? 3.0 * trace_period : 0.0); break;
  }
  std::size_t W = 0;
  while (W < t_frames.size() && t_frames[W] - t_frames.front() <= window_frames * (1 + 1e-9)) ++W;
  if (W < 8) throw InvalidArgument("--window", fmt::format("'{}' holds only {} samples; need >= 8", o.window, W));
  const std::vector<double> t_win(t_frames.begin(), t_frames.begin() + static_cast<std::ptrdiff_t>(W));
  const std::vector<Eigen::Vector3d> d_win(tr.d_mm.begin(), tr.d_mm.begin() + static_cast<std::ptrdiff_t>(W));
  ProgressBar fbar(o.trace.empty() ? "2/2 fitting Eq. (1)" : "1/1 fitting Eq. (1)");
  const motion::MotionFit mf = motion::fit_motion(t_win, d_win, tr.fps, fs);
  fbar.finish();
  const auto& f = mf.fit;
  const auto& m = f.model;
  std::vector<double> z_all;  // the whole trace on the learned direction
  for (const auto& d : tr.d_mm) z_all.push_back(mf.pca.direction_cam.dot(d));
  const motion::CycleStats trace_cycles =
      motion::detect_cycles(t_frames, z_all, f.converged ? m.tau_frames : trace_period);
  double ratio_mean = NAN;
  if (!tr.consistent_ratio.empty()) {
    ratio_mean = 0;
    for (double r : tr.consistent_ratio) ratio_mean += r;
    ratio_mean /= static_cast<double>(tr.consistent_ratio.size());
  }

  // Human summary.
  std::printf("source: %s (%zu frames, %.3f frames/s)\n", tr.source.c_str(), t_frames.size(), tr.fps);
  if (!roi_note.empty()) std::printf("%s\n", roi_note.c_str());
  if (std::isfinite(ratio_mean)) std::printf("consistent points: mean ratio %.3f\n", ratio_mean);
  std::printf("learning window: %zu of %zu samples (%.1f s)\n", W, t_frames.size(), (t_win.back() - t_win.front()) / tr.fps);
  std::printf("principal direction (camera): [%.4f, %.4f, %.4f], explained variance %.4f\n", mf.pca.direction_cam.x(),
              mf.pca.direction_cam.y(), mf.pca.direction_cam.z(), mf.pca.explained_variance);
  if (f.converged) {
    std::printf("Eq. (1), n=%d: tau %.3f frames (%.4f s) +- %.3f, b %.4f mm +- %.4f, z0 %.4f mm +- %.4f, phi %.4f rad +- %.4f\n",
                m.n, m.tau_frames, m.tau_s(), f.std_error.tau_frames, m.b_mm, f.std_error.b_mm, m.z0_mm, f.std_error.z0_mm,
                m.phi_rad, f.std_error.phi_rad);
    std::printf("RMS residual %.4f mm, R^2 %.4f, %.2f cycles (%.0f detected in the data)%s\n", f.rms_residual_mm,
                f.r_squared, f.cycles, f.data_cycles.cycles,
                f.drift_mm_per_frame != 0 ? fmt::format(", baseline drift {:.3f} mm/s", f.drift_mm_per_frame * tr.fps).c_str() : "");
    if (f.poor_fit) std::printf("WARNING: %s\n", f.message.c_str());
  } else {
    std::printf("NOT CONVERGED: %s\n", f.message.c_str());
  }
  if (trace_cycles.periods >= 2)
    std::printf("cycles in the whole trace: %.0f, period %.2f s +- %.2f (%.2f-%.2f), peak-to-peak %.2f mm +- %.2f\n",
                trace_cycles.cycles, trace_cycles.period_mean_frames / tr.fps, trace_cycles.period_std_frames / tr.fps,
                trace_cycles.period_min_frames / tr.fps, trace_cycles.period_max_frames / tr.fps,
                trace_cycles.amplitude_mean_mm, trace_cycles.amplitude_std_mm);

  if (!o.json.empty()) {
    auto num = [](double v) -> nlohmann::json { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
    nlohmann::json j = {
        {"source", tr.source},
        {"converged", f.converged},
        {"message", f.message},
        {"poor_fit", f.poor_fit},
        {"poor_fit_reason", f.poor_fit_reason},
        {"tau_frames", num(m.tau_frames)},
        {"tau_s", num(m.tau_s())},
        {"b_mm", num(m.b_mm)},
        {"z0_mm", num(m.z0_mm)},
        {"phi_rad", num(m.phi_rad)},
        {"n", m.n},
        {"fps", tr.fps},
        {"direction_cam", {mf.pca.direction_cam.x(), mf.pca.direction_cam.y(), mf.pca.direction_cam.z()}},
        {"eigenvalues_mm2", {mf.pca.eigenvalues_mm2[0], mf.pca.eigenvalues_mm2[1], mf.pca.eigenvalues_mm2[2]}},
        {"explained_variance", num(mf.pca.explained_variance)},
        {"rms_residual_mm", num(f.rms_residual_mm)},
        {"r_squared", num(f.r_squared)},
        {"cycles", num(f.cycles)},
        {"spectral_tau_frames", num(f.spectral_tau_frames)},
        {"frames", t_frames.size()},
        {"window", o.window},
        {"window_samples", W},
        {"window_s", (t_win.back() - t_win.front()) / tr.fps},
        {"drift_mm_per_s", f.drift_mm_per_frame * tr.fps},
        {"bic", num(f.bic)},
        {"candidate_tau_frames", f.candidate_tau_frames},
        {"cycles_window", cycles_json(f.data_cycles, tr.fps)},
        {"cycles_trace", cycles_json(trace_cycles, tr.fps)},
        {"segment", tr.segment},
        {"segments", tr.segments},
        {"warnings", tr.warnings},
        {"inlier_ratio_mean", num(ratio_mean)},
        {"roi", roi_json},
        {"stderr",
         {{"tau_frames", num(f.std_error.tau_frames)},
          {"b_mm", num(f.std_error.b_mm)},
          {"z0_mm", num(f.std_error.z0_mm)},
          {"phi_rad", num(f.std_error.phi_rad)}}},
        {"sign_convention", "displacement d_t = P_t - P_0 in the left camera frame (mm); the paper's Delta P_t = P_0 - P_t = -d_t; "
                            "z(t) = direction_cam . d_t, inhale at z0 - b"},
    };
    if (!f.rms_by_n.empty()) j["rms_by_n"] = f.rms_by_n;
    io::write_text_atomic(o.json, j.dump(2) + "\n");
  }
  if (!o.csv.empty()) {
    std::string out = "frame,t_s,dx_mm,dy_mm,dz_mm,z_mm,model_mm,consistent_points,consistent_ratio\n";
    for (std::size_t i = 0; i < t_frames.size(); ++i) {
      const auto& d = tr.d_mm[i];
      // The model with its drift inside the learning window, extrapolated without drift beyond.
      const double model = i < W ? f.at_frame(t_frames[i]) : m.at_frame(t_frames[i]);
      out += fmt::format("{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{},{},{}\n", i, tr.t_s[i], d.x(), d.y(), d.z(),
                         z_all[i], f.converged ? fmt::format("{:.6f}", model) : "",
                         tr.consistent_points.empty() ? "" : std::to_string(tr.consistent_points[i]),
                         tr.consistent_ratio.empty() ? "" : fmt::format("{:.4f}", tr.consistent_ratio[i]));
    }
    io::write_text_atomic(o.csv, out);
  }
  if (!o.plot.empty()) {
    motion::PlotData pd;
    pd.t_frames = t_frames;
    pd.z_mm = z_all;
    pd.model = m;
    pd.draw_model = f.converged;
    pd.title = "mcscan fit-motion: " + tr.source;
    motion::write_motion_plot(o.plot, pd);
  }
  if (!f.converged) return 3;
  return f.poor_fit ? 4 : 0;
}

}  // namespace

void setup_fit_motion(CLI::App& app, RunFn& run) {
  auto o = std::make_shared<FitMotionOptions>();
  app.add_option("RECORDING", o->recording, "Stereo recording folder (recording.yaml), user recording or ROS bag (--left/--right topics) to track")->check(CLI::ExistingPath);
  app.add_option("--trace", o->trace,
                 "Fit a given displacement trace instead: CSV t,x,y,z (s, mm) or the breathing-marker format "
                 "(semicolons, decimal commas, ms)")
      ->check(CLI::ExistingFile);
  app.add_option("--roi", o->roi, "Target region x,y,w,h in the left image (px); default: a well-textured central region");
  app.add_option("--n", o->n, "Asymmetry degree of Eq. (1): 1..8 or 'auto' (chosen from 1..4 by BIC; the paper uses 3)")
      ->default_val("auto");
  app.add_option("--window", o->window,
                 "Learning window from the first sample: seconds (15 or 15s), cycles (3c), all, or auto (3 cycles, "
                 "at least 12 s: the session's learning time)")
      ->default_val("auto");
  app.add_option("--fb-threshold", o->fb_threshold_px, "Forward-backward consistency threshold (px), default 0.5")
      ->check(CLI::PositiveNumber);
  app.add_option("--grid-step", o->grid_step_px, "Grid spacing of tracked points (px), default 6")->check(CLI::PositiveNumber);
  app.add_option("--json", o->json, "Write the result as JSON");
  app.add_option("--csv", o->csv, "Write the per-frame trace (displacement, projection, model, consistent points)");
  app.add_option("--plot", o->plot, "Plot the projected trace and the model (.png or .svg)");
  app.add_option("--roi-image", o->roi_image, "Write the reference left image with the ROI drawn (PNG)");
  add_bag_stereo_options(app, o->bag);
  app.add_flag("--quiet", o->quiet, "No progress output");
  app.footer("Exit code 0: converged and fits well; 4: converged but fits poorly (poor_fit, poor_fit_reason in the JSON: "
             "low R^2, irregular cycles, or a period that disagrees with the data's cycles); 3: the fit did not converge "
             "(the reason is printed and in the JSON); 1: bad input.");
  app.callback([o, &run] { run = [o] { return run_fit_motion(*o); }; });
}

}  // namespace mcscan::cli
