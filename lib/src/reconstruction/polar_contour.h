#pragma once
// Internal to segment_sweep (segmentation.cpp): a star-shaped active contour around a centre,
// found by dynamic programming over rays (the classic polar formulation of TRUS prostate
// segmentation), and the band contrast of any closed polygon. Working-scale pixels.
#include <opencv2/core.hpp>
#include <vector>

namespace mcscan::reconstruction::detail {

/// Mean / spread of a band just inside a polygon's boundary against a band just outside, over
/// imaged pixels; `unimaged`: share of the interior outside the imaged area.
struct BandContrast {
  double mean_in = 0, mean_out = 0, sd_in = 0, sd_out = 0, n_in = 0, n_out = 0, unimaged = 1;
  bool valid = false;
  /// Signed contrast in pooled standard deviations (positive: brighter inside).
  double cnr() const;
  /// cnr (sign by polarity) x sqrt(pixels of the smaller band): a long consistent edge.
  double evidence(bool bright) const;
};

/// `s`: CV_32F filtered image, `imaged`: CV_8U (255 where the probe receives echo).
BandContrast polygon_contrast(const cv::Mat& s, const cv::Mat& imaged, const std::vector<cv::Point2d>& polygon,
                              double band_px);

/// The ray radii of a prior shape: along ray k (angle 2 pi k / rays from +x toward +y) from
/// `centre`, the distance to the polygon's boundary (the farthest crossing; 0 if none).
std::vector<double> polygon_radii(const std::vector<cv::Point2d>& polygon, cv::Point2d centre, int rays);

/// The contour r_k on each ray within [lo_frac, hi_frac] x prior_r[k] maximising the sum over
/// rays of the signed edge step (mean of `band_px` along the ray inside minus outside, imaged
/// samples only, in units of the image's spread), minus `prior_weight` x ((r - prior) / prior)^2,
/// with neighbouring radii differing by at most half the arc between rays (closed: the last ray
/// joins the first). Radii sub-pixel (parabola on the step) and lightly smoothed. Returns the
/// polygon (one vertex per ray); empty when no ray has a valid range.
std::vector<cv::Point2d> polar_contour(const cv::Mat& s, const cv::Mat& imaged, cv::Point2d centre,
                                       const std::vector<double>& prior_r, double lo_frac, double hi_frac, bool bright,
                                       double band_px, double prior_weight);

/// Region-based (two-phase Chan-Vese) star-shaped contour about `centre`: on each ray the radius
/// within [lo_frac, hi_frac] x prior_r[k] maximising the area integral (polar Jacobian) of
/// (s - level) / |c_in - c_out| (sign by polarity, clipped to +-1) inside the contour, plus
/// `edge_weight` x the signed edge step over `band_px` (same units), minus `prior_weight` x
/// ((r - prior) / prior)^2; neighbouring rays deviate from the prior by similar amounts (at most
/// half the arc between rays apart), so an elongated prior is followed. c_in: the median of the
/// imaged pixels inside the contour; c_out: the `outer_quantile` (1 - it for a dark inclusion) of
/// a ring outside it (width `ring_frac` x the mean radius), robust to the inclusion's own margin
/// that a contour lying inside it leaves in the ring; spreads from the absolute deviations. The
/// level lies as many spreads from both. Re-estimated from each iteration's contour (the first
/// from the prior). An unimaged sample counts as background. Internal dark gaps (a cleft) are
/// bridged when the tissue beyond them outweighs them. Returns the polygon (one vertex per ray);
/// empty when there is no region of this polarity.
struct RegionContourOptions {
  double lo_frac = 0.75, hi_frac = 1.3;
  double edge_weight = 1.0;
  double prior_weight = 1.0;
  double ring_frac = 0.3;
  int iterations = 3;
  double outer_quantile = 0.25;  // the outside's level: this quantile of the ring (1 - it for a dark inclusion)
};
struct RegionContourStats {
  double c_in = 0, c_out = 0, sd_in = 0, sd_out = 0, level = 0;  // of the last iteration
  double gain = 0;  // the caller's: region functional over the ellipse's, per boundary px
};
std::vector<cv::Point2d> region_contour(const cv::Mat& s, const cv::Mat& imaged, cv::Point2d centre,
                                        const std::vector<double>& prior_r, bool bright, double band_px,
                                        const RegionContourOptions& opt, RegionContourStats* stats = nullptr);

/// The region functional region_contour maximises, on the pixel grid: the sum over the pixels
/// inside `polygon` of (s - level) / contrast (sign by polarity) clipped to +-1, an unimaged pixel
/// -0.5 (working px^2).
double region_functional(const cv::Mat& s, const cv::Mat& imaged, const std::vector<cv::Point2d>& polygon, bool bright,
                         double level, double contrast);

}  // namespace mcscan::reconstruction::detail
