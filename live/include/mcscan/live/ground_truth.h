#pragma once
// The optional observer through which ground truth reaches a session (metrics only). A real
// set-up has none; the simulator implements it. The session runs end to end without it: it then
// writes every metric it can compute without truth (model, NCC, latency, the CT comparison).
#include <Eigen/Geometry>
#include <vector>

#include "mcscan/geometry/us_image.h"
#include "mcscan/motion/breathing_model.h"

namespace mcscan::live {

class GroundTruth {
 public:
  virtual ~GroundTruth() = default;
  /// The true breathing model (Eq. (1), frames at the camera rate).
  virtual motion::BreathingModel motion_model() const = 0;
  /// The true transducer pose at the newest camera frame (mm).
  virtual Eigen::Isometry3d cam_from_transducer() const = 0;
  /// True tissue displacement at session time t_s relative to the reference frame (t = 0), camera frame (mm).
  virtual Eigen::Vector3d tissue_displacement_in_cam(double t_s) const = 0;
  /// The simulated manual ("expert") segmentation: the tumour's cross-section with the image plane
  /// of a frame taken at `t_s` with the transducer at `cam_from_transducer`, traced on the pixel
  /// grid of a width x height image. Empty when the plane misses the tumour.
  virtual std::vector<Eigen::Vector2d> expert_contour_px(const Eigen::Isometry3d& cam_from_transducer, double t_s,
                                                         const geometry::TransducerFromUsImage& transducer_from_us_image,
                                                         int width, int height) const = 0;
};

}  // namespace mcscan::live
