#include "mcscan/motion/fit.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <cmath>
#include <fmt/format.h>
#include <numeric>

#include "mcscan/core/error.h"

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
}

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

// Scan of (tau, phi); z0 and b are linear given the pair, solved in closed form (b > 0 only).
GridBest scan(const std::vector<double>& t, const std::vector<double>& z, int n, double tau_lo,
              double tau_hi, int tau_steps, int phi_steps) {
  GridBest best;
  const double N = static_cast<double>(t.size());
  double Sz = 0, Szz = 0;
  for (double v : z) { Sz += v; Szz += v * v; }
  std::vector<double> c(t.size());
  for (int it = 0; it < tau_steps; ++it) {
    const double tau = tau_lo * std::pow(tau_hi / tau_lo, tau_steps > 1 ? double(it) / (tau_steps - 1) : 0.0);
    for (int ip = 0; ip < phi_steps; ++ip) {
      const double phi = M_PI * ip / phi_steps;
      double Sc = 0, Scc = 0, Szc = 0;
      for (std::size_t k = 0; k < t.size(); ++k) {
        const double cc = std::cos(M_PI * t[k] / tau - phi);
        double p = 1, c2 = cc * cc;
        for (int i = 0; i < n; ++i) p *= c2;
        c[k] = p;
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

FitResult fit_fixed_n(const std::vector<double>& t, const std::vector<double>& z, double fps,
                      const FitSettings& s, int n, double spectral_tau, double tau_lo, double tau_hi,
                      double sst) {
  FitResult r;
  r.samples = t.size();
  r.spectral_tau_frames = spectral_tau;
  r.model.fps = fps;
  r.model.n = n;
  const double duration = t.back() - t.front();

  GridBest g = scan(t, z, n, std::max(tau_lo, 0.7 * spectral_tau), std::min(tau_hi, 1.4 * spectral_tau), 57, 40);
  if (!std::isfinite(g.cost)) {
    r.message = "no positive-amplitude Eq. (1) model fits the data";
    return r;
  }
  double z0 = g.z0, b = g.b, tau = g.tau, phi = g.phi;
  ceres::Problem problem;
  for (std::size_t k = 0; k < t.size(); ++k)
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Eq1Residual, 1, 1, 1, 1, 1>(new Eq1Residual(t[k], z[k], n)),
                             nullptr, &z0, &b, &tau, &phi);
  problem.SetParameterLowerBound(&tau, 0, 2.0);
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
  const double sse = 2.0 * sum.final_cost;
  r.rms_residual_mm = std::sqrt(sse / static_cast<double>(t.size()));
  r.r_squared = sst > 0 ? 1.0 - sse / sst : 0.0;
  r.cycles = duration / tau;

  if (s.compute_covariance && sum.IsSolutionUsable() && t.size() > 4) {
    ceres::Covariance::Options copt;
    copt.algorithm_type = ceres::DENSE_SVD;
    copt.null_space_rank = -1;  // drop tiny singular values instead of failing
    copt.num_threads = 1;
    ceres::Covariance cov(copt);
    std::vector<std::pair<const double*, const double*>> blocks{{&z0, &z0}, {&b, &b}, {&tau, &tau}, {&phi, &phi}};
    if (cov.Compute(blocks, &problem)) {
      const double sigma2 = sse / static_cast<double>(t.size() - 4);
      auto se = [&](const double* p) {
        double v = NAN;
        cov.GetCovarianceBlock(p, p, &v);
        return v >= 0 ? std::sqrt(v * sigma2) : NAN;
      };
      r.std_error = {se(&z0), se(&b), se(&tau), se(&phi)};
    }
  }

  if (!sum.IsSolutionUsable() || sum.termination_type == ceres::FAILURE) {
    r.message = "Levenberg-Marquardt failed: " + sum.message;
  } else if (sum.termination_type == ceres::NO_CONVERGENCE) {
    r.message = fmt::format("Levenberg-Marquardt did not converge in {} iterations", s.max_iterations);
  } else if (!(b > 0) || !std::isfinite(b)) {
    r.message = fmt::format("amplitude b = {:.4g} mm is not positive", b);
  } else if (tau < tau_lo * 0.9 || tau > tau_hi * 1.1) {
    r.message = fmt::format("period {:.2f} frames left the searched range [{:.1f}, {:.1f}]", tau, tau_lo, tau_hi);
  } else if (r.cycles < s.min_cycles) {
    r.message = fmt::format("only {:.2f} breathing cycles (period {:.1f} frames in {:.1f} frames); need >= {:.1f}",
                            r.cycles, tau, duration, s.min_cycles);
  } else if (r.r_squared < s.min_r2) {
    r.message = fmt::format("no periodic motion: Eq. (1) explains only R^2 = {:.2f} of the variance", r.r_squared);
  } else if (b < s.min_amplitude_mm) {
    r.message = fmt::format("no motion: amplitude {:.4f} mm below {:.4f} mm", b, s.min_amplitude_mm);
  } else {
    r.converged = true;
    if (r.r_squared < s.poor_fit_r2) {
      r.poor_fit = true;
      r.message = fmt::format("poor fit: R^2 = {:.2f} < {:.2f}, RMS residual {:.3f} mm = {:.0f}% of b; the motion is "
                              "irregular (period/amplitude drift or baseline wander)",
                              r.r_squared, s.poor_fit_r2, r.rms_residual_mm, 100 * r.rms_residual_mm / b);
    }
  }
  return r;
}

}  // namespace

double dominant_period_frames(const std::vector<double>& t, const std::vector<double>& z0, double tau_min,
                              double tau_max) {
  check_input(t, z0);
  if (!(tau_min > 0 && tau_max > tau_min)) throw InvalidArgument("tau_max_frames", "must exceed tau_min_frames");
  // Remove the linear trend (baseline wander would otherwise dominate the low frequencies).
  const double N = static_cast<double>(t.size());
  const double mt = std::accumulate(t.begin(), t.end(), 0.0) / N;
  const double mz = std::accumulate(z0.begin(), z0.end(), 0.0) / N;
  double stz = 0, stt = 0;
  for (std::size_t k = 0; k < t.size(); ++k) { stz += (t[k] - mt) * (z0[k] - mz); stt += (t[k] - mt) * (t[k] - mt); }
  const double slope = stt > 0 ? stz / stt : 0;
  std::vector<double> z(t.size());
  for (std::size_t k = 0; k < t.size(); ++k) z[k] = z0[k] - mz - slope * (t[k] - mt);
  const double duration = t.back() - t.front();
  const double f_lo = 1.0 / tau_max, f_hi = 1.0 / tau_min;
  const double df = 1.0 / (8.0 * std::max(duration, tau_max));  // 8x zero padding
  const int nf = std::max(3, static_cast<int>(std::ceil((f_hi - f_lo) / df)) + 1);
  std::vector<double> power(static_cast<std::size_t>(nf));
  for (int i = 0; i < nf; ++i) {
    const double f = f_lo + (f_hi - f_lo) * i / (nf - 1);
    double re = 0, im = 0;
    for (std::size_t k = 0; k < t.size(); ++k) {
      const double a = 2 * M_PI * f * (t[k] - t.front());
      re += z[k] * std::cos(a);
      im -= z[k] * std::sin(a);
    }
    power[static_cast<std::size_t>(i)] = re * re + im * im;
  }
  const auto it = std::max_element(power.begin(), power.end());
  const int i = static_cast<int>(it - power.begin());
  double fi = i;
  if (i > 0 && i + 1 < nf) {  // parabolic refinement
    const double a = power[i - 1], b = power[i], c = power[i + 1];
    const double den = a - 2 * b + c;
    if (den < 0) fi = i + 0.5 * (a - c) / den;
  }
  return 1.0 / (f_lo + (f_hi - f_lo) * fi / (nf - 1));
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
  const double duration = t.back() - t.front();
  const double p2p = percentile(z, 0.99) - percentile(z, 0.01);
  if (p2p < s.min_amplitude_mm) {
    fail.message = fmt::format("no motion: peak-to-peak {:.4f} mm is below min_amplitude_mm {:.4f}", p2p, s.min_amplitude_mm);
    return fail;
  }
  const double tau_lo = s.tau_min_frames;
  const double tau_hi = s.tau_max_frames > 0 ? s.tau_max_frames : duration;
  if (!(tau_hi > tau_lo)) {
    fail.message = fmt::format("trace too short: {:.1f} frames, shortest period searched {:.1f}", duration, tau_lo);
    return fail;
  }
  const double spectral = dominant_period_frames(t, z, tau_lo, tau_hi);
  fail.spectral_tau_frames = spectral;
  const double mz = std::accumulate(z.begin(), z.end(), 0.0) / static_cast<double>(z.size());
  double sst = 0;
  for (double v : z) sst += (v - mz) * (v - mz);

  if (s.n != 0) return fit_fixed_n(t, z, fps, s, s.n, spectral, tau_lo, tau_hi, sst);
  FitResult best;
  std::vector<double> rms;
  for (int n = 1; n <= 4; ++n) {
    FitResult r = fit_fixed_n(t, z, fps, s, n, spectral, tau_lo, tau_hi, sst);
    rms.push_back(r.rms_residual_mm);
    const bool better = (r.converged && !best.converged) ||
                        (r.converged == best.converged && r.rms_residual_mm < best.rms_residual_mm) ||
                        std::isnan(best.rms_residual_mm);
    if (better) best = r;
  }
  best.rms_by_n = rms;
  return best;
}

MotionFit fit_motion(const std::vector<double>& t, const std::vector<Eigen::Vector3d>& d, double fps,
                     const FitSettings& s) {
  s.validate();
  MotionFit out;
  out.pca = principal_motion(d);
  FitResult pos = fit_breathing(t, out.pca.projection_mm, fps, s);
  PcaResult flipped = out.pca;
  flipped.flip();
  FitResult neg = fit_breathing(t, flipped.projection_mm, fps, s);
  auto score = [](const FitResult& r) {
    return std::isfinite(r.rms_residual_mm) ? r.rms_residual_mm : INFINITY;
  };
  const bool take_neg = (neg.converged && !pos.converged) ||
                        (neg.converged == pos.converged && score(neg) < score(pos) * (1 - 1e-9));
  if (take_neg) {
    out.pca = std::move(flipped);
    out.fit = std::move(neg);
  } else {
    out.fit = std::move(pos);
  }
  return out;
}

}  // namespace mcscan::motion
