#pragma once
// §2.1 motion estimation on stereo video. The first stereo pair is the reference. A grid of
// points is sampled in the target region of the reference left image; Farneback optical flow
// from the reference to frame t (and back) tracks them; points whose forward-backward error
// exceeds a threshold are discarded; each consistent point gets its 3D position at t from the
// disparity (SGBM over a band around the tracked points only); the tissue displacement at t is
// the component-wise median over consistent points of d = P_t - P_0 (left camera frame, mm).
// Sign convention: the paper writes Delta P_t = P_0 - P_t; we store d_t = P_t - P_0 = -Delta P_t
// (so a tissue moving away from the camera has d_z > 0, matching the simulator's ground truth).
// All image work is restricted to the region of interest plus a margin (rectification by remap
// of sub-maps, flow, disparity); nothing is computed over the full frame. The reference disparity
// is SGBM over the ROI band refined to sub-pixel at the grid points; at frame t the disparity is
// computed only at the consistent points (see sgbm_every_frame).
#include <Eigen/Core>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/core/progress.h"
#include "mcscan/io/recording.h"
#include "mcscan/motion/trace.h"
#include "mcscan/stereo/disparity.h"
#include "mcscan/stereo/rectifier.h"

namespace mcscan::motion {

struct MotionEstimatorSettings {
  cv::Rect roi;                   // target region in the RAW left image (px); empty = automatic
  double auto_roi_fraction = 0.2;   // automatic ROI: this fraction of the image width/height
  int grid_step_px = 6;           // spacing of the tracked grid (px, rectified image)
  double fb_threshold_px = 0.5;   // forward-backward error above this discards a point (px)
  int flow_margin_px = 12;        // flow window = ROI grown by this (px); the window follows the
                                  // tissue (shifted by the previous frame's median motion), so this
                                  // bounds the motion between frames, not the breathing amplitude
  // Farneback (cv::calcOpticalFlowFarneback)
  double fb_pyr_scale = 0.5;
  int fb_levels = 3;
  int fb_winsize = 15;
  int fb_iterations = 2;           // warm-started from the previous frame, 2 suffice
  int fb_backward_iterations = 1;  // the backward flow only checks consistency (warm-started too)
  int fb_poly_n = 5;
  double fb_poly_sigma = 1.1;
  double highpass_sigma_px = 4.0;  // flow and disparity run on I - Gauss(I, sigma): removes shading
                                   // that does not move with the tissue (light at the tip); 0 = off
  bool warm_start = true;         // start each frame's flow from the previous frame's (fewer levels needed)
  stereo::DisparitySettings disparity;  // reference disparity range; later frames search +- disparity_margin_px
  bool refine_disparity = true;   // sub-pixel disparity at the tracked points (Lucas-Kanade on the band)
  bool sgbm_every_frame = false;  // false: frame t's disparity at each point is found by Lucas-Kanade
                                  // along its row seeded with the point's reference SGBM disparity
                                  // (only where needed); true: SGBM over the points' band every frame
  int disparity_margin_px = 10;   // per-frame disparity search margin around the reference range (px)
  double min_texture = 0.5;       // ROI texture score (mean gradient magnitude, grey levels/px) below this: error
  double min_valid_ratio = 0.3;   // reference grid points with valid disparity below this ratio: error
  int min_consistent_points = 10; // fewer consistent points in a frame: the frame is marked invalid
  int threads = 0;                // 2: a second thread shares each frame and takes frame t's
                                  // disparity while this one tracks frame t + 1 (the same result);
                                  // 1: one thread; 0: estimate_motion uses thread_budget(2)
                                  // (mcscan/core/threads.h), a MotionEstimator one thread

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Where the time of the two threads went (wall seconds blocked, CPU seconds; zero with one thread).
struct ThreadTimes {
  double main_wait_s = 0;    // the calling thread blocked on the helper (joins and hand-overs)
  double helper_idle_s = 0;  // the helper with no job
  double helper_wait_s = 0;  // the helper blocked inside a job (on the calling thread's part)
  double helper_cpu_s = 0;   // the helper's CPU
};

/// The motion of one frame.
struct FrameMotion {
  bool valid = false;              // enough consistent points with 3D
  Eigen::Vector3d d_mm = Eigen::Vector3d::Constant(NAN);  // median of P_t - P_0 (camera frame)
  int grid_points = 0;             // points sampled in the reference ROI
  int consistent_points = 0;       // passed forward-backward check and have 3D at t and at 0
  double consistent_ratio = 0.0;   // consistent_points / grid_points
};

class MotionEstimator {
 public:
  /// Rectification maps are built here once. Throws InvalidArgument on a bad calibration/settings.
  MotionEstimator(const io::StereoCalibration& calib, const MotionEstimatorSettings& settings = {});
  ~MotionEstimator();
  MotionEstimator(const MotionEstimator&) = delete;
  MotionEstimator& operator=(const MotionEstimator&) = delete;

  /// Sets the reference pair (t = 0): chooses the ROI when none was given, samples the grid,
  /// computes the reference 3D points. Throws InvalidArgument("roi", ...) when the ROI lies
  /// outside the image, has no texture or no valid disparity.
  void set_reference(const cv::Mat& left, const cv::Mat& right);
  /// Motion of frame t relative to the reference (submit + finish).
  FrameMotion estimate(const cv::Mat& left, const cv::Mat& right);
  /// Pipelined: starts frame t (tracks it; with two threads its disparity then runs on the
  /// helper while the caller goes on to the next frame) and returns the motion of the frame
  /// submitted before, if it was not yet returned. The images are not used after the return.
  std::optional<FrameMotion> submit(const cv::Mat& left, const cv::Mat& right);
  /// The motion of the last submitted frame (waits for it), if not yet returned.
  std::optional<FrameMotion> finish();
  /// Wait and CPU totals of the two threads since construction.
  ThreadTimes thread_times() const;

  /// The ROI in raw left image coordinates and in rectified coordinates.
  cv::Rect roi_raw() const;
  cv::Rect roi_rectified() const;
  bool roi_automatic() const;
  const std::string& roi_reason() const;  // why the automatic ROI was chosen
  const stereo::StereoRectifier& rectifier() const;
  /// The raw right-image pixels the last estimate() read (the whole image before the first one
  /// and with sgbm_every_frame): a source asked to deliver only part of the right image must
  /// have delivered at least these for that frame's motion to hold.
  cv::Rect right_raw_read() const;
  /// The raw left-image pixels the next estimate() reads (its flow window, placed by the motion
  /// of the frames estimated so far; the whole image before set_reference and with
  /// sgbm_every_frame): outside them the next left image can be anything.
  cv::Rect left_raw_next_read() const;
  /// Reference grid (rectified left px) and its 3D points (camera frame; NaN when no disparity).
  const std::vector<cv::Point2f>& grid() const;
  const std::vector<Eigen::Vector3d>& reference_points() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Mean gradient magnitude (grey levels / px) of a grey or BGR image region: the texture score
/// the automatic ROI maximises.
double texture_score(const cv::Mat& image);

struct RecordingMotion {
  DisplacementTrace trace;          // valid frames only (t_s = frame / fps), consistent counts per frame
  std::vector<FrameMotion> frames;  // every frame, including invalid ones
  cv::Rect roi;                     // raw left image coordinates
  bool roi_automatic = false;
  std::string roi_reason;
  std::size_t invalid_frames = 0;
  ThreadTimes threads;              // of the estimator (printed to stderr when MCSCAN_MOTION_WAITS=1)
  double estimate_wall_s = 0, estimate_main_cpu_s = 0;  // the frame loop: wall, calling thread's CPU
};

/// Runs the estimator over a recording (frame 0 is the reference). Frames with too few
/// consistent points are left out of the trace and counted (and named in trace.warnings).
/// Throws FileError / InvalidArgument for unreadable frames or a bad ROI; an empty recording or
/// one where more than half the frames are invalid throws InvalidArgument("recording", ...).
/// overlap_decode: decode frames on a second thread (io::FramePrefetcher) while estimating.
/// OpenCV's own thread pool is set to one thread for the duration (restored after).
RecordingMotion estimate_motion(io::Recording& recording, const MotionEstimatorSettings& settings = {},
                                const ProgressFn& progress = {}, std::size_t max_frames = 0,
                                bool overlap_decode = true);

}  // namespace mcscan::motion
