#pragma once
// What a session knows of the world: only files a real user has (docs/live.md, "Session inputs").
// The simulator back-end writes the same files for its world, so there is one code path.
#include <Eigen/Geometry>
#include <optional>
#include <opencv2/core.hpp>
#include <string>

#include "mcscan/io/calibration.h"
#include "mcscan/reconstruction/mesh.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::live {

/// The target: a region on the reference (first learning) image, or a point from which the
/// region is grown: a pixel of the reference image, or a 3D point in the camera frame.
struct TargetSpec {
  std::optional<cv::Rect> roi;                   // px
  std::optional<Eigen::Vector2d> point_px;       // px, reference left image
  std::optional<Eigen::Vector3d> point_cam;      // mm, camera frame at the reference time
  double size_mm = 16.0;                         // side of the surface patch grown from a point (mm)
  /// Throws InvalidArgument naming the field (exactly one of roi / point_px / point_cam).
  void validate() const;
};

/// Paths of the session's input files (as given; relative paths resolved against `base_dir`).
struct SessionInputFiles {
  std::string calibration;   // stereo calibration, OpenCV FileStorage (required)
  std::string hand_eye;      // base_from_cam (+ ee_from_marker), `mcscan calibrate hand-eye` (required)
  std::string probe;         // transducer_from_us_image (spacing) + marker_from_transducer; default: the bundled probe
  std::string marker;        // marker pattern YAML; default: the bundled probe_dots.yaml
  std::string ct_mesh;       // optional: CT tumour mesh (comparison at the end only)
  std::string cam_from_ct;   // its registration, 4x4 text (row-major, mm); identity when absent
  TargetSpec target;         // required: roi, point_px or point_cam
  std::optional<Eigen::Vector3d> tumour_seed_cam;  // optional: tumour centre for automatic segmentation (mm)
  std::string tumour_echo = "auto";  // the tumour in B-mode as known from pre-operative imaging: bright, dark or auto
  std::string base_dir;      // folder relative paths are resolved against (the YAML's folder)

  bool empty() const { return calibration.empty() && hand_eye.empty(); }
};

struct SessionInputs {
  io::StereoCalibration calibration;
  Eigen::Isometry3d base_from_cam = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d ee_from_marker = Eigen::Isometry3d::Identity();
  ultrasound::LinearProbe probe;
  tracking::MarkerPattern marker;
  TargetSpec target;
  std::optional<reconstruction::Mesh> ct_in_cam;   // CT tumour mesh moved into the camera frame
  std::optional<Eigen::Vector3d> tumour_seed_cam;  // explicit, else the CT mesh's centroid
  std::string tumour_echo = "auto";                // bright, dark or auto
};

/// Reads and checks every file; errors name the file and field. Throws FileError / InvalidArgument.
SessionInputs read_session_inputs(const SessionInputFiles& files);

/// Writes a session-inputs YAML naming the files (paths relative to the YAML's folder when inside it).
void write_session_inputs_yaml(const std::string& path, const SessionInputFiles& files);

}  // namespace mcscan::live
