#pragma once
// §2.1, "Online Motion Update": during scanning a user-chosen tissue region is tracked (2D points
// in the current left image with their 3D reference positions), its displacement along the
// learned principal direction is measured (the paper solves the region's pose by PnP; here the
// one coordinate Eq. (1) needs, by least squares of the reprojection over the points that agree),
// and its last two cycles re-estimate the phase phi only (Ceres), correcting the drift that a
// slightly wrong period tau causes.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <deque>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"

namespace mcscan::motion {

struct OnlineUpdateSettings {
  double cycles_kept = 2.0;          // window: samples of the last cycles_kept * tau frames
  double min_window_cycles = 1.0;    // update() needs at least this much time span (cycles)
  int min_samples = 10;              // ... and at least this many samples
  double ransac_reprojection_px = 2.0;  // inlier threshold of the consensus on the displacement (px)
  double min_inlier_fraction = 0.5;  // fewer of the tracked points agreeing: frame skipped
  int min_points = 6;                // fewer tracked points (or inliers) than this: frame skipped
  int max_iterations = 50;           // Levenberg-Marquardt iterations for phi
  // Beyond the paper (issue 13, real breathing drifts): also re-estimate the exhale position z0
  // and/or the amplitude b from the window, with phi. Off in the session (the paper's update).
  bool update_offset = false;
  bool update_amplitude = false;
  bool update_period = false;        // tau too (within +-25 % of the learned one), with phi

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// The region pose of one frame.
struct RegionPose {
  bool found = false;
  std::string message;
  int inliers = 0;
  double rms_px = NAN;  // reprojection RMS over the inliers
  Eigen::Vector3d displacement_mm = Eigen::Vector3d::Zero();  // z_mm * direction (camera frame)
  double z_mm = 0.0;  // displacement along the direction: the Eq. (1) coordinate of this frame
};

struct PhaseUpdate {
  bool converged = false;
  std::string message;
  BreathingModel model;      // the corrected model (phi, and z0 / b if enabled); the old one if not converged
  double phi_before_rad = 0.0;
  double phi_after_rad = 0.0;
  double rms_before_mm = NAN;  // RMS of the window against the old / new model
  double rms_after_mm = NAN;
  std::size_t samples = 0;
};

class OnlinePhaseUpdater {
 public:
  /// `learned`: the model fitted before scanning (its z is direction_cam . (P_t - P_0), P_0 the
  /// reference frame of the reference positions passed to add_frame). K, dist: left camera.
  OnlinePhaseUpdater(const BreathingModel& learned, const Eigen::Vector3d& direction_cam, const cv::Matx33d& K,
                     const cv::Mat& dist = cv::Mat(), const OnlineUpdateSettings& settings = {});

  /// One frame at time t_frames (same clock as the model): tracked 2D points (px, current left
  /// image, distorted as captured) and their 3D reference positions (camera frame, mm). The
  /// displacement z along the direction (the points at P + z d) is the reprojection least squares
  /// over the points within ransac_reprojection_px of the points' median estimate; a frame with
  /// too few points or inliers, or a direction that barely moves the region in the image, is not
  /// kept (found = false with the reason). Throws InvalidArgument on size mismatch or non-finite input.
  RegionPose add_frame(double t_frames, const std::vector<cv::Point2f>& image_points_px,
                       const std::vector<cv::Point3f>& reference_points_cam_mm);
  /// Adds an Eq. (1) coordinate directly (e.g. from the stereo displacement).
  void add_sample(double t_frames, double z_mm);

  /// Re-estimates phi only from the window (scan over [0, pi), then Levenberg-Marquardt) and,
  /// when it converged, replaces the model's phi (and z0 / b when update_offset /
  /// update_amplitude: linear for each phi in the scan, then refined with phi).
  PhaseUpdate update();

  const BreathingModel& model() const { return model_; }
  const Eigen::Vector3d& direction_cam() const { return direction_; }
  std::size_t window_size() const { return window_.size(); }

 private:
  struct AlongDirection {
    bool found = false;
    std::string message;
    double s_mm = 0, rms_px = NAN;
    int inliers = 0;
  };
  AlongDirection displacement_along_direction(const std::vector<cv::Point2f>& img, const std::vector<cv::Point3f>& ref) const;
  void trim();
  BreathingModel model_;
  double learned_tau_;  // the window length and the period bounds follow the learned period
  Eigen::Vector3d direction_;
  cv::Matx33d K_;
  cv::Mat dist_;
  OnlineUpdateSettings s_;
  std::deque<std::pair<double, double>> window_;  // (t_frames, z_mm)
};

/// Wrapped difference of the Eq. (1) phase arguments (pi t / tau - phi) of two models at t, in
/// (-pi/2, pi/2] (the model repeats every pi): the phase error of `a`'s prediction against `b`.
double phase_error_rad(const BreathingModel& a, const BreathingModel& b, double t_frames);

}  // namespace mcscan::motion
