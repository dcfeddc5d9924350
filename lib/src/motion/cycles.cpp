#include "mcscan/motion/cycles.h"

#include <algorithm>
#include <cmath>
#include <numeric>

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

// z resampled at a uniform step (the median spacing) by linear interpolation.
std::vector<double> resample(const std::vector<double>& t, const std::vector<double>& z, double& step) {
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

// The interior local maximum of the power spectrum in [tau_min, tau_max] (frames), 0 if the
// largest value is at an end of the range (drift leaking in, or no periodicity).
double spectral_peak(const std::vector<double>& t, const std::vector<double>& z, double tau_min, double tau_max) {
  const double duration = t.back() - t.front();
  const double f_lo = 1.0 / tau_max, f_hi = 1.0 / tau_min;
  const double df = 1.0 / (8.0 * std::max(duration, tau_max));
  const int nf = std::clamp(static_cast<int>(std::ceil((f_hi - f_lo) / df)) + 1, 3, 4000);
  std::vector<double> p(static_cast<std::size_t>(nf));
  for (int i = 0; i < nf; ++i) {
    const double f = f_lo + (f_hi - f_lo) * i / (nf - 1);
    double re = 0, im = 0;
    for (std::size_t k = 0; k < t.size(); ++k) {
      const double a = 2 * M_PI * f * (t[k] - t.front());
      re += z[k] * std::cos(a);
      im -= z[k] * std::sin(a);
    }
    p[static_cast<std::size_t>(i)] = re * re + im * im;
  }
  const int i = static_cast<int>(std::max_element(p.begin(), p.end()) - p.begin());
  if (i == 0 || i == nf - 1) return 0.0;
  double fi = i;
  const double a = p[i - 1], b = p[i], c = p[i + 1], den = a - 2 * b + c;
  if (den < 0) fi = i + 0.5 * (a - c) / den;
  return 1.0 / (f_lo + (f_hi - f_lo) * fi / (nf - 1));
}

}  // namespace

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
  const std::vector<double> u = resample(tt, d, step);
  const std::size_t n = u.size();
  const auto lag_hi = std::min(n - 2, static_cast<std::size_t>(std::ceil(tau_max / step)) + 1);
  const auto lag_lo = static_cast<std::size_t>(std::max(1.0, std::floor(tau_min / step)));
  // Normalised autocorrelation (each lag by its own overlap, the standard unbiased estimate).
  std::vector<double> r(lag_hi + 2, 0.0);
  double r0 = 0;
  for (double v : u) r0 += v * v;
  r0 /= static_cast<double>(n);
  if (!(r0 > 0)) return out;
  for (std::size_t L = 0; L <= lag_hi + 1 && L < n; ++L) {
    double s = 0;
    for (std::size_t i = 0; i + L < n; ++i) s += u[i] * u[i + L];
    r[L] = s / static_cast<double>(n - L) / r0;
  }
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
  if (!out.empty()) add(spectral_peak(tt, d, tau_min, tau_max));  // a second opinion, not a lone one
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
