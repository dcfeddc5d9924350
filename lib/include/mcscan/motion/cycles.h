#pragma once
// Breathing cycles seen in the data, independent of any Eq. (1) fit (issue 13): baseline drift
// removal, a period estimator that cannot lock onto drift (autocorrelation peaks bounded to a
// physiological range, with the spectral peak as a second candidate) and cycle detection by
// mid-level crossings with hysteresis, giving the per-cycle period and amplitude variability.
// Times are in frames (fractional; samples need not be uniform), values in mm.
#include <vector>

namespace mcscan::motion {

/// z minus its least-squares line over t.
std::vector<double> remove_linear_trend(const std::vector<double>& t, const std::vector<double>& z);
/// z minus a centred moving average over `window_frames` (truncated at the ends): removes drift
/// slower than the window while keeping a periodic signal of that period intact.
std::vector<double> remove_moving_average(const std::vector<double>& t, const std::vector<double>& z,
                                          double window_frames);

/// Candidate periods (frames) in [tau_min, tau_max], best first: the highest local maximum of
/// the autocorrelation of the detrended series (linear trend, and a moving average over tau_max
/// when the series spans >= 3 tau_max; resampled uniformly), the first local
/// maximum within 80 % of it (a multiple of the period is not the period) and, when there is one,
/// the spectral peak if it is an interior local maximum. A monotone autocorrelation (drift, no cycle) has no
/// local maximum and gives no candidate from it. Duplicates within 3 % are merged.
std::vector<double> period_candidates(const std::vector<double>& t, const std::vector<double>& z, double tau_min,
                                      double tau_max);

struct CycleStats {
  int down_crossings = 0;  // confirmed crossings of the mid level (hysteresis), each direction
  int up_crossings = 0;
  double cycles = 0.0;     // breathing cycles the data shows: min(down, up) crossings
  int periods = 0;         // measured cycle periods (crossing-to-crossing, same direction)
  double period_median_frames = 0.0, period_mean_frames = 0.0, period_std_frames = 0.0;
  double period_min_frames = 0.0, period_max_frames = 0.0;
  double amplitude_mean_mm = 0.0, amplitude_std_mm = 0.0;  // peak-to-peak per cycle
  double amplitude_min_mm = 0.0, amplitude_max_mm = 0.0;
  /// Coefficients of variation (std / mean); 0 with fewer than 2 measured values.
  double period_cv() const { return period_mean_frames > 0 ? period_std_frames / period_mean_frames : 0.0; }
  double amplitude_cv() const { return amplitude_mean_mm > 0 ? amplitude_std_mm / amplitude_mean_mm : 0.0; }
};

/// Cycles of z: drift removed (moving average over period_hint when the series spans >= 3 of
/// them, else the linear trend), then crossings of the mid level ((p2 + p98) / 2) confirmed when
/// the series goes beyond +-hysteresis * (p98 - p2) of it. Periods: between successive crossings
/// of the same direction; amplitude: peak-to-peak of the detrended series between successive
/// downward crossings.
CycleStats detect_cycles(const std::vector<double>& t, const std::vector<double>& z, double period_hint_frames,
                         double hysteresis = 0.2);

}  // namespace mcscan::motion
