#pragma once
// Marker tracking (§2.2, §3 "circular-dot pattern ... tool tracking and pose estimation at 25 Hz"):
// the circular-dot grid on the probe is found in the left image and its pose `cam_from_marker`
// (mm) estimated by cv::solvePnP. Cheapest first (docs/tracking.md): each dot refined around its
// previous centre; else a search in a window around the previous detection; else the whole image,
// on a half-size copy first. A search takes the dark blobs of one threshold level at a time
// (middle level first), keeps those on a bright surround when there are many (tissue speckles),
// and orders them with cv::findCirclesGrid; every dot centre is then refined at full resolution.
//
// Marker frame (docs/frames.md): origin at the first dot, x along a row (dot index j), y opposite
// to the row index i (so that z = x × y points out of the printed side, towards the camera when
// the marker is seen), z = 0 on the pattern plane.
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <string>
#include <vector>

#include "mcscan/geometry/transforms.h"

namespace mcscan::tracking {

enum class GridKind { Symmetric, Asymmetric };

/// Geometry of a circular-dot grid (OpenCV conventions).
struct MarkerPattern {
  int rows = 6;                    // number of dot rows
  int cols = 6;                    // dots per row
  GridKind kind = GridKind::Symmetric;
  double spacing_mm = 34.0;        // symmetric: centre distance of neighbours in a row/column;
                                   // asymmetric: row pitch (dots in a row are 2*spacing apart,
                                   // odd rows shifted by spacing), as cv::findCirclesGrid expects
  double dot_diameter_mm = 22.67;  // printed dot diameter (mm)

  /// Throws InvalidArgument naming the field (rows, cols, spacing_mm, dot_diameter_mm).
  void validate() const;
  /// cv::Size(cols, rows), the patternSize of cv::findCirclesGrid.
  cv::Size pattern_size() const { return {cols, rows}; }
  int dot_count() const { return rows * cols; }
  /// Dot centres in the marker frame (mm), in findCirclesGrid order (row-major).
  std::vector<cv::Point3f> object_points() const;
};

/// Reads a marker YAML file: `rows`, `cols`, `kind` (symmetric|asymmetric), `spacing_mm`,
/// `dot_diameter_mm`. Throws FileError naming the file and the bad key.
MarkerPattern read_marker_pattern(const std::string& path);

/// Left-camera intrinsics (pixels) and OpenCV distortion coefficients.
struct CameraIntrinsics {
  cv::Mat K;  // 3x3 CV_64F
  cv::Mat D;  // 1xN CV_64F (N in {0,4,5,8,12,14}); empty = no distortion
  void validate() const;
};

struct TrackerOptions {
  MarkerPattern pattern;
  bool dark_dots = true;            // dots darker than the background (blobColor 0), else light
  double min_dot_area_px = 12.0;    // blob area bounds (px^2)
  double max_dot_area_px = 20000.0;  // larger bounds let the probe body in and break the asymmetric grid finder
  double min_circularity = 0.45;    // 4 pi A / P^2 (perspective makes dots ellipses; 0.45 keeps them 70 deg off axis)
  double min_convexity = 0.85;
  double min_inertia_ratio = 0.05;  // (minor/major)^2 of the blob moments: 0.05 keeps dots seen 75 deg off-axis
  double threshold_min = 40.0;      // threshold levels tried by a search (grey levels), from the
  double threshold_max = 220.0;     // middle outwards, until the grid is found at one of them
  double threshold_step = 30.0;
  bool use_roi = true;              // search around the previous detection first
  double roi_margin = 0.6;          // ROI = previous dots' bounding box grown by this fraction per side
  int roi_min_size_px = 48;         // ROI at least this wide/high
  double max_reprojection_rms_px = 2.5;  // larger RMS -> found = false (wrong ordering / outliers)
  bool reject_at_border = true;     // found = false when a dot is cut by the image border (its
                                    // centroid, hence the pose, would be biased)

  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// One tracking result. When `found` is false only `message` (and `search_rect`) are meaningful.
struct MarkerDetection {
  bool found = false;
  std::string message;
  geometry::Isometry3d cam_from_marker = geometry::Isometry3d::Identity();  // mm
  double reprojection_rms_px = 0.0;
  double reprojection_max_px = 0.0;
  std::vector<cv::Point2f> image_points;  // dot centres, findCirclesGrid order (full-image px)
  bool used_roi = false;                  // found inside the ROI (no full-image search needed)
  cv::Rect search_rect;                   // last region searched
};

/// Finds the dot grid in a whole 8-bit image (grey or BGR) without a pose (for calibration).
/// Returns false when the grid is not found.
bool find_dot_grid(const cv::Mat& image, const TrackerOptions& options,
                   std::vector<cv::Point2f>& centres_px);

/// Intrinsic calibration from images of the dot grid (cv::calibrateCamera on the detected grids).
struct GridCalibration {
  CameraIntrinsics intrinsics;
  double rms_px = 0.0;                     // cv::calibrateCamera RMS
  std::vector<int> used;                   // indices of the images where the grid was found
  std::vector<geometry::Isometry3d> cam_from_marker;  // one per used image
};
/// Throws InvalidArgument("images", ...) when fewer than 3 images show the grid or sizes differ.
GridCalibration calibrate_from_dot_grids(const std::vector<cv::Mat>& images,
                                         const TrackerOptions& options);

/// Stateful tracker: keeps the last detection to search a small window first and to keep the dot
/// ordering consistent between frames (a symmetric grid is ambiguous up to a rotation).
class MarkerTracker {
 public:
  /// Validates both arguments (InvalidArgument).
  MarkerTracker(TrackerOptions options, CameraIntrinsics intrinsics);

  /// Detects the marker in an 8-bit grey or BGR image. Never throws for "not seen" (found = false);
  /// throws InvalidArgument("image", ...) for an empty or non-8-bit image.
  MarkerDetection track(const cv::Mat& image);
  /// The pixels the next track() reads unless it falls back to the whole image (then its
  /// detection's search_rect is the whole image): the frame-to-frame and the window boxes around
  /// the previous detection (unclipped); empty when there is none (the whole image is searched).
  cv::Rect roi_read_rect() const;
  /// Forgets the previous detection (next call searches the whole image).
  void reset();

  const TrackerOptions& options() const { return options_; }
  const CameraIntrinsics& intrinsics() const { return intrinsics_; }

 private:
  TrackerOptions options_;
  CameraIntrinsics intrinsics_;
  double dot_radius_px(const std::vector<cv::Point2f>& pts) const;  // printed dot radius in the image
  cv::Rect refine_box() const;  // track() step 1: the previous dots, 3 radii + 2 px around (unclipped)
  cv::Rect search_box() const;  // track() step 2: the previous grid, roi_margin around, at least roi_min_size_px
  // Orders `pts`, checks the border and the pose, fills `det`; false (and the previous detection
  // forgotten) when rejected.
  bool accept(const cv::Mat& image, std::vector<cv::Point2f> pts, MarkerDetection& det);
  std::vector<cv::Point3f> object_points_;
  std::vector<cv::Point2f> previous_;
};

/// Draws the marker seen at `cam_from_marker` into `image` (8-bit grey or BGR, modified in place):
/// a light backing plate `plate_border_mm` beyond the outer dots, then the dots (dark), each the
/// projection of its printed circle (polygon of 32 points, anti-aliased). Points behind the camera
/// are skipped. Used by the simulator and by the tests/benchmarks.
void draw_marker(cv::Mat& image, const MarkerPattern& pattern, const CameraIntrinsics& intrinsics,
                 const geometry::Isometry3d& cam_from_marker, double plate_border_mm = 6.0,
                 int dot_grey = 20, int plate_grey = 235);

/// Reprojection RMS / max (px) of `object_points` under a pose.
void reprojection_error(const std::vector<cv::Point3f>& object_points,
                        const std::vector<cv::Point2f>& image_points, const CameraIntrinsics& intr,
                        const geometry::Isometry3d& cam_from_marker, double& rms_px, double& max_px);

}  // namespace mcscan::tracking
