#pragma once
// Dense tissue surface from a stereo pair: every pixel of a region lifted to 3D by the planner's
// stereo (points_in_cam: rectification, SGBM disparity, the rectified ray back to C), with
// normals from neighbouring points (PCL, oriented toward the camera). `mcscan surface` writes it
// as a PLY point cloud with normals (camera frame C, mm).
#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "mcscan/io/calibration.h"

namespace mcscan::planning {

struct SurfaceOptions {
  int step_px = 1;                // keep every step-th pixel in x and y
  double normal_radius_mm = 2.0;  // neighbourhood radius of the normals (mm)
  int min_neighbours = 5;         // fewer points within the radius: the point is dropped (no normal)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

struct SurfaceCloud {
  std::vector<Eigen::Vector3f> points_in_cam;  // mm
  std::vector<Eigen::Vector3f> normals_in_cam;  // unit, toward the camera (out of the tissue)
  std::vector<cv::Vec3b> colours_bgr;          // of the left image at the pixel
  std::vector<cv::Point> pixels;               // left image pixel of each point
  std::size_t region_pixels = 0;               // pixels in the region (before step)
  std::size_t with_depth = 0;                  // of those sampled, how many had a valid disparity
  std::size_t size() const { return points_in_cam.size(); }
};

/// The surface of `roi` (left image px; clipped to the image) from a raw stereo pair.
SurfaceCloud dense_surface(const io::StereoCalibration& calib, const cv::Mat& left, const cv::Mat& right,
                           const cv::Rect& roi, const SurfaceOptions& options = {});
/// The same from a point image (CV_64FC3 p_in_cam, NaN where no depth; points_in_cam's output)
/// and the left image it came from (for the colours).
SurfaceCloud surface_from_points(const cv::Mat& points_in_cam, const cv::Mat& left, const SurfaceOptions& options = {});

/// Binary little-endian PLY: x y z nx ny nz (float) red green blue (uchar), written to a temporary
/// name and renamed. Throws FileError naming the file.
void write_ply(const std::string& path, const SurfaceCloud& cloud);

}  // namespace mcscan::planning
