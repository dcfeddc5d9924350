#pragma once
// Causal prediction of breathing motion (issue 13): the figure that matters for compensation.
// Learn Eq. (1) on the first `learn_s` of a trace (PCA + fit_motion), then run forward sample by
// sample, using only the past, and predict the motion h seconds ahead. Scored side by side with
// two baselines computed in the same run: persistence (the last value) and a linear
// autoregressive predictor refitted online by least squares. All predictors predict the
// projection on the principal direction learned from the learning window (the coordinate the
// session compensates).
#include <Eigen/Core>
#include <string>
#include <vector>

#include "mcscan/core/progress.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/online_update.h"

namespace mcscan::motion {

struct PredictSettings {
  double learn_s = 15.0;                       // learning window from the first sample (s)
  std::vector<double> horizons_s{0.1, 0.2, 0.5};  // prediction horizons (s)
  FitSettings fit = auto_n();                  // the learning fit (n chosen from 1..4)
  int ar_order = 6;                            // past samples in the AR / ARX regressors
  double ar_window_s = 30.0;                   // training pairs kept for the online least squares (s)
  double ridge = 1e-4;                         // Tikhonov weight (relative to the mean diagonal)
  double adaptive_cycles_kept = 2.0;           // window of the adaptive model's online update (cycles)
  bool adaptive_period = true;                 // the adaptive update re-estimates tau too
  double combine_window_s = 10.0;              // recent errors weighting the combinations (s; 0: eq1-adaptive uncombined)
  double knn_embedding_s = 1.5;                // knn: the state is the trace over the last this many s
  int knn_points = 10;                         // ... sampled at this many times
  int knn_neighbours = 10;                     // ... the nearest past states averaged
  double knn_library_s = 0.0;                  // ... searched within the last this many s (0: all the past)

  static FitSettings auto_n() {
    FitSettings f;
    f.n = 0;
    return f;
  }
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

struct HorizonError {
  double horizon_s = 0;
  std::size_t samples = 0;
  double rmse_mm = NAN, max_mm = NAN, mae_mm = NAN;
};

struct PredictorResult {
  std::string name, description;
  std::vector<HorizonError> errors;               // per horizon
  std::vector<std::vector<double>> predictions;   // [horizon][sample i]: z at t_i + h predicted at t_i (NaN: not scored)
};

struct PredictionRun {
  MotionFit learned;                     // on the learning window
  std::size_t learn_samples = 0;         // samples in the learning window; prediction starts there
  std::vector<double> t_s, z_mm;         // the whole trace projected on learned.pca.direction_cam
  std::vector<PredictorResult> predictors;  // persistence, ar, eq1-session, eq1-adaptive, knn, combined
  std::size_t updates = 0, failed_updates = 0;  // online updates of the adaptive model
};

/// Runs the protocol above on a trace (times s, displacements mm). Throws InvalidArgument when
/// the learning window leaves nothing to predict or the settings are bad; an Eq. (1) fit that did
/// not converge is reported in learned.fit and only the baselines are scored (Eq. (1) rows NaN).
/// `progress`: (steps, 2 x the samples after the learning window): the online predictors sample by
/// sample, then the nearest-neighbour search.
PredictionRun predict_motion(const std::vector<double>& t_s, const std::vector<Eigen::Vector3d>& d_mm, double fps,
                             const PredictSettings& settings = {}, const ProgressFn& progress = {});

}  // namespace mcscan::motion
