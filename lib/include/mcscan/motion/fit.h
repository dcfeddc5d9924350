#pragma once
// §2.1: Eq. (1) fitted to the 1-D (PCA) motion with Ceres Levenberg-Marquardt, all four
// parameters (z0, b, tau, phi) free, n fixed or chosen from 1..4. Robust to real breathing
// (issue 13): the initial periods come from the data's autocorrelation and spectrum bounded to a
// physiological range (they cannot lock onto baseline drift); each candidate period, n and a
// baseline drift term (on/off) is fitted (scan of tau and phi with z0, b linear, then LM) and the
// candidate with the lowest Bayesian information criterion is kept (never "converged first");
// then the gates run on the retained fit, the cycle gate on the cycles detected in the data.
// Expected failures (too few cycles, no motion) come back with converged=false and a message,
// a model that fits poorly with poor_fit and the reason; bad settings throw InvalidArgument.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"
#include "mcscan/motion/cycles.h"
#include "mcscan/motion/pca.h"

namespace mcscan::motion {

struct FitSettings {
  int n = 3;                        // asymmetry degree of Eq. (1), 1..8; 0 = choose from 1..4 (BIC)
  double min_cycles = 2.0;          // fewer breathing cycles in the data than this -> converged=false
  double min_amplitude_mm = 0.05;   // robust peak-to-peak below this (mm) -> "no motion"
  double tau_min_frames = 4.0;      // shortest period searched (frames)
  double tau_max_frames = 0.0;      // longest period searched (frames); 0 = the trace duration
  double period_min_s = 1.5;        // physiological period range searched (s), with the above
  double period_max_s = 15.0;
  bool drift = true;                // also try a linear baseline drift term (kept when the BIC says so)
  double max_period_cv = 0.2;       // per-cycle period variation (std / mean) above this: poor fit
  double max_period_mismatch = 0.1;   // |fitted tau / median data cycle - 1| above this: poor fit
  int max_iterations = 100;         // Levenberg-Marquardt iterations
  double poor_fit_r2 = 0.8;         // R^2 below this: poor_fit=true, said in the message
  double min_r2 = 0.1;              // R^2 below this: converged=false (no periodic motion)
  bool compute_covariance = true;   // standard errors from ceres::Covariance

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Standard errors (1 sigma) from the Ceres covariance scaled by the residual variance; NaN when
/// the covariance is rank deficient or was not computed.
struct ParameterErrors {
  double z0_mm = NAN;
  double b_mm = NAN;
  double tau_frames = NAN;
  double phi_rad = NAN;
};

struct FitResult {
  bool converged = false;
  std::string message;          // why not converged, or a warning (poor fit); empty when all is well
  BreathingModel model;         // tau in frames of the input, phi wrapped to [0, pi)
  ParameterErrors std_error;
  double rms_residual_mm = NAN;
  double r_squared = NAN;       // 1 - SSE / SST of the fitted series
  bool poor_fit = false;        // see poor_fit_reason
  std::string poor_fit_reason;  // R^2 low, irregular cycles, period disagreeing with the data's cycles
  double spectral_tau_frames = NAN;  // the first candidate period (autocorrelation / spectrum)
  std::vector<double> candidate_tau_frames;  // every initial period tried
  double cycles = 0.0;          // duration / tau (the cycle gate uses data_cycles.cycles)
  CycleStats data_cycles;       // cycles detected in the data: count, per-cycle period and amplitude
  double drift_mm_per_frame = 0.0;  // fitted linear baseline drift; model.z0 is its value at the last sample
  double bic = NAN;             // N ln(SSE/N) + k ln N of the retained candidate
  int iterations = 0;           // LM iterations of the retained fit
  std::size_t samples = 0;
  std::vector<double> rms_by_n;  // RMS for n = 1..4 when n was chosen automatically

  /// The fitted curve at t (frames), drift included (model.at_frame(t) without drift).
  double at_frame(double t_frames) const;
  double t_last_frames = 0.0;   // the last sample time (the drift reference)
};

/// Fits Eq. (1) to samples z_mm at times t_frames (fractional frames; need not be uniform).
/// fps is stored in the model. b is kept positive: the short excursions of z are the inhale
/// (z0 - b); flip the series first if yours point the other way (fit_motion does this).
/// Throws InvalidArgument for mismatched or non-finite input.
FitResult fit_breathing(const std::vector<double>& t_frames, const std::vector<double>& z_mm,
                        double fps, const FitSettings& settings = {});

/// The strongest period (frames) of z in [tau_min, tau_max] from the periodogram (a zero-padded
/// FFT of the series resampled at its median spacing, PowerSpectrum). Linear trend removed.
double dominant_period_frames(const std::vector<double>& t_frames, const std::vector<double>& z_mm,
                              double tau_min_frames, double tau_max_frames);

/// PCA + Eq. (1) on a 3D displacement trace: the sign of the principal direction is chosen so
/// that b > 0 (inhale, the short excursion, at z0 - b) with the smaller BIC (residual).
struct MotionFit {
  PcaResult pca;   // direction_cam already has the chosen sign
  FitResult fit;
};
MotionFit fit_motion(const std::vector<double>& t_frames,
                     const std::vector<Eigen::Vector3d>& displacements_mm, double fps,
                     const FitSettings& settings = {});

}  // namespace mcscan::motion
