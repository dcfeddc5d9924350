// mcscan fit-motion: §2.1 on a stereo recording (tracking -> displacement trace) or on a given
// 3D trace: PCA, Eq. (1) fit, JSON/CSV/plot. Exit code 0 when the fit converged, 3 when it did
// not (the JSON still says why), 1 on bad input.
#include <spdlog/spdlog.h>

#include <cmath>
#include <fmt/format.h>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>

#include "../command.h"
#include "mcscan/io/media.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/recording.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/motion/plot.h"
#include "mcscan/motion/trace.h"

namespace mcscan::cli {

namespace {

struct FitMotionOptions {
  std::string recording, trace, json, csv, plot, n = "3", roi, roi_image;
  double fb_threshold_px = -1;
  int grid_step_px = 0;
  bool quiet = false;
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


int run_fit_motion(const FitMotionOptions& o) {
  if (o.recording.empty() == o.trace.empty())
    throw InvalidArgument("RECORDING/--trace", "give exactly one: a recording folder or --trace FILE");
  motion::FitSettings fs;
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
    auto rec = io::open_recording(o.recording);
    motion::MotionEstimatorSettings ms;
    if (!o.roi.empty()) ms.roi = parse_roi(o.roi);
    if (o.fb_threshold_px > 0) ms.fb_threshold_px = o.fb_threshold_px;
    if (o.grid_step_px > 0) ms.grid_step_px = o.grid_step_px;
    ProgressBar bar("tracking");
    motion::RecordingMotion rm = motion::estimate_motion(*rec, ms, o.quiet ? ProgressFn() : bar.fn());
    bar.finish();
    tr = std::move(rm.trace);
    if (!o.roi_image.empty()) {
      cv::Mat l, r;
      rec->read(0, l, r);
      if (l.channels() == 1) cv::cvtColor(l, l, cv::COLOR_GRAY2BGR);
      cv::rectangle(l, rm.roi, cv::Scalar(0, 255, 0), 2);
      if (!io::write_image(o.roi_image, l)) throw FileError(o.roi_image, "cannot write the ROI image");
    }
    const cv::Rect& r = rm.roi;
    roi_json = {r.x, r.y, r.width, r.height};
    roi_note = fmt::format("ROI {},{},{},{} (left image, px){}", r.x, r.y, r.width, r.height,
                           rm.roi_automatic ? " chosen automatically: " + rm.roi_reason : " (given)");
    for (const auto& w : tr.warnings) spdlog::warn("{}", w);
  }

  const auto t_frames = tr.t_frames();
  const motion::MotionFit mf = motion::fit_motion(t_frames, tr.d_mm, tr.fps, fs);
  const auto& f = mf.fit;
  const auto& m = f.model;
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
  std::printf("principal direction (camera): [%.4f, %.4f, %.4f], explained variance %.4f\n", mf.pca.direction_cam.x(),
              mf.pca.direction_cam.y(), mf.pca.direction_cam.z(), mf.pca.explained_variance);
  if (f.converged) {
    std::printf("Eq. (1), n=%d: tau %.3f frames (%.4f s) +- %.3f, b %.4f mm +- %.4f, z0 %.4f mm +- %.4f, phi %.4f rad +- %.4f\n",
                m.n, m.tau_frames, m.tau_s(), f.std_error.tau_frames, m.b_mm, f.std_error.b_mm, m.z0_mm, f.std_error.z0_mm,
                m.phi_rad, f.std_error.phi_rad);
    std::printf("RMS residual %.4f mm, R^2 %.4f, %.2f cycles\n", f.rms_residual_mm, f.r_squared, f.cycles);
    if (f.poor_fit) std::printf("WARNING: %s\n", f.message.c_str());
  } else {
    std::printf("NOT CONVERGED: %s\n", f.message.c_str());
  }

  if (!o.json.empty()) {
    auto num = [](double v) -> nlohmann::json { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
    nlohmann::json j = {
        {"source", tr.source},
        {"converged", f.converged},
        {"message", f.message},
        {"poor_fit", f.poor_fit},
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
    std::ofstream out(o.json);
    if (!out) throw FileError(o.json, "cannot write JSON");
    out << j.dump(2) << "\n";
  }
  if (!o.csv.empty()) {
    std::ofstream out(o.csv);
    if (!out) throw FileError(o.csv, "cannot write CSV");
    out << "frame,t_s,dx_mm,dy_mm,dz_mm,z_mm,model_mm,consistent_points,consistent_ratio\n";
    for (std::size_t i = 0; i < t_frames.size(); ++i) {
      const auto& d = tr.d_mm[i];
      out << fmt::format("{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{},{},{}\n", i, tr.t_s[i], d.x(), d.y(), d.z(),
                         mf.pca.projection_mm[i], f.converged ? fmt::format("{:.6f}", m.at_frame(t_frames[i])) : "",
                         tr.consistent_points.empty() ? "" : std::to_string(tr.consistent_points[i]),
                         tr.consistent_ratio.empty() ? "" : fmt::format("{:.4f}", tr.consistent_ratio[i]));
    }
  }
  if (!o.plot.empty()) {
    motion::PlotData pd;
    pd.t_frames = t_frames;
    pd.z_mm = mf.pca.projection_mm;
    pd.model = m;
    pd.draw_model = f.converged;
    pd.title = "mcscan fit-motion: " + tr.source;
    motion::write_motion_plot(o.plot, pd);
  }
  return f.converged ? 0 : 3;
}

}  // namespace

void setup_fit_motion(CLI::App& app, RunFn& run) {
  auto o = std::make_shared<FitMotionOptions>();
  app.add_option("RECORDING", o->recording, "Stereo recording folder (recording.yaml) to track");
  app.add_option("--trace", o->trace,
                 "Fit a given displacement trace instead: CSV t,x,y,z (s, mm) or the breathing-marker format "
                 "(semicolons, decimal commas, ms)");
  app.add_option("--roi", o->roi, "Target region x,y,w,h in the left image (px); default: a well-textured central region");
  app.add_option("--n", o->n, "Asymmetry degree of Eq. (1): 1..8 or 'auto' (chosen from 1..4 by residual)")
      ->default_val("3");
  app.add_option("--fb-threshold", o->fb_threshold_px, "Forward-backward consistency threshold (px), default 0.5");
  app.add_option("--grid-step", o->grid_step_px, "Grid spacing of tracked points (px), default 6");
  app.add_option("--json", o->json, "Write the result as JSON");
  app.add_option("--csv", o->csv, "Write the per-frame trace (displacement, projection, model, consistent points)");
  app.add_option("--plot", o->plot, "Plot the projected trace and the model (.png or .svg)");
  app.add_option("--roi-image", o->roi_image, "Write the reference left image with the ROI drawn (PNG)");
  app.add_flag("--quiet", o->quiet, "No progress output");
  app.footer("Exit code 0: converged; 3: the fit did not converge (the reason is printed and in the JSON); 1: bad input.");
  app.callback([o, &run] { run = [o] { return run_fit_motion(*o); }; });
}

}  // namespace mcscan::cli
