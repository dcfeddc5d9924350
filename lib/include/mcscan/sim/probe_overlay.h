#pragma once
// The ultrasound probe and its circular-dot marker drawn into the simulated endoscope images
// (an OverlayFn of StereoRenderer), ray-cast per pixel through the calibrated, distorted camera
// with correct occlusion against the tissue depth buffer. Marker pixels are supersampled so dot
// centroids are sub-pixel accurate, as a printed marker seen by a real camera.
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <vector>
#include <opencv2/core.hpp>

#include "mcscan/io/calibration.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::sim {
namespace detail {
class RowPool;
}

struct ProbeLook {
  double plate_border_mm = 1.5;  // white border around the outer dots
  double body_width_mm = 12.0;   // probe body along y_D (the footprint is along x_D)
  double body_grey = 110.0;      // grey level of the probe body (Lambert-shaded)
  double plate_grey = 235.0;     // printed plate
  double dot_grey = 20.0;        // printed dots
  int supersample = 3;           // per axis, on the plate
};

class ProbeOverlay {
 public:
  ProbeOverlay(const io::StereoCalibration& calibration, const tracking::MarkerPattern& pattern,
               const ultrasound::LinearProbe& probe, const ProbeLook& look = {});
  ~ProbeOverlay();
  ProbeOverlay(const ProbeOverlay&) = delete;
  ProbeOverlay& operator=(const ProbeOverlay&) = delete;

  /// Threads drawing the rows (same bytes for any count); 1 by default. Throws InvalidArgument
  /// outside [1, 64].
  void set_threads(int threads);

  /// Pose of the transducer in the (left) camera; the marker follows through marker_from_transducer.
  void set_pose(const Eigen::Isometry3d& cam_from_transducer) { cam_from_transducer_ = cam_from_transducer; }
  void set_visible(bool visible) { visible_ = visible; }
  bool visible() const { return visible_; }
  /// True cam_from_marker for the current pose.
  Eigen::Isometry3d cam_from_marker() const;

  /// Draws eye 0 (left) or 1 (right) over `image`, where nearer than `depth_mm` (NaN = no tissue).
  void draw(int eye, cv::Mat& image, const cv::Mat& depth_mm) const;
  /// The same for the pixels inside one of `rects` (inside) or outside all (!inside); nullptr: all.
  void draw(int eye, cv::Mat& image, const cv::Mat& depth_mm, const std::vector<cv::Rect>* rects, bool inside) const;
  OverlayFn overlay();
  /// draw as a ClippedOverlayFn (StereoRenderer::set_clipped_overlay).
  ClippedOverlayFn clipped_overlay();
  /// The probe's face pressing the tissue of `scene` (StereoRenderer::set_indenter): the face
  /// (footprint x body width) at the current pose while visible, so the rendered surface yields
  /// where the probe is. The scene must outlive the function.
  IndenterFn indenter(const Scene& scene) const;
  /// Reference mode for tests: visit every pixel of the image and test every dot (slow; the
  /// normal mode visits the probe's projected bounding box and gives the same bytes).
  void set_reference_mode(bool on) { reference_ = on; }

 private:
  struct Eye {
    cv::Mat K, D;
    Eigen::Isometry3d eye_from_cam = Eigen::Isometry3d::Identity();
    cv::Mat rays;  // CV_32FC2 undistorted normalised coordinates per pixel
  };
  Eye eyes_[2];
  tracking::MarkerPattern pattern_;
  ultrasound::LinearProbe probe_;
  ProbeLook look_;
  std::vector<Eigen::Vector2d> dots_in_marker_;
  Eigen::AlignedBox2d plate_in_marker_;
  Eigen::AlignedBox3d body_in_transducer_;
  Eigen::Isometry3d cam_from_transducer_ = Eigen::Isometry3d::Identity();
  bool visible_ = false;
  bool reference_ = false;
  // Plate cells: kCellOff (no dot), kCellInside (inside a dot), a dot index (on its rim: test
  // it) or kCellTestAll (near several: test all).
  static constexpr std::int16_t kCellOff = -1, kCellInside = -2, kCellTestAll = -3;
  Eigen::Vector2d dot_grid_origin_ = Eigen::Vector2d::Zero();
  double dot_cell_mm_ = 1.0;
  int dot_grid_nx_ = 1, dot_grid_ny_ = 1;
  std::vector<std::int16_t> dot_cells_;
  std::unique_ptr<detail::RowPool> pool_;
};

}  // namespace mcscan::sim
