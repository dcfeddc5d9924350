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

}  // namespace mcscan::reconstruction::detail
