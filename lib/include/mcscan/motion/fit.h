#pragma once
// §2.1: Eq. (1) fitted to the 1-D (PCA) motion with Ceres Levenberg-Marquardt, all four
// parameters (z0, b, tau, phi) free, n fixed or chosen from 1..4 by residual. The period is
// initialised from the spectrum, then tau and phi by a scan (z0, b linear for each pair), then
// refined. Expected failures (too few cycles, no motion, no convergence) come back in the
// result with converged=false and a message; bad settings throw InvalidArgument.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"
#include "mcscan/motion/pca.h"

namespace mcscan::motion {

struct FitSettings {
  int n = 3;                        // asymmetry degree of Eq. (1), 1..8; 0 = choose from 1..4 by RMS
  double min_cycles = 2.0;          // fewer breathing cycles than this -> converged=false
  double min_amplitude_mm = 0.05;   // robust peak-to-peak below this (mm) -> "no motion"
  double tau_min_frames = 4.0;      // shortest period searched (frames)
  double tau_max_frames = 0.0;      // longest period searched (frames); 0 = the trace duration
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
  bool poor_fit = false;        // R^2 < poor_fit_r2
  double spectral_tau_frames = NAN;  // the period the spectrum suggested (initial value)
  double cycles = 0.0;          // duration / tau
  int iterations = 0;           // LM iterations of the retained fit
  std::size_t samples = 0;
  std::vector<double> rms_by_n;  // RMS for n = 1..4 when n was chosen automatically
};

/// Fits Eq. (1) to samples z_mm at times t_frames (fractional frames; need not be uniform).
/// fps is stored in the model. b is kept positive: the short excursions of z are the inhale
/// (z0 - b); flip the series first if yours point the other way (fit_motion does this).
/// Throws InvalidArgument for mismatched or non-finite input.
FitResult fit_breathing(const std::vector<double>& t_frames, const std::vector<double>& z_mm,
                        double fps, const FitSettings& settings = {});

/// The strongest period (frames) of z in [tau_min, tau_max] from a periodogram evaluated on a
/// fine grid of periods (a zero-padded DFT; works for non-uniform samples). Linear trend removed.
double dominant_period_frames(const std::vector<double>& t_frames, const std::vector<double>& z_mm,
                              double tau_min_frames, double tau_max_frames);

/// PCA + Eq. (1) on a 3D displacement trace: the sign of the principal direction is chosen so
/// that b > 0 (inhale, the short excursion, at z0 - b) with the smaller residual.
struct MotionFit {
  PcaResult pca;   // direction_cam already has the chosen sign
  FitResult fit;
};
MotionFit fit_motion(const std::vector<double>& t_frames,
                     const std::vector<Eigen::Vector3d>& displacements_mm, double fps,
                     const FitSettings& settings = {});

}  // namespace mcscan::motion
