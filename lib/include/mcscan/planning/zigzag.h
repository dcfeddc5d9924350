#pragma once
// §2.2: a zig-zag scan path planned on the reference left image over the user's target region,
// lifted to 3D by stereo, with surface normals from neighbouring points (PCL), turned into the
// desired marker poses `cam_from_marker_goal` that align the transducer with the surface normal.
#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::planning {

struct PlanOptions {
  double transducer_width_mm = 40.0;  // footprint width; the line spacing is half of it (§2.2)
  double line_spacing_mm = 0.0;       // 0: transducer_width_mm / 2
  double step_mm = 1.0;               // distance between waypoints along a line (mm, on the surface)
  double normal_radius_mm = 4.0;      // neighbourhood radius for the surface normals (mm)
  double press_mm = 0.5;              // transducer face this far below the surface (contact), mm
  double margin_mm = 0.0;             // keep the path this far inside the region (mm)
  /// Largest tilt of the transducer about its lateral (array) axis away from its line's mean
  /// surface normal (deg). 90: follow the local normal everywhere (the paper). On a strongly curved
  /// surface the normals converge below it, so normal-following image planes fan about a point at
  /// depth and a sweep never leaves a deep tumour; a small limit keeps the planes nearly parallel.
  /// The lateral tilt always follows the surface, so the array keeps its contact line.
  double max_elevation_tilt_deg = 90.0;
  /// Hold the probe turned by 180 deg about its beam: x_D (the array axis) against the default
  /// direction, which puts a marker mounted off-centre on the other side of the image.
  bool flip_lateral = false;
  /// Stereo points farther than this (and 4 robust sigma) from a robust quadric fit of the depth
  /// are dropped before planning (a specular highlight matched between the views); 0: off.
  double depth_outlier_mm = 1.5;
  enum class LineAxis { ImageX, ImageY };
  LineAxis lines_along = LineAxis::ImageX;  // scan lines along image x (stepping in y) or along y
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

struct Waypoint {
  cv::Point2d pixel;                       // on the reference left image (px)
  Eigen::Vector3d p_in_cam = Eigen::Vector3d::Zero();       // surface point (mm)
  Eigen::Vector3d normal_in_cam = Eigen::Vector3d::UnitZ();          // unit, pointing out of the tissue (toward the camera)
  Eigen::Isometry3d cam_from_transducer_goal = Eigen::Isometry3d::Identity();  // z_D = -normal (beam into tissue), x_D across the lines
  Eigen::Isometry3d cam_from_marker_goal = Eigen::Isometry3d::Identity();    // cam_from_transducer_goal * transducer_from_marker
  int line = 0;                            // index of the zig-zag line
};

struct ScanPlan {
  bool ok = false;
  std::string message;
  std::vector<cv::Point> region;  // the target region polygon (px)
  cv::Point2d start;              // the start point (px)
  double line_spacing_mm = 0.0;
  int lines = 0;
  double path_length_mm = 0.0;
  std::vector<Waypoint> waypoints;
};

/// Per-pixel 3D points of the reference left image in the camera frame (CV_32FC3 / CV_64FC3,
/// NaN where stereo found no depth), as `stereo` produces them.
using PointImage = cv::Mat;

/// Plans the zig-zag over `region` (polygon in pixels; a rectangle is 4 points) from `start`
/// (the path starts at the region corner nearest to it). Lines run along image x (or y, see
/// PlanOptions::lines_along) and step across by the metric line spacing measured on the surface. Expected failures (region
/// without depth, too small for one line) come back with ok = false and a message.
ScanPlan plan_zigzag(const PointImage& points_in_cam, const std::vector<cv::Point>& region,
                     const cv::Point2d& start, const Eigen::Isometry3d& transducer_from_marker,
                     const PlanOptions& options);

/// Length of the path through the waypoints' surface points (mm): ScanPlan::path_length_mm, and
/// what to set it to after trimming the waypoints.
double path_length_mm(const std::vector<Waypoint>& waypoints);

/// The line direction that keeps the probe toward the image centre (its marker, pushed outward
/// by parallax, stays in view): along y when the region is off-centre mostly in x, else along x.
PlanOptions::LineAxis lines_toward_centre(const cv::Rect& region, const cv::Size& image);

/// Rectangle helper: x, y, w, h -> 4-point polygon.
std::vector<cv::Point> rect_region(const cv::Rect& r);

/// Draws the region and path on a copy of `image` (BGR).
/// The plan over `image`: region, zig-zag path with direction arrows and line numbers, start,
/// the tumour footprints (polygons, px; e.g. projected from pre-operative imaging) when given, a
/// legend and a summary line (lines, spacing, path length).
cv::Mat draw_plan(const cv::Mat& image, const ScanPlan& plan, const std::vector<std::vector<cv::Point>>& footprints = {});

}  // namespace mcscan::planning
