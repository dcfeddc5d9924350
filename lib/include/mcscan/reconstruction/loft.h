#pragma once
// Surfaces from tumour boundary points on a sweep of ultrasound slices (paper §2.3).
//  - loft: the paper's method. Each contour is resampled to N points, start point and direction
//    are aligned between consecutive slices, neighbours are joined by triangle strips and both
//    ends are capped: a closed, consistently (outward) oriented mesh.
//  - wrap: for sweeps where lofting fails (crossing or irregular slices), CGAL::alpha_wrap_3 on
//    the boundary points (watertight, 2-manifold), alpha and offset chosen from the slice spacing.
#include <string>
#include <vector>

#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction {

/// One closed boundary polygon in 3D (camera frame, mm), in sweep order.
using Contour3d = std::vector<Eigen::Vector3d>;

struct LoftOptions {
  int points_per_contour = 64;  // N
  /// Slices closer than this to the last one kept are skipped (mm, centroid distance; the first
  /// and last are always kept): dense sweeps with segmentation jitter otherwise give sliver
  /// strips that fold through one another. 0 keeps every slice.
  double min_slice_spacing_mm = 0.5;
  void validate() const;        // N in [8, 4096], spacing >= 0
};

struct WrapOptions {
  double alpha_mm = 0.0;          // 0: alpha_factor * the largest gap between consecutive slices
  double offset_mm = 0.0;         // 0: offset_factor * alpha
  double alpha_factor = 1.5;
  double offset_factor = 1.0 / 30.0;  // CGAL's default ratio
  double point_spacing_mm = 0.0;  // 0: alpha / 4 (boundary points along each contour)
  /// Slices thinned as for the loft first (mm along the sweep; 0 keeps all): the alpha comes
  /// from the largest slice gap, and 0.16 mm gaps give an alpha below the contours' jitter, which
  /// lets the carving into the inside (a hollow shell).
  double min_slice_spacing_mm = 0.5;
  void validate() const;
};

/// Spacing of a sweep: per consecutive pair, the mean distance of the points of one contour to
/// the best-fit plane of the next. `median` and `max` over the pairs.
struct SliceSpacing {
  double median_mm = 0.0, max_mm = 0.0;
};
SliceSpacing slice_spacing(const std::vector<Contour3d>& slices);

/// Checks a contour: at least 3 finite points, non-zero area, no self-intersection in its
/// best-fit plane. Throws InvalidArgument naming `what`.
void validate_contour(const Contour3d& contour, const std::string& what);

/// Resamples a closed polygon to n points equally spaced by arc length, starting at point 0.
Contour3d resample_closed(const Contour3d& contour, int n);

/// The paper's loft. Needs >= 2 valid contours (throws InvalidArgument otherwise).
Mesh loft(const std::vector<Contour3d>& slices, const LoftOptions& opt = {});

struct WrapResult {
  Mesh mesh;
  double alpha_mm = 0.0, offset_mm = 0.0;
};
/// CGAL alpha wrap of the contour points plus points filling both end contours.
WrapResult wrap(const std::vector<Contour3d>& slices, const WrapOptions& opt = {});

}  // namespace mcscan::reconstruction
