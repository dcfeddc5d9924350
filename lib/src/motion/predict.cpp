// Causal prediction of the breathing motion, scored against persistence and online linear AR.
#include "mcscan/motion/predict.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <fmt/format.h>
#include <functional>
#include <optional>

#include "mcscan/core/error.h"

namespace mcscan::motion {

void PredictSettings::validate() const {
  if (!(learn_s > 0) || !std::isfinite(learn_s)) throw InvalidArgument("learn_s", "must be > 0 s");
  if (horizons_s.empty()) throw InvalidArgument("horizons_s", "needs at least one horizon");
  for (double h : horizons_s)
    if (!(h > 0) || !std::isfinite(h)) throw InvalidArgument("horizons_s", fmt::format("must be > 0 s (got {})", h));
  if (ar_order < 1 || ar_order > 100) throw InvalidArgument("ar_order", "must be in 1..100");
  if (!(ar_window_s > 0)) throw InvalidArgument("ar_window_s", "must be > 0 s");
  if (!(ridge >= 0)) throw InvalidArgument("ridge", "must be >= 0");
  if (!(combine_window_s >= 0)) throw InvalidArgument("combine_window_s", "must be >= 0 s");
  if (!(knn_embedding_s > 0) || !std::isfinite(knn_embedding_s) || knn_embedding_s > 30)
    throw InvalidArgument("knn_embedding_s", "must be in (0, 30] s");
  if (knn_points < 1 || knn_points > 100) throw InvalidArgument("knn_points", "must be in 1..100");
  if (knn_neighbours < 1 || knn_neighbours > 1000) throw InvalidArgument("knn_neighbours", "must be in 1..1000");
  if (!(knn_library_s >= 0) || !std::isfinite(knn_library_s)) throw InvalidArgument("knn_library_s", "must be >= 0 s (0: all the past)");
  if (!(adaptive_cycles_kept > 0)) throw InvalidArgument("adaptive_cycles_kept", "must be > 0");
  fit.validate();
}

namespace {

// z at time T by linear interpolation (T within [t.front(), t.back()]).
double interp(const std::vector<double>& t, const std::vector<double>& z, double T) {
  auto it = std::upper_bound(t.begin(), t.end(), T);
  if (it == t.begin()) return z.front();
  if (it == t.end()) return z.back();
  const std::size_t j = static_cast<std::size_t>(it - t.begin());
  const double a = (T - t[j - 1]) / (t[j] - t[j - 1]);
  return (1 - a) * z[j - 1] + a * z[j];
}

// Online least squares: at sample i, fits w on the pairs (features(j), z(t_j + h)) whose target
// is already observed (t_j + h <= t_i) within the last `window` seconds, and returns w . features(i).
class OnlineLeastSquares {
 public:
  OnlineLeastSquares(const std::vector<double>& t, const std::vector<double>& z, int first, double h, double window,
                     double ridge)
      : t_(t), z_(z), first_(first), h_(h), window_(window), ridge_(ridge) {}

  // features(j, out) fills out (size k); returns false when j has no features.
  double predict(std::size_t i, int k, const std::function<bool(std::size_t, Eigen::VectorXd&)>& features) const {
    Eigen::MatrixXd A = Eigen::MatrixXd::Zero(k, k);
    Eigen::VectorXd b = Eigen::VectorXd::Zero(k), x(k);
    int pairs = 0;
    for (std::size_t j = i; j-- > static_cast<std::size_t>(first_);) {
      if (t_[j] + h_ > t_[i]) continue;
      if (t_[j] < t_[i] - window_) break;
      if (!features(j, x)) continue;
      A.noalias() += x * x.transpose();
      b += x * interp(t_, z_, t_[j] + h_);
      ++pairs;
    }
    if (!features(i, x)) return NAN;
    if (pairs < 2 * k) return NAN;
    const double lambda = ridge_ * std::max(1e-12, A.diagonal().mean());
    A.diagonal().array() += lambda;
    const Eigen::VectorXd w = A.ldlt().solve(b);
    return w.allFinite() ? w.dot(x) : NAN;
  }

 private:
  const std::vector<double>& t_;
  const std::vector<double>& z_;
  int first_;
  double h_, window_, ridge_;
};

HorizonError score(const std::vector<double>& pred, const std::vector<double>& t, const std::vector<double>& z,
                   double h, std::size_t first) {
  HorizonError e;
  e.horizon_s = h;
  double s2 = 0, s1 = 0, mx = 0;
  std::size_t n = 0;
  for (std::size_t i = first; i < t.size(); ++i) {
    if (t[i] + h > t.back() || !std::isfinite(pred[i])) continue;
    const double d = pred[i] - interp(t, z, t[i] + h);
    s2 += d * d;
    s1 += std::abs(d);
    mx = std::max(mx, std::abs(d));
    ++n;
  }
  e.samples = n;
  if (n > 0) {
    e.rmse_mm = std::sqrt(s2 / static_cast<double>(n));
    e.mae_mm = s1 / static_cast<double>(n);
    e.max_mm = mx;
  }
  return e;
}


// Forecast combination: at sample i, each source's prediction weighted by the inverse of its
// realised squared error over the predictions of the last `window` s whose target is observed
// (equal weights until 5 such predictions exist). A source without a prediction is left out.
std::vector<std::vector<double>> combine(const std::vector<const std::vector<std::vector<double>>*>& src,
                                         const std::vector<double>& t, const std::vector<double>& z,
                                         const std::vector<double>& horizons, std::size_t first, double window) {
  std::vector<std::vector<double>> out(horizons.size(), std::vector<double>(t.size(), NAN));
  for (std::size_t k = 0; k < horizons.size(); ++k) {
    const double h = horizons[k];
    for (std::size_t i = first; i < t.size(); ++i) {
      if (t[i] + h > t.back()) continue;
      std::vector<double> e(src.size(), 0.0);
      int ne = 0;
      for (std::size_t j = i; j-- > first;) {
        if (t[j] + h > t[i]) continue;
        if (t[j] < t[i] - window) break;
        bool all = true;
        for (const auto* p : src) all = all && std::isfinite((*p)[k][j]);
        if (!all) continue;
        const double truth = interp(t, z, t[j] + h);
        for (std::size_t q = 0; q < src.size(); ++q) e[q] += std::pow((*src[q])[k][j] - truth, 2);
        ++ne;
      }
      double sw = 0, sv = 0;
      for (std::size_t q = 0; q < src.size(); ++q) {
        const double v = (*src[q])[k][i];
        if (!std::isfinite(v)) continue;
        const double w = ne >= 5 ? 1.0 / std::max(e[q], 1e-12) : 1.0;
        sw += w;
        sv += w * v;
      }
      if (sw > 0) out[k][i] = sv / sw;
    }
  }
  return out;
}

// Breath-shape nearest neighbours (a nonlinear, nonparametric predictor: the plateau-then-inhale
// dynamics of a real breath that a linear AR cannot represent). The state at t_j is the trace over
// the last embedding_s, sampled at `points` times, relative to z_j; the prediction at t_i is z_i
// plus the inverse-distance-weighted mean of z(t_j + h) - z_j over the K nearest past states
// whose target is observed (t_j + h <= t_i).
std::vector<std::vector<double>> knn_predict(const std::vector<double>& t, const std::vector<double>& z,
                                             const PredictSettings& s, std::size_t first) {
  const std::size_t N = t.size(), H = s.horizons_s.size(), E = static_cast<std::size_t>(s.knn_points);
  const std::size_t K = static_cast<std::size_t>(s.knn_neighbours);
  std::vector<double> state(N * E, NAN);
  std::vector<char> ok(N, 0);
  for (std::size_t j = 0; j < N; ++j) {
    if (t[j] - s.knn_embedding_s < t.front()) continue;
    for (std::size_t q = 0; q < E; ++q)
      state[j * E + q] = interp(t, z, t[j] - s.knn_embedding_s * static_cast<double>(q + 1) / static_cast<double>(E)) - z[j];
    ok[j] = 1;
  }
  std::vector<std::vector<double>> out(H, std::vector<double>(N, NAN));
  std::vector<std::pair<double, double>> cand;
  for (std::size_t k = 0; k < H; ++k) {
    const double h = s.horizons_s[k];
    for (std::size_t i = first; i < N; ++i) {
      if (t[i] + h > t.back() || !ok[i]) continue;
      cand.clear();
      for (std::size_t j = i; j-- > 0;) {
        if (s.knn_library_s > 0 && t[j] < t[i] - s.knn_library_s) break;
        if (!ok[j] || t[j] + h > t[i]) continue;
        double d2 = 0;
        for (std::size_t q = 0; q < E; ++q) d2 += std::pow(state[j * E + q] - state[i * E + q], 2);
        cand.emplace_back(d2, interp(t, z, t[j] + h) - z[j]);
      }
      if (cand.size() < K) continue;
      std::partial_sort(cand.begin(), cand.begin() + static_cast<std::ptrdiff_t>(K), cand.end());
      // Distances in mm^2 summed over E points; the 1e-3 floor keeps an exact repeat finite.
      double sw = 0, sv = 0;
      for (std::size_t q = 0; q < K; ++q) {
        const double w = 1.0 / (cand[q].first + 1e-3);
        sw += w;
        sv += w * cand[q].second;
      }
      out[k][i] = z[i] + sv / sw;
    }
  }
  return out;
}

}  // namespace

PredictionRun predict_motion(const std::vector<double>& t_s, const std::vector<Eigen::Vector3d>& d, double fps,
                             const PredictSettings& s, const ProgressFn& progress) {
  s.validate();
  if (t_s.size() != d.size()) throw InvalidArgument("trace", fmt::format("{} times but {} displacements", t_s.size(), d.size()));
  if (!(fps > 0)) throw InvalidArgument("fps", "must be > 0");
  for (std::size_t i = 1; i < t_s.size(); ++i)
    if (!(t_s[i] > t_s[i - 1])) throw InvalidArgument("trace", fmt::format("times must increase (sample {})", i));
  PredictionRun run;
  const std::size_t N = t_s.size();
  std::size_t L = 0;
  while (L < N && t_s[L] - t_s.front() <= s.learn_s) ++L;
  const double h_max = *std::max_element(s.horizons_s.begin(), s.horizons_s.end());
  if (L < 8) throw InvalidArgument("learn_s", fmt::format("{} s holds only {} samples; need >= 8", s.learn_s, L));
  if (L + 10 > N || t_s.back() - t_s[L] < 2 * h_max)
    throw InvalidArgument("learn_s", fmt::format("{} s leaves {} samples ({:.1f} s) to predict; the trace is {:.1f} s long",
                                                 s.learn_s, N - L, t_s.back() - t_s[std::min(L, N - 1)], t_s.back() - t_s.front()));
  run.learn_samples = L;
  std::vector<double> tf(N);
  for (std::size_t i = 0; i < N; ++i) tf[i] = (t_s[i] - t_s.front()) * fps;
  run.learned = fit_motion(std::vector<double>(tf.begin(), tf.begin() + static_cast<std::ptrdiff_t>(L)),
                           std::vector<Eigen::Vector3d>(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(L)), fps, s.fit);
  const Eigen::Vector3d dir = run.learned.pca.direction_cam;
  run.t_s = t_s;
  run.z_mm.resize(N);
  for (std::size_t i = 0; i < N; ++i) run.z_mm[i] = dir.dot(d[i]);
  const auto& t = run.t_s;
  const auto& z = run.z_mm;
  const std::size_t H = s.horizons_s.size();
  const int p = s.ar_order;
  auto blank = [&](const std::string& name, const std::string& desc) {
    PredictorResult r;
    r.name = name;
    r.description = desc;
    r.predictions.assign(H, std::vector<double>(N, NAN));
    return r;
  };
  PredictorResult persistence = blank("persistence", "the last sample");
  PredictorResult ar = blank("ar", fmt::format("linear autoregression on the last {} samples, least squares refitted at "
                                               "every sample on the last {:.0f} s", p, s.ar_window_s));
  PredictorResult session = blank("eq1-session", "Eq. (1) learned, phase-only online update every tau/2 on the last "
                                                 "2 cycles (the session's)");
  PredictorResult adaptive = blank(
      "eq1-adaptive",
      fmt::format("Eq. (1) learned, phase + offset + amplitude{} updated at every sample on the last {:g} cycles; its "
                  "predictions corrected by a least-squares regression on them and the last {} samples (refitted "
                  "online){}",
                  s.adaptive_period ? " + period" : "", s.adaptive_cycles_kept, p,
                  s.combine_window_s > 0 ? fmt::format(", combined with the AR by inverse recent error ({:g} s)", s.combine_window_s)
                                         : std::string()));
  PredictorResult knn = blank(
      "knn", fmt::format("breath-shape nearest neighbours: the last {:g} s ({} points, relative to the current sample) "
                         "matched against every past state whose future is observed{}; the weighted mean of the {} "
                         "nearest ones' h-s increments",
                         s.knn_embedding_s, s.knn_points,
                         s.knn_library_s > 0 ? fmt::format(" (last {:g} s)", s.knn_library_s) : std::string(),
                         s.knn_neighbours));
  PredictorResult combined = blank(
      "combined", fmt::format("ar, the Eq. (1)-corrected regression of eq1-adaptive and knn, weighted by the inverse of "
                              "their realised squared errors over the last {:g} s", s.combine_window_s));
  auto ar_features = [&](std::size_t j, Eigen::VectorXd& x) {
    if (j + 1 < static_cast<std::size_t>(p)) return false;
    for (int k = 0; k < p; ++k) x[k] = z[j - static_cast<std::size_t>(k)];
    x[p] = 1.0;
    return true;
  };
  std::vector<OnlineLeastSquares> ols;
  for (double h : s.horizons_s) ols.emplace_back(t, z, 0, h, s.ar_window_s, s.ridge);

  const bool have_model = run.learned.fit.converged;
  std::optional<OnlinePhaseUpdater> up_session, up_adaptive;
  const cv::Matx33d K(1, 0, 0, 0, 1, 0, 0, 0, 1);  // samples are added directly (no PnP)
  BreathingModel learned_model = run.learned.fit.model;
  if (have_model) {
    up_session.emplace(learned_model, dir, K);
    OnlineUpdateSettings ad;
    ad.update_offset = ad.update_amplitude = true;
    ad.update_period = s.adaptive_period;
    ad.cycles_kept = s.adaptive_cycles_kept;
    ad.min_window_cycles = std::min(ad.min_window_cycles, ad.cycles_kept);
    up_adaptive.emplace(learned_model, dir, K, cv::Mat(), ad);
    for (std::size_t i = 0; i < L; ++i) {
      up_session->add_sample(tf[i], z[i]);
      up_adaptive->add_sample(tf[i], z[i]);
    }
  }
  // The adaptive model's prediction for t_j + h and its value at t_j, as known at t_j (frozen:
  // the correction learns how far the model's own past predictions were off).
  std::vector<std::vector<double>> m_ahead(H, std::vector<double>(N, NAN)), m_now(H, std::vector<double>(N, NAN));
  if (have_model)
    for (std::size_t j = 0; j < L; ++j)
      for (std::size_t k = 0; k < H; ++k) {
        m_ahead[k][j] = learned_model.at_frame(tf[j] + s.horizons_s[k] * fps);
        m_now[k][j] = learned_model.at_frame(tf[j]);
      }
  std::vector<std::vector<double>> arx(H, std::vector<double>(N, NAN));
  double next_session_update = tf[L];
  for (std::size_t i = L; i < N; ++i) {
    if ((i - L) % 64 == 0) report(progress, i - L, 2 * (N - L));
    // Sample i arrives: the online updates see it, then every predictor predicts from it.
    if (have_model) {
      up_session->add_sample(tf[i], z[i]);
      up_adaptive->add_sample(tf[i], z[i]);
      if (tf[i] >= next_session_update) {
        up_session->update();
        next_session_update = tf[i] + learned_model.tau_frames / 2;
      }
      const PhaseUpdate u = up_adaptive->update();
      ++run.updates;
      if (!u.converged) ++run.failed_updates;
    }
    for (std::size_t k = 0; k < H; ++k) {
      const double h = s.horizons_s[k];
      if (t[i] + h > t.back()) continue;
      persistence.predictions[k][i] = z[i];
      ar.predictions[k][i] = ols[k].predict(i, p + 1, ar_features);
      if (!have_model) continue;
      const double th = tf[i] + h * fps;
      session.predictions[k][i] = up_session->model().at_frame(th);
      const BreathingModel& m = up_adaptive->model();
      m_ahead[k][i] = m.at_frame(th);
      m_now[k][i] = m.at_frame(tf[i]);
      auto arx_features = [&](std::size_t j, Eigen::VectorXd& x) {
        if (!ar_features(j, x) || !std::isfinite(m_ahead[k][j])) return false;
        x[p + 1] = m_ahead[k][j];
        x[p + 2] = m_now[k][j];
        return true;
      };
      double v = ols[k].predict(i, p + 3, arx_features);
      if (!std::isfinite(v)) v = m.at_frame(th);
      arx[k][i] = v;
    }
  }
  // eq1-adaptive: the model-corrected regression combined with the AR; knn from the breath's
  // shape; combined: all three (each combination by inverse recent realised error).
  adaptive.predictions = s.combine_window_s > 0 ? combine({&arx, &ar.predictions}, t, z, s.horizons_s, L, s.combine_window_s) : arx;
  if (!have_model) adaptive.predictions.assign(H, std::vector<double>(N, NAN));
  report(progress, N - L, 2 * (N - L));  // the second half: the nearest-neighbour search
  knn.predictions = knn_predict(t, z, s, L);
  combined.predictions = have_model ? combine({&ar.predictions, &arx, &knn.predictions}, t, z, s.horizons_s, L, s.combine_window_s)
                                    : combine({&ar.predictions, &knn.predictions}, t, z, s.horizons_s, L, s.combine_window_s);
  for (PredictorResult* r : {&persistence, &ar, &session, &adaptive, &knn, &combined}) {
    for (std::size_t k = 0; k < H; ++k) r->errors.push_back(score(r->predictions[k], t, z, s.horizons_s[k], L));
    run.predictors.push_back(std::move(*r));
  }
  report(progress, 2 * (N - L), 2 * (N - L));
  return run;
}

}  // namespace mcscan::motion
