#pragma once
// The period search's spectrum in O(n log n) (issue 15): a series resampled uniformly, its power
// spectrum by one zero-padded FFT (cv::dft) and the autocorrelation from it (Wiener-Khinchin).
// Times in frames, values in mm.
#include <cstddef>
#include <vector>

namespace mcscan::motion {

/// z at a uniform step (the median spacing of t, returned in `step`) by linear interpolation.
std::vector<double> resample_uniform(const std::vector<double>& t, const std::vector<double>& z, double& step);

/// The power spectrum of a uniformly sampled series (`step` frames apart), zero-padded to m >= 8x
/// max(n, tau_max / step) samples (2x beyond 2^20), by one FFT (cv::dft): O(m log m), where a
/// DFT evaluated per frequency on a grid growing with the duration was quadratic (issue 15).
struct PowerSpectrum {
  std::vector<double> power;  // |U_k|^2, k = 0..m/2; bin k is k / (m step) cycles per frame
  int m = 0;
  double step = 1.0;
  /// The strongest period (frames) in [tau_min, tau_max], parabolically refined; 0 when the
  /// range holds fewer than 3 bins, or (interior_only) when the maximum is at an end of it.
  double peak_period(double tau_min, double tau_max, bool interior_only) const;
  /// sum_i u_i u_{i+L} for L = 0..max_lag (exact linear autocorrelation, by the inverse FFT).
  std::vector<double> autocorrelation(std::size_t max_lag) const;
};
PowerSpectrum power_spectrum(const std::vector<double>& u, double step, double tau_max);

}  // namespace mcscan::motion
