#pragma once
// Dense optical flow by polynomial expansion (G. Farnebäck, "Two-frame motion estimation based on
// polynomial expansion", SCIA 2003), the method of §2.1's tracking, with the expansion of each
// image computed once and shared: the motion estimator's reference image is expanded once for
// the whole recording, and frame t's expansion serves both the forward (reference -> t) and the
// backward (t -> reference) flow. cv::calcOpticalFlowFarneback expands both of its images at
// every level on every call (4 expansions a frame where 1 is needed).
//
// The numerics follow OpenCV's CPU implementation step by step (level sizes, the Gaussian
// pre-smoothing of each level, float vertical / double horizontal expansion sums, the border
// weights of the displacement equations, the replicated box window, the 1e-3 regulariser), so
// that the flows agree with cv::calcOpticalFlowFarneback (flags 0 or OPTFLOW_USE_INITIAL_FLOW)
// to the bit on the same machine (tests/motion/test_farneback.cpp checks it on real images).
#include <functional>
#include <opencv2/core.hpp>
#include <vector>

namespace mcscan::motion {

struct FarnebackSettings {
  double pyr_scale = 0.5;  // each level is this fraction of the one below
  int levels = 3;          // at most this many levels above the image (fewer when a level would be < 32 px)
  int winsize = 15;        // averaging window of the displacement equations (px, box)
  int poly_n = 5;          // expansion neighbourhood half size: 5 or 7
  double poly_sigma = 1.1; // Gaussian applicability of the expansion (px)

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// The polynomial expansion (Farnebäck's Eq. 1: f(x) ~ x^T A x + b^T x + c, per pixel) of one
/// 8-bit grey image at every pyramid level: five float channels (b_y, b_x, A_yy, A_xx, A_xy).
class FarnebackPyramid {
 public:
  /// prepare + expand(0, 1) on this thread.
  void build(const cv::Mat& grey, const FarnebackSettings& s);
  /// Step 1: the smoothed level images (the image in float, Gaussian blur of sigma
  /// (1 / scale - 1) / 2 at full size, resized to the level). Throws InvalidArgument on an image
  /// that is not 8-bit grey or smaller than 3x3.
  void prepare(const cv::Mat& grey, const FarnebackSettings& s);
  /// Step 2: the expansion of rows [part, part + 1) * rows / parts of every level; the parts are
  /// independent (two threads may expand two parts of one pyramid at once).
  void expand(int part, int parts);
  /// Step 2 for one whole level (0 = the image): levels are independent too.
  void expand_level(int level);
  /// Step 2 for rows [part, part + 1) * rows / parts of one level (parts of a level are
  /// independent: two threads may share a level).
  void expand_level(int level, int part, int parts);

  int levels() const { return static_cast<int>(coef_.size()); }  // level 0 = the image
  cv::Size size() const { return size_; }
  const FarnebackSettings& settings() const { return s_; }
  const cv::Mat& coefficients(int level) const { return coef_[static_cast<std::size_t>(level)]; }

 private:
  FarnebackSettings s_;
  cv::Size size_;
  std::vector<cv::Mat> image_, coef_;  // per level: smoothed float image, CV_32FC(5) expansion
};

/// Dense flow from image a to image b given their pyramids (built with the same settings from
/// images of one size): flow(x) is the displacement of a's pixel x in b. flow is CV_32FC2 of the
/// image size; with use_initial_flow it holds the starting field on entry (else it is created).
/// Levels are processed from the coarsest to level 0; before_level(k), when given, is called
/// before level k's coefficients are read (to wait for another thread expanding it).
/// bands, when given, runs body(0..n-1) (row bands of the per-pixel displacement equations,
/// independent) and returns when all have run: e.g. on two threads; the result is the same.
/// Throws InvalidArgument when the pyramids do not match or the initial field has the wrong size.
using BandRunner = std::function<void(int n, const std::function<void(int)>& body)>;
void farneback_flow(const FarnebackPyramid& a, const FarnebackPyramid& b, cv::Mat& flow, int iterations,
                    bool use_initial_flow, const std::function<void(int)>& before_level = {},
                    const BandRunner& bands = {});

}  // namespace mcscan::motion
