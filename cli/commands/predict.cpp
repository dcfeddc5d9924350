// mcscan predict: causal prediction of a breathing trace h seconds ahead (issue 13): learn Eq. (1)
// on the first window, then run forward with the online update, scored side by side with
// persistence and an online least-squares linear AR; `combined` is the predictor to use. Exit 0: done; 3: the Eq. (1) model did not
// converge (baselines still reported); 1: bad input.
#include <spdlog/spdlog.h>

#include <cmath>
#include <filesystem>
#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <sstream>

#include "../command.h"
#include "../error_path.h"
#include "mcscan/core/progress.h"
#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/motion/plot.h"
#include "mcscan/motion/predict.h"
#include "mcscan/motion/trace.h"

namespace mcscan::cli {

namespace {

struct PredictOptions {
  std::string trace, horizons = "0.1,0.2,0.5", n = "auto", json, csv, plot, plot_predictor = "combined";
  double learn_s = 15.0, plot_horizon_s = NAN, ar_window_s = 30.0;
  int ar_order = 6;
  double adaptive_cycles = 2.0;
  bool adaptive_period = true;
  double combine_window_s = 10.0, knn_embedding_s = 1.5, knn_library_s = 0.0;
  int knn_neighbours = 10;
  bool json_stdout = false;
};

std::vector<double> parse_horizons(const std::string& text) {
  std::vector<double> out;
  std::stringstream in(text);
  for (std::string item; std::getline(in, item, ',');) {
    char* end = nullptr;
    const double v = std::strtod(item.c_str(), &end);
    if (item.empty() || end != item.c_str() + item.size() || !(v > 0) || !std::isfinite(v))
      throw InvalidArgument("--horizon", "expected comma-separated positive seconds, e.g. 0.1,0.2,0.5 (got '" + text + "')");
    out.push_back(v);
  }
  if (out.empty()) throw InvalidArgument("--horizon", "needs at least one horizon");
  return out;
}

int run_predict(const PredictOptions& o) {
  motion::PredictSettings ps;
  ps.learn_s = o.learn_s;
  ps.horizons_s = parse_horizons(o.horizons);
  ps.ar_order = o.ar_order;
  ps.ar_window_s = o.ar_window_s;
  ps.adaptive_cycles_kept = o.adaptive_cycles;
  ps.adaptive_period = o.adaptive_period;
  ps.combine_window_s = o.combine_window_s;
  ps.knn_embedding_s = o.knn_embedding_s;
  ps.knn_neighbours = o.knn_neighbours;
  ps.knn_library_s = o.knn_library_s;
  if (o.n == "auto") ps.fit.n = 0;
  else {
    std::size_t pos = 0;
    int n = 0;
    try {
      n = std::stoi(o.n, &pos);
    } catch (const std::exception&) {
      pos = 0;
    }
    if (pos != o.n.size() || n < 1 || n > 8) throw InvalidArgument("--n", "must be 1..8 or 'auto' (got '" + o.n + "')");
    ps.fit.n = n;
  }
  const motion::DisplacementTrace tr = motion::read_trace(o.trace);
  for (const auto& w : tr.warnings) spdlog::warn("{}: {}", o.trace, w);
  motion::PredictionRun run;
  {
    ProgressBar bar("1/1 Eq. (1) fit on the first " + fmt::format("{:g}", ps.learn_s) + " s, then every predictor sample by sample");
    run = motion::predict_motion(tr.t_s, tr.d_mm, tr.fps, ps, bar.fn());
  }
  const auto& f = run.learned.fit;

  std::printf("source: %s (%zu samples, %.2f samples/s, %.1f s)\n", tr.source.c_str(), tr.t_s.size(), tr.fps,
              tr.t_s.back() - tr.t_s.front());
  std::printf("learned on the first %.1f s (%zu samples): ", ps.learn_s, run.learn_samples);
  if (f.converged)
    std::printf("tau %.2f s, b %.2f mm, n %d, R^2 %.2f%s\n", f.model.tau_s(), f.model.b_mm, f.model.n, f.r_squared,
                f.poor_fit ? (" (poor fit: " + f.poor_fit_reason + ")").c_str() : "");
  else
    std::printf("NOT CONVERGED: %s\n", f.message.c_str());
  std::printf("%-14s", "predictor");
  for (double h : ps.horizons_s) std::printf("  %5.2f s RMSE / max (mm)", h);
  std::printf("\n");
  for (const auto& p : run.predictors) {
    std::printf("%-14s", p.name.c_str());
    for (const auto& e : p.errors) std::printf("  %10.3f / %-10.3f   ", e.rmse_mm, e.max_mm);
    std::printf("\n");
  }

  auto num = [](double v) -> nlohmann::json { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  nlohmann::ordered_json j;
  j["source"] = tr.source;
  j["samples"] = tr.t_s.size();
  j["fps"] = tr.fps;
  j["learn_s"] = ps.learn_s;
  j["learn_samples"] = run.learn_samples;
  j["horizons_s"] = ps.horizons_s;
  j["model"] = {{"converged", f.converged}, {"message", f.message}, {"poor_fit", f.poor_fit},
                {"poor_fit_reason", f.poor_fit_reason}, {"tau_s", num(f.model.tau_s())}, {"b_mm", num(f.model.b_mm)},
                {"z0_mm", num(f.model.z0_mm)}, {"phi_rad", num(f.model.phi_rad)}, {"n", f.model.n},
                {"r_squared", num(f.r_squared)},
                {"direction_cam", {run.learned.pca.direction_cam.x(), run.learned.pca.direction_cam.y(),
                                   run.learned.pca.direction_cam.z()}}};
  j["online_updates"] = run.updates;
  j["failed_online_updates"] = run.failed_updates;
  nlohmann::ordered_json preds = nlohmann::ordered_json::array();
  for (const auto& p : run.predictors) {
    nlohmann::ordered_json e = nlohmann::ordered_json::array();
    for (const auto& h : p.errors)
      e.push_back({{"horizon_s", h.horizon_s}, {"samples", h.samples}, {"rmse_mm", num(h.rmse_mm)}, {"max_mm", num(h.max_mm)},
                   {"mae_mm", num(h.mae_mm)}});
    preds.push_back({{"name", p.name}, {"description", p.description}, {"errors", e}});
  }
  j["predictors"] = preds;
  j["coordinate"] = "projection (mm) of d_t = P_t - P_0 on the principal direction learned from the learning window";
  if (!o.json.empty()) io::write_text_atomic(o.json, j.dump(2) + "\n");
  if (o.json_stdout) std::printf("%s\n", j.dump(2).c_str());
  if (!o.csv.empty()) {
    std::string out = "t_s,z_mm";
    for (const auto& p : run.predictors)
      for (double h : ps.horizons_s) out += fmt::format(",{}_{:g}s", p.name, h);
    out += "\n";
    // Row i: the truth at t_i and each prediction made h earlier for t_i (so columns line up with z).
    std::vector<std::vector<double>> shifted;
    for (const auto& p : run.predictors)
      for (std::size_t k = 0; k < ps.horizons_s.size(); ++k) {
        std::vector<double> col(tr.t_s.size(), NAN);
        const double h = ps.horizons_s[k];
        for (std::size_t i = 0; i < tr.t_s.size(); ++i) {
          // the prediction made at the latest sample time <= t_i - h, interpolated in time
          const double T = run.t_s[i] - h;
          auto it = std::upper_bound(run.t_s.begin(), run.t_s.end(), T);
          if (it == run.t_s.begin()) continue;
          const std::size_t m = static_cast<std::size_t>(it - run.t_s.begin()) - 1;
          col[i] = p.predictions[k][m];
        }
        shifted.push_back(std::move(col));
      }
    for (std::size_t i = 0; i < tr.t_s.size(); ++i) {
      out += fmt::format("{:.4f},{:.5f}", tr.t_s[i] - tr.t_s.front(), run.z_mm[i]);
      for (const auto& c : shifted) out += std::isfinite(c[i]) ? fmt::format(",{:.5f}", c[i]) : std::string(",");
      out += "\n";
    }
    io::write_text_atomic(o.csv, out);
  }
  if (!o.plot.empty()) {
    const double h = std::isfinite(o.plot_horizon_s) ? o.plot_horizon_s : ps.horizons_s.back();
    std::size_t k = ps.horizons_s.size();
    for (std::size_t i = 0; i < ps.horizons_s.size(); ++i)
      if (std::abs(ps.horizons_s[i] - h) < 1e-9) k = i;
    if (k == ps.horizons_s.size())
      throw InvalidArgument("--plot-horizon", fmt::format("{} s is not one of --horizon {}", h, o.horizons));
    std::string names;
    bool known = false;
    for (const auto& p : run.predictors) {
      names += (names.empty() ? "" : ", ") + p.name;
      known = known || p.name == o.plot_predictor;
    }
    if (!known) throw InvalidArgument("--plot-predictor", "'" + o.plot_predictor + "' is not one of " + names);
    // Predictions placed at the time they predict (t_i + h).
    std::vector<double> tt;
    std::vector<motion::Curve> curves{{"truth", {}}};
    for (std::size_t i = 0; i < run.t_s.size(); ++i) {
      tt.push_back(run.t_s[i] - run.t_s.front());
      curves[0].values.push_back(run.z_mm[i]);
    }
    for (const auto& p : run.predictors) {
      if (p.name != o.plot_predictor && p.name != "ar" && p.name != "persistence") continue;
      motion::Curve c{fmt::format("{} ({:g} s ahead, RMSE {:.3f} mm)", p.name, h, p.errors[k].rmse_mm), {}};
      c.values.assign(tt.size(), NAN);
      for (std::size_t i = 0; i < tt.size(); ++i) {
        const double T = run.t_s[i] - h;
        auto it = std::upper_bound(run.t_s.begin(), run.t_s.end(), T + 1e-9);
        if (it == run.t_s.begin()) continue;
        const std::size_t m = static_cast<std::size_t>(it - run.t_s.begin()) - 1;
        if (std::abs(run.t_s[m] - T) < 0.6 / tr.fps) c.values[i] = p.predictions[k][m];
      }
      curves.push_back(std::move(c));
    }
    motion::write_curves_plot(o.plot, tt, curves,
                              fmt::format("mcscan predict: {} (learned on the first {:g} s)",
                                          std::filesystem::path(tr.source).filename().string(), ps.learn_s));
  }
  return f.converged ? 0 : 3;
}

}  // namespace

void setup_predict(CLI::App& app, RunFn& run) {
  auto o = std::make_shared<PredictOptions>();
  app.add_option("--trace", o->trace, "Displacement trace: CSV t,x,y,z (s, mm) or the breathing-marker format")->required();
  app.add_option("--learn-s", o->learn_s, "Learning window from the first sample (s)")->default_val(15.0);
  app.add_option("--horizon", o->horizons, "Prediction horizons (s), comma-separated")->default_val("0.1,0.2,0.5");
  app.add_option("--n", o->n, "Asymmetry degree of Eq. (1): 1..8 or 'auto'")->default_val("auto");
  app.add_option("--ar-order", o->ar_order, "Past samples in the AR baseline and the correction")->default_val(6);
  app.add_option("--ar-window-s", o->ar_window_s, "Training window of the online least squares (s)")->default_val(30.0);
  app.add_option("--adaptive-cycles", o->adaptive_cycles, "Window of the adaptive model's online update (cycles)")
      ->default_val(2.0);
  app.add_option("--adaptive-period", o->adaptive_period, "The adaptive online update re-estimates the period too (true/false)")
      ->default_val(true);
  app.add_option("--combine-window-s", o->combine_window_s,
                 "Recent-error window of the forecast combinations (s; 0: eq1-adaptive uncombined, combined equal weights)")
      ->default_val(10.0);
  app.add_option("--knn-embedding-s", o->knn_embedding_s, "knn: the breath's state is the trace over the last this many s")
      ->default_val(1.5);
  app.add_option("--knn-neighbours", o->knn_neighbours, "knn: nearest past states averaged")->default_val(10);
  app.add_option("--knn-library-s", o->knn_library_s, "knn: past searched (s; 0: all of it)")->default_val(0.0);
  app.add_option("--json", o->json, "Write the result as JSON to FILE");
  app.add_flag("--json-stdout", o->json_stdout, "Also print the JSON on stdout");
  app.add_option("--csv", o->csv, "Per-sample truth and every prediction (made h earlier), one column per predictor and horizon");
  app.add_option("--plot", o->plot, "Plot truth vs predictions (.png or .svg)");
  app.add_option("--plot-horizon", o->plot_horizon_s, "Horizon plotted (s); default the longest");
  app.add_option("--plot-predictor", o->plot_predictor, "Predictor plotted beside the baselines (eq1-session, eq1-adaptive, knn, combined)")
      ->default_val("combined");
  app.footer("Exit code 0: done; 3: the Eq. (1) model did not converge (baselines still reported); 1: bad input.");
  sets_fields(app, {{"--adaptive-cycles", "adaptive_cycles_kept"}});
  app.callback([o, &run] { run = [o] { return run_predict(*o); }; });
}

}  // namespace mcscan::cli
