#include "mcscan/motion/fit.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <cmath>
#include <fmt/format.h>
#include <future>
#include <numeric>

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"
#include "mcscan/motion/spectrum.h"

namespace mcscan::motion {

void FitSettings::validate() const {
  if (n < 0 || n > 8) throw InvalidArgument("n", "must be 1..8, or 0 for automatic (got " + std::to_string(n) + ")");
  if (!(min_cycles > 0)) throw InvalidArgument("min_cycles", "must be > 0");
  if (!(min_amplitude_mm >= 0)) throw InvalidArgument("min_amplitude_mm", "must be >= 0");
  if (!(tau_min_frames >= 2)) throw InvalidArgument("tau_min_frames", "must be >= 2 frames");
  if (!(tau_max_frames == 0 || tau_max_frames > tau_min_frames))
    throw InvalidArgument("tau_max_frames", "must be 0 (automatic) or > tau_min_frames");
  if (max_iterations < 1) throw InvalidArgument("max_iterations", "must be >= 1");
  if (!(poor_fit_r2 <= 1)) throw InvalidArgument("poor_fit_r2", "must be <= 1");
  if (!(min_r2 <= poor_fit_r2)) throw InvalidArgument("min_r2", "must be <= poor_fit_r2");
  if (!(period_min_s > 0)) throw InvalidArgument("period_min_s", "must be > 0");
  if (!(period_max_s > period_min_s)) throw InvalidArgument("period_max_s", "must be > period_min_s");
  if (!(max_period_cv > 0)) throw InvalidArgument("max_period_cv", "must be > 0");
  if (!(max_period_mismatch > 0)) throw InvalidArgument("max_period_mismatch", "must be > 0");
}

double FitResult::at_frame(double t) const { return model.at_frame(t) + drift_mm_per_frame * (t - t_last_frames); }

namespace {

// Eq. (1) residual for one sample; parameters in separate blocks so the covariance reads per parameter.
struct Eq1Residual {
  Eq1Residual(double t, double z, int n) : t_(t), z_(z), n_(n) {}
  template <typename T>
  bool operator()(const T* z0, const T* b, const T* tau, const T* phi, T* r) const {
    r[0] = breathing_eq1(T(t_), z0[0], b[0], tau[0], phi[0], n_) - T(z_);
    return true;
  }
  double t_, z_;
  int n_;
};
// Eq. (1) on a linear baseline: z0 + c (t - t_ref) - b cos^2n(...).
struct Eq1DriftResidual {
  Eq1DriftResidual(double t, double z, int n, double t_ref) : t_(t), z_(z), t_ref_(t_ref), n_(n) {}
  template <typename T>
  bool operator()(const T* z0, const T* b, const T* tau, const T* phi, const T* c, T* r) const {
    r[0] = breathing_eq1(T(t_), z0[0], b[0], tau[0], phi[0], n_) + c[0] * T(t_ - t_ref_) - T(z_);
    return true;
  }
  double t_, z_, t_ref_;
  int n_;
};

double wrap_phase(double phi) {  // Eq. (1) has period pi in phi
  double w = std::fmod(phi, M_PI);
  if (w < 0) w += M_PI;
  return w;
}

double percentile(std::vector<double> v, double q) {
  const std::size_t k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

void check_input(const std::vector<double>& t, const std::vector<double>& z) {
  if (t.size() != z.size())
    throw InvalidArgument("trace", fmt::format("{} times but {} values", t.size(), z.size()));
  if (t.size() < 8) throw InvalidArgument("trace", fmt::format("needs at least 8 samples (got {})", t.size()));
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i]) || !std::isfinite(z[i]))
      throw InvalidArgument("trace", fmt::format("non-finite value at sample {}", i));
    if (i > 0 && !(t[i] > t[i - 1]))
      throw InvalidArgument("trace", fmt::format("times must increase (sample {}: {} after {})", i, t[i], t[i - 1]));
  }
}

struct GridBest {
  double cost = INFINITY, z0 = 0, b = 0, tau = 0, phi = 0;
};

// The cosines of a scan, cos(pi t_k / tau - phi) for every (tau, phi, k): they do not depend on n
// or the drift, so the candidates of one initial period share them (the same values, computed
// once instead of 8 times; kept only up to 32 MB, otherwise computed in the scan).
struct ScanGrid {
  double tau_lo = 0, tau_hi = 0;
  int tau_steps = 0, phi_steps = 0;
  std::vector<double> cos;  // [(it * phi_steps + ip) * samples + k]; empty: not kept
  double tau(int it) const {
    return tau_lo * std::pow(tau_hi / tau_lo, tau_steps > 1 ? double(it) / (tau_steps - 1) : 0.0);
  }
  double phi(int ip) const { return M_PI * ip / phi_steps; }
};
ScanGrid scan_grid(const std::vector<double>& t, double tau_lo, double tau_hi, int tau_steps, int phi_steps) {
  ScanGrid g{tau_lo, tau_hi, tau_steps, phi_steps, {}};
  const std::size_t values = std::size_t(tau_steps) * std::size_t(phi_steps) * t.size();
  if (values * sizeof(double) > (32u << 20)) return g;
  g.cos.resize(values);
  double* c = g.cos.data();
  for (int it = 0; it < tau_steps; ++it) {
    const double tau = g.tau(it);
    for (int ip = 0; ip < phi_steps; ++ip) {
      const double phi = g.phi(ip);
      for (std::size_t k = 0; k < t.size(); ++k) *c++ = std::cos(M_PI * t[k] / tau - phi);
    }
  }
  return g;
}

// Scan of (tau, phi); z0 and b are linear given the pair, solved in closed form (b > 0 only).
GridBest scan(const std::vector<double>& t, const std::vector<double>& z, int n, const ScanGrid& grid) {
  GridBest best;
  const double N = static_cast<double>(t.size());
  double Sz = 0, Szz = 0;
  for (double v : z) { Sz += v; Szz += v * v; }
  const double* kept = grid.cos.empty() ? nullptr : grid.cos.data();
  for (int it = 0; it < grid.tau_steps; ++it) {
    const double tau = grid.tau(it);
    for (int ip = 0; ip < grid.phi_steps; ++ip) {
      const double phi = grid.phi(ip);
      double Sc = 0, Scc = 0, Szc = 0;
      for (std::size_t k = 0; k < t.size(); ++k) {
        const double cc = kept ? *kept++ : std::cos(M_PI * t[k] / tau - phi);
        double p = 1, c2 = cc * cc;
        for (int i = 0; i < n; ++i) p *= c2;
        Sc += p; Scc += p * p; Szc += z[k] * p;
      }
      // z ~ z0 - b c: normal equations [N -Sc; -Sc Scc] [z0 b]' = [Sz -Szc]'
      const double det = N * Scc - Sc * Sc;
      if (det <= 1e-12 * N * N) continue;
      const double z0 = (Sz * Scc - Sc * Szc) / det;
      const double b = (Sc * Sz - N * Szc) / det;
      if (b <= 0) continue;
      const double sse = Szz + N * z0 * z0 + b * b * Scc - 2 * z0 * Sz + 2 * b * Szc - 2 * z0 * b * Sc;
      if (sse < best.cost) best = {sse, z0, b, tau, phi};
    }
  }
  return best;
}

// One candidate: n, initial period, drift on/off. No gates (they run on the retained candidate).
FitResult fit_candidate(const std::vector<double>& t, const std::vector<double>& z, double fps, const FitSettings& s,
                        int n, const ScanGrid& grid, double tau_lo, double tau_hi, double sst, bool drift) {
  FitResult r;
  r.samples = t.size();
  r.model.fps = fps;
  r.model.n = n;
  r.t_last_frames = t.back();
  const double duration = t.back() - t.front();
  // With drift, the scan runs on the linearly detrended series (the drift is linear given tau, phi).
  const std::vector<double> zs = drift ? remove_linear_trend(t, z) : z;
  GridBest g = scan(t, zs, n, grid);
  if (!std::isfinite(g.cost)) {
    r.message = "no positive-amplitude Eq. (1) model fits the data";
    return r;
  }
  double z0 = g.z0, b = g.b, tau = g.tau, phi = g.phi, c = 0;
  const double t_ref = t.back();
  if (drift) {  // back onto the raw series: the trend removed by remove_linear_trend
    const std::vector<double> d = remove_linear_trend(t, z);
    double st = 0, stt = 0, sz = 0, stz = 0;
    const double N = static_cast<double>(t.size());
    for (std::size_t k = 0; k < t.size(); ++k) {
      const double tr = z[k] - d[k];  // the line
      st += t[k]; stt += t[k] * t[k]; sz += tr; stz += t[k] * tr;
    }
    c = (N * stz - st * sz) / std::max(1e-300, N * stt - st * st);
    z0 += (sz - c * st) / N + c * t_ref;
  }
  ceres::Problem problem;
  for (std::size_t k = 0; k < t.size(); ++k) {
    if (drift)
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Eq1DriftResidual, 1, 1, 1, 1, 1, 1>(
                                   new Eq1DriftResidual(t[k], z[k], n, t_ref)),
                               nullptr, &z0, &b, &tau, &phi, &c);
    else
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Eq1Residual, 1, 1, 1, 1, 1>(new Eq1Residual(t[k], z[k], n)),
                               nullptr, &z0, &b, &tau, &phi);
  }
  problem.SetParameterLowerBound(&tau, 0, std::max(2.0, 0.8 * tau_lo));
  problem.SetParameterUpperBound(&tau, 0, 1.25 * tau_hi);
  ceres::Solver::Options opt;
  opt.minimizer_type = ceres::TRUST_REGION;
  opt.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  opt.linear_solver_type = ceres::DENSE_QR;
  opt.max_num_iterations = s.max_iterations;
  opt.function_tolerance = 1e-12;
  opt.parameter_tolerance = 1e-12;
  opt.gradient_tolerance = 1e-14;
  opt.logging_type = ceres::SILENT;
  opt.minimizer_progress_to_stdout = false;
  opt.num_threads = 1;
  ceres::Solver::Summary sum;
  ceres::Solve(opt, &problem, &sum);
  r.iterations = static_cast<int>(sum.iterations.size());

  r.model.z0_mm = z0;
  r.model.b_mm = b;
  r.model.tau_frames = tau;
  r.model.phi_rad = wrap_phase(phi);
  r.drift_mm_per_frame = c;
  const double sse = 2.0 * sum.final_cost;
  const double N = static_cast<double>(t.size());
  const int k = drift ? 5 : 4;
  r.rms_residual_mm = std::sqrt(sse / N);
  r.r_squared = sst > 0 ? 1.0 - sse / sst : 0.0;
  r.bic = N * std::log(std::max(sse / N, 1e-300)) + k * std::log(N);
  r.cycles = duration / tau;

  if (s.compute_covariance && sum.IsSolutionUsable() && static_cast<int>(t.size()) > k) {
    ceres::Covariance::Options copt;
    copt.algorithm_type = ceres::DENSE_SVD;
    copt.null_space_rank = -1;  // drop tiny singular values instead of failing
    copt.num_threads = 1;
    ceres::Covariance cov(copt);
    std::vector<std::pair<const double*, const double*>> blocks{{&z0, &z0}, {&b, &b}, {&tau, &tau}, {&phi, &phi}};
    if (cov.Compute(blocks, &problem)) {
      const double sigma2 = sse / static_cast<double>(t.size() - static_cast<std::size_t>(k));
      auto se = [&](const double* p) {
        double v = NAN;
        cov.GetCovarianceBlock(p, p, &v);
        return v >= 0 ? std::sqrt(v * sigma2) : NAN;
      };
      r.std_error = {se(&z0), se(&b), se(&tau), se(&phi)};
    }
  }
  // Usable: the gates decide the rest. An LM that ran out of iterations on a near-exact fit is
  // still a solution (the scan started it next to the optimum).
  if (!sum.IsSolutionUsable() || sum.termination_type == ceres::FAILURE || !std::isfinite(sse)) {
    r.message = "Levenberg-Marquardt failed: " + sum.message;
    r.bic = INFINITY;
  } else if (!(b > 0) || !std::isfinite(b)) {
    r.message = fmt::format("amplitude b = {:.4g} mm is not positive", b);
    r.bic = INFINITY;
  } else {
    r.converged = true;  // provisional: apply_gates
  }
  return r;
}

// The gates, on the retained candidate: data cycles, R^2, amplitude; then poor-fit reasons.
void apply_gates(FitResult& r, const FitSettings& s, double duration, double tau_lo, double tau_hi) {
  if (!r.converged) return;
  r.converged = false;
  const double tau = r.model.tau_frames, b = r.model.b_mm;
  const CycleStats& c = r.data_cycles;
  if (tau < tau_lo * 0.9 || tau > tau_hi * 1.1) {
    r.message = fmt::format("period {:.2f} frames left the searched range [{:.1f}, {:.1f}]", tau, tau_lo, tau_hi);
  } else if (c.cycles < s.min_cycles) {
    r.message = fmt::format("only {:.0f} breathing cycles in the data ({} down and {} up crossings of the mid level in "
                            "{:.1f} frames; fitted period {:.1f} frames); need >= {:.1f}",
                            c.cycles, c.down_crossings, c.up_crossings, duration, tau, s.min_cycles);
  } else if (r.r_squared < s.min_r2) {
    r.message = fmt::format("no periodic motion: Eq. (1) explains only R^2 = {:.2f} of the variance", r.r_squared);
  } else if (b < s.min_amplitude_mm) {
    r.message = fmt::format("no motion: amplitude {:.4f} mm below {:.4f} mm", b, s.min_amplitude_mm);
  } else {
    r.converged = true;
    r.message.clear();
    std::vector<std::string> why;
    if (r.r_squared < s.poor_fit_r2)
      why.push_back(fmt::format("R^2 = {:.2f} < {:.2f}, RMS residual {:.3f} mm = {:.0f}% of b", r.r_squared, s.poor_fit_r2,
                                r.rms_residual_mm, 100 * r.rms_residual_mm / b));
    if (c.periods >= 2 && c.period_cv() > s.max_period_cv)
      why.push_back(fmt::format("the period varies {:.0f}% (std/mean) from cycle to cycle ({:.1f}-{:.1f} frames)",
                                100 * c.period_cv(), c.period_min_frames, c.period_max_frames));
    if (c.periods >= 1 && std::abs(tau / c.period_median_frames - 1) > s.max_period_mismatch)
      why.push_back(fmt::format("fitted period {:.1f} frames disagrees with the data's cycles (median {:.1f} frames)", tau,
                                c.period_median_frames));
    if (!why.empty()) {
      r.poor_fit = true;
      r.poor_fit_reason = why.front();
      for (std::size_t i = 1; i < why.size(); ++i) r.poor_fit_reason += "; " + why[i];
      r.message = "poor fit: " + r.poor_fit_reason + "; the motion is irregular (period/amplitude variation or baseline wander)";
    }
  }
}

}  // namespace

double dominant_period_frames(const std::vector<double>& t, const std::vector<double>& z0, double tau_min,
                              double tau_max) {
  check_input(t, z0);
  if (!(tau_min > 0 && tau_max > tau_min)) throw InvalidArgument("tau_max_frames", "must exceed tau_min_frames");
  // Linear trend removed (baseline wander would otherwise dominate the low frequencies).
  const std::vector<double> z = remove_linear_trend(t, z0);
  // The periodogram of the series resampled uniformly (one zero-padded FFT, O(N log N)).
  double step = 1;
  const std::vector<double> u = resample_uniform(t, z, step);
  return power_spectrum(u, step, tau_max).peak_period(tau_min, tau_max, /*interior_only=*/false);
}

FitResult fit_breathing(const std::vector<double>& t, const std::vector<double>& z, double fps,
                        const FitSettings& s) {
  s.validate();
  check_input(t, z);
  if (!(fps > 0) || !std::isfinite(fps)) throw InvalidArgument("fps", "must be > 0");
  FitResult fail;
  fail.samples = t.size();
  fail.model.fps = fps;
  fail.model.n = s.n == 0 ? 3 : s.n;
  fail.t_last_frames = t.back();
  const double duration = t.back() - t.front();
  const double p2p = percentile(z, 0.99) - percentile(z, 0.01);
  if (p2p < s.min_amplitude_mm) {
    fail.message = fmt::format("no motion: peak-to-peak {:.4f} mm is below min_amplitude_mm {:.4f}", p2p, s.min_amplitude_mm);
    return fail;
  }
  const double tau_lo = std::max(s.tau_min_frames, s.period_min_s * fps);
  const double tau_hi = std::min({s.tau_max_frames > 0 ? s.tau_max_frames : duration, s.period_max_s * fps, duration});
  if (!(tau_hi > tau_lo)) {
    fail.message = fmt::format("trace too short: {:.1f} frames, shortest period searched {:.1f}", duration, tau_lo);
    return fail;
  }
  std::vector<double> cands = period_candidates(t, z, tau_lo, tau_hi);
  fail.candidate_tau_frames = cands;
  if (cands.empty()) {
    fail.data_cycles = detect_cycles(t, z, 0.0);
    fail.message = fmt::format("no periodic motion: no breathing cycles with a period in [{:.2f}, {:.2f}] s in the "
                               "data (the autocorrelation has no peak there)", tau_lo / fps, tau_hi / fps);
    return fail;
  }
  fail.spectral_tau_frames = cands.front();
  const double mz = std::accumulate(z.begin(), z.end(), 0.0) / static_cast<double>(z.size());
  double sst = 0;
  for (double v : z) sst += (v - mz) * (v - mz);

  FitResult best;
  bool have = false;
  std::vector<double> rms;
  const int n_lo = s.n == 0 ? 1 : s.n, n_hi = s.n == 0 ? 4 : s.n;
  std::vector<ScanGrid> grids;  // one per initial period (the scan range around it)
  for (double c : cands) grids.push_back(scan_grid(t, std::max(tau_lo, 0.75 * c), std::min(tau_hi, 1.33 * c), 49, 40));
  for (int n = n_lo; n <= n_hi; ++n) {
    double best_n = INFINITY;
    for (std::size_t ci = 0; ci < cands.size(); ++ci)
      for (bool drift : {false, true}) {
        if (drift && !s.drift) continue;
        FitResult r = fit_candidate(t, z, fps, s, n, grids[ci], tau_lo, tau_hi, sst, drift);
        if (r.converged) best_n = std::min(best_n, r.rms_residual_mm);
        if (!have || r.bic < best.bic) {
          best = std::move(r);
          have = true;
        }
      }
    rms.push_back(best_n);
  }
  if (!std::isfinite(best.bic)) {
    fail.message = best.message.empty() ? "no Eq. (1) candidate could be fitted" : best.message;
    fail.data_cycles = detect_cycles(t, z, cands.front());
    return fail;
  }
  best.spectral_tau_frames = cands.front();
  best.candidate_tau_frames = cands;
  best.data_cycles = detect_cycles(t, z, best.model.tau_frames);
  apply_gates(best, s, duration, tau_lo, tau_hi);
  if (s.n == 0) best.rms_by_n = rms;
  return best;
}

MotionFit fit_motion(const std::vector<double>& t, const std::vector<Eigen::Vector3d>& d, double fps,
                     const FitSettings& s) {
  s.validate();
  MotionFit out;
  out.pca = principal_motion(d);
  PcaResult flipped = out.pca;
  flipped.flip();
  // The two signs are independent fits: with two cores the flipped one runs on a second thread
  // (the same results).
  std::future<FitResult> neg_async;
  if (thread_budget(2) >= 2)
    neg_async = std::async(std::launch::async, [&] { return fit_breathing(t, flipped.projection_mm, fps, s); });
  FitResult pos;
  try {
    pos = fit_breathing(t, out.pca.projection_mm, fps, s);
  } catch (...) {
    if (neg_async.valid()) neg_async.wait();
    throw;
  }
  FitResult neg = neg_async.valid() ? neg_async.get() : fit_breathing(t, flipped.projection_mm, fps, s);
  // By the information criterion only (the same number of parameters: the residual), never by
  // which candidate passed the gates.
  auto score = [](const FitResult& r) { return std::isfinite(r.bic) ? r.bic : INFINITY; };
  const bool take_neg = score(neg) < score(pos) - 1e-9 * std::abs(score(pos));
  if (take_neg) {
    out.pca = std::move(flipped);
    out.fit = std::move(neg);
  } else {
    out.fit = std::move(pos);
  }
  return out;
}

}  // namespace mcscan::motion
