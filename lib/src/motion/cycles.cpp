#include "mcscan/motion/cycles.h"
#include "mcscan/motion/spectrum.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <opencv2/core.hpp>

namespace mcscan::motion {

namespace {

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const std::size_t k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

void mean_std(const std::vector<double>& v, double& mean, double& std) {
  mean = std = 0.0;
  if (v.empty()) return;
  mean = std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
  if (v.size() < 2) return;
  double ss = 0;
  for (double x : v) ss += (x - mean) * (x - mean);
  std = std::sqrt(ss / static_cast<double>(v.size() - 1));
}

}  // namespace

std::vector<double> resample_uniform(const std::vector<double>& t, const std::vector<double>& z, double& step) {
  std::vector<double> dt;
  for (std::size_t i = 1; i < t.size(); ++i) dt.push_back(t[i] - t[i - 1]);
  step = percentile(dt, 0.5);
  if (!(step > 0)) step = 1.0;
  const auto n = static_cast<std::size_t>(std::floor((t.back() - t.front()) / step)) + 1;
  std::vector<double> u(n);
  std::size_t j = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double ti = t.front() + static_cast<double>(i) * step;
    while (j + 2 < t.size() && t[j + 1] < ti) ++j;
    const double a = std::clamp((ti - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0);
    u[i] = (1 - a) * z[j] + a * z[j + 1];
  }
  return u;
}

PowerSpectrum power_spectrum(const std::vector<double>& u, double step, double tau_max) {
  PowerSpectrum ps;
  ps.step = step > 0 ? step : 1.0;
  const double n = static_cast<double>(u.size());
  // Bins 1 / (8 max(duration, tau_max)) apart (2x padding beyond 2^20 samples, never less: the
  // linear autocorrelation needs m >= 2n); the longest span considered is 16 n.
  const double span = std::max(n, std::min(tau_max / ps.step, 16 * n));
  const double pad = span <= double(1 << 20) ? 8.0 : 2.0;
  ps.m = cv::getOptimalDFTSize(static_cast<int>(std::min(std::ceil(pad * std::max(span, n)), 1.0e9)));
  cv::Mat x = cv::Mat::zeros(1, ps.m, CV_64F);
  std::copy(u.begin(), u.end(), x.ptr<double>());
  cv::dft(x, x);  // in place, CCS packed: Re0, Re1, Im1, Re2, Im2, ... (Re(m/2) last when m is even)
  const double* c = x.ptr<double>();
  ps.power.resize(static_cast<std::size_t>(ps.m / 2 + 1));
  ps.power[0] = c[0] * c[0];
  for (int k = 1; 2 * k < ps.m; ++k) ps.power[k] = c[2 * k - 1] * c[2 * k - 1] + c[2 * k] * c[2 * k];
  if (ps.m % 2 == 0) ps.power[ps.m / 2] = c[ps.m - 1] * c[ps.m - 1];
  return ps;
}

double PowerSpectrum::peak_period(double tau_min, double tau_max, bool interior_only) const {
  if (!(tau_min > 0 && tau_max > tau_min) || power.empty()) return 0.0;
  const double bins = m * step;  // bin k is the frequency k / (m step) per frame
  const int k_lo = std::max(1, static_cast<int>(std::ceil(bins / tau_max)));
  const int k_hi = std::min(static_cast<int>(power.size()) - 1, static_cast<int>(std::floor(bins / tau_min)));
  if (k_hi - k_lo < 2) return 0.0;
  int i = k_lo;
  for (int k = k_lo; k <= k_hi; ++k)
    if (power[k] > power[i]) i = k;
  if (i == k_lo || i == k_hi) return interior_only ? 0.0 : bins / i;
  double fi = i;  // parabolic refinement
  const double a = power[i - 1], b = power[i], c = power[i + 1], den = a - 2 * b + c;
  if (den < 0) fi = i + 0.5 * (a - c) / den;
  return bins / fi;
}

std::vector<double> PowerSpectrum::autocorrelation(std::size_t max_lag) const {
  // Wiener-Khinchin: the inverse DFT of the power spectrum is the circular autocorrelation, the
  // linear one for lags < m - n (the series was zero-padded to m >= 2n).
  cv::Mat p = cv::Mat::zeros(1, m, CV_64F);  // CCS packed, imaginary parts 0
  double* c = p.ptr<double>();
  c[0] = power[0];
  for (int k = 1; 2 * k < m; ++k) c[2 * k - 1] = power[k];
  if (m % 2 == 0) c[m - 1] = power[m / 2];
  cv::dft(p, p, cv::DFT_INVERSE | cv::DFT_SCALE | cv::DFT_REAL_OUTPUT);
  const std::size_t lags = std::min<std::size_t>(max_lag + 1, static_cast<std::size_t>(m));
  return std::vector<double>(p.ptr<double>(), p.ptr<double>() + lags);
}

std::vector<double> remove_linear_trend(const std::vector<double>& t, const std::vector<double>& z) {
  const double N = static_cast<double>(t.size());
  const double mt = std::accumulate(t.begin(), t.end(), 0.0) / N;
  const double mz = std::accumulate(z.begin(), z.end(), 0.0) / N;
  double stz = 0, stt = 0;
  for (std::size_t k = 0; k < t.size(); ++k) {
    stz += (t[k] - mt) * (z[k] - mz);
    stt += (t[k] - mt) * (t[k] - mt);
  }
  const double slope = stt > 0 ? stz / stt : 0;
  std::vector<double> out(z.size());
  for (std::size_t k = 0; k < t.size(); ++k) out[k] = z[k] - mz - slope * (t[k] - mt);
  return out;
}

std::vector<double> remove_moving_average(const std::vector<double>& t, const std::vector<double>& z, double w) {
  std::vector<double> out(z.size());
  std::vector<double> cum(z.size() + 1, 0.0);
  for (std::size_t i = 0; i < z.size(); ++i) cum[i + 1] = cum[i] + z[i];
  std::size_t a = 0, b = 0;  // window [a, b)
  for (std::size_t i = 0; i < z.size(); ++i) {
    while (t[a] < t[i] - w / 2) ++a;
    while (b < z.size() && t[b] <= t[i] + w / 2) ++b;
    out[i] = z[i] - (cum[b] - cum[a]) / static_cast<double>(b - a);
  }
  return out;
}

std::vector<double> period_candidates(const std::vector<double>& t, const std::vector<double>& z, double tau_min,
                                      double tau_max) {
  std::vector<double> out;
  if (t.size() < 8 || !(tau_max > tau_min)) return out;
  // High-pass: drift slower than the longest period searched goes (a moving average over it on
  // long series, the linear trend on short ones).
  const bool long_series = t.back() - t.front() >= 3 * tau_max;
  std::vector<double> d = long_series ? remove_moving_average(t, remove_linear_trend(t, z), tau_max)
                                      : remove_linear_trend(t, z);
  std::vector<double> tt = t;
  if (long_series) {  // the truncated average at the ends is not a high-pass: drop half a window each side
    std::vector<double> t2, d2;
    for (std::size_t i = 0; i < t.size(); ++i)
      if (t[i] - t.front() >= tau_max / 2 && t.back() - t[i] >= tau_max / 2) t2.push_back(t[i]), d2.push_back(d[i]);
    tt = std::move(t2);
    d = std::move(d2);
  }
  double step = 1;
  const std::vector<double> u = resample_uniform(tt, d, step);
  const std::size_t n = u.size();
  const auto lag_hi = std::min(n - 2, static_cast<std::size_t>(std::ceil(tau_max / step)) + 1);
  const auto lag_lo = static_cast<std::size_t>(std::max(1.0, std::floor(tau_min / step)));
  // One zero-padded FFT gives the spectrum and the autocorrelation: O(n log n) in the length.
  const PowerSpectrum spectrum = power_spectrum(u, step, tau_max);
  // Normalised autocorrelation (each lag by its own overlap, the standard unbiased estimate).
  std::vector<double> r = spectrum.autocorrelation(lag_hi + 1);
  const double r0 = r[0] / static_cast<double>(n);
  if (!(r0 > 0)) return out;
  for (std::size_t L = 0; L < r.size(); ++L) r[L] = L < n ? r[L] / static_cast<double>(n - L) / r0 : 0.0;
  struct Peak {
    double lag, value;
  };
  std::vector<Peak> peaks;
  for (std::size_t L = std::max<std::size_t>(lag_lo, 1); L <= lag_hi && L + 1 < r.size(); ++L) {
    if (r[L] > r[L - 1] && r[L] >= r[L + 1] && r[L] > 0.2) {
      const double a = r[L - 1], b = r[L], c = r[L + 1], den = a - 2 * b + c;
      const double off = den < 0 ? 0.5 * (a - c) / den : 0.0;
      peaks.push_back({(static_cast<double>(L) + off) * step, b});
    }
  }
  auto add = [&](double p) {
    if (!(p >= tau_min && p <= tau_max)) return;
    for (double q : out)
      if (std::abs(q - p) < 0.03 * q) return;
    out.push_back(p);
  };
  if (!peaks.empty()) {
    const auto best = std::max_element(peaks.begin(), peaks.end(), [](const Peak& a, const Peak& b) { return a.value < b.value; });
    for (const Peak& p : peaks)
      if (p.value >= 0.8 * best->value) {
        add(p.lag);
        break;
      }
    add(best->lag);
  }
  if (!out.empty()) add(spectrum.peak_period(tau_min, tau_max, /*interior_only=*/true));  // a second opinion, not a lone one
  return out;
}

CycleStats detect_cycles(const std::vector<double>& t, const std::vector<double>& z, double period_hint, double hyst) {
  CycleStats s;
  if (t.size() < 4) return s;
  const double duration = t.back() - t.front();
  const std::vector<double> d = period_hint > 0 && duration >= 3 * period_hint ? remove_moving_average(t, z, period_hint)
                                                                               : remove_linear_trend(t, z);
  const double lo = percentile(d, 0.02), hi = percentile(d, 0.98);
  const double mid = 0.5 * (lo + hi), h = hyst * (hi - lo);
  if (!(hi > lo)) return s;
  // State: +1 above mid + h, -1 below mid - h; a crossing is the last mid-level passage before
  // the state changes (interpolated).
  int state = 0;
  double last_mid = t.front();
  std::vector<double> downs, ups;
  for (std::size_t i = 0; i < d.size(); ++i) {
    if (i > 0 && (d[i - 1] - mid) * (d[i] - mid) <= 0 && d[i] != d[i - 1])
      last_mid = t[i - 1] + (mid - d[i - 1]) / (d[i] - d[i - 1]) * (t[i] - t[i - 1]);
    if (d[i] > mid + h && state != 1) {
      if (state == -1) ups.push_back(last_mid);
      state = 1;
    } else if (d[i] < mid - h && state != -1) {
      if (state == 1) downs.push_back(last_mid);
      state = -1;
    }
  }
  s.down_crossings = static_cast<int>(downs.size());
  s.up_crossings = static_cast<int>(ups.size());
  s.cycles = std::min(s.down_crossings, s.up_crossings);
  std::vector<double> periods, amps;
  for (const auto* c : {&downs, &ups})
    for (std::size_t i = 1; i < c->size(); ++i) periods.push_back((*c)[i] - (*c)[i - 1]);
  std::size_t k = 0;
  for (std::size_t i = 1; i < downs.size(); ++i) {
    double mn = INFINITY, mx = -INFINITY;
    while (k < t.size() && t[k] < downs[i - 1]) ++k;
    for (std::size_t j = k; j < t.size() && t[j] < downs[i]; ++j) {
      mn = std::min(mn, d[j]);
      mx = std::max(mx, d[j]);
    }
    if (mx > mn) amps.push_back(mx - mn);
  }
  s.periods = static_cast<int>(periods.size());
  if (!periods.empty()) {
    s.period_median_frames = percentile(periods, 0.5);
    mean_std(periods, s.period_mean_frames, s.period_std_frames);
    s.period_min_frames = *std::min_element(periods.begin(), periods.end());
    s.period_max_frames = *std::max_element(periods.begin(), periods.end());
  }
  if (!amps.empty()) {
    mean_std(amps, s.amplitude_mean_mm, s.amplitude_std_mm);
    s.amplitude_min_mm = *std::min_element(amps.begin(), amps.end());
    s.amplitude_max_mm = *std::max_element(amps.begin(), amps.end());
  }
  return s;
}

}  // namespace mcscan::motion
