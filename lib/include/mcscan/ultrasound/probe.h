#pragma once
// A linear ultrasound transducer: footprint, imaging depth, image size, pixel spacing, the
// calibration T_U^D (`transducer_from_us_image`, pixels -> mm, scaled) and the marker mount
// T_D^M (`marker_from_transducer`). Defaults describe an intraoperative linear probe like the
// paper's Aloka UST-533 (docs/ultrasound.md); datasets/probes/linear_intraop.yaml holds them.
//
// Frames (docs/frames.md): D has its origin at the centre of the transducer face, x along the
// array, z into the tissue (beam), y = z x x. The image column u runs along +x_D, the row v along
// +z_D (depth): pixel (0, 0) is at x_D = -footprint/2, on the face.
#include <Eigen/Geometry>
#include <string>

#include "mcscan/geometry/us_image.h"

namespace mcscan::ultrasound {

struct LinearProbe {
  std::string name = "linear_intraop";
  double footprint_width_mm = 38.0;  // aperture along x_D = image width
  double depth_mm = 40.0;            // imaging depth along z_D = image height
  int width_px = 640;                // image columns
  int height_px = 480;               // image rows
  double center_frequency_mhz = 7.5;
  // Point-spread function (full width at half maximum) and elevation slice thickness, mm.
  double axial_resolution_mm = 0.3;
  double lateral_resolution_mm = 0.6;
  double elevation_thickness_mm = 1.5;
  double attenuation_db_per_cm_mhz = 0.5;  // soft tissue; two-way losses are applied
  double dynamic_range_db = 50.0;          // log compression range
  /// Points in D to the marker frame (the circular-dot plate on the probe).
  Eigen::Isometry3d marker_from_transducer = default_marker_from_transducer();

  double spacing_u_mm() const { return footprint_width_mm / width_px; }
  double spacing_v_mm() const { return depth_mm / height_px; }
  /// T_U^D: pixel (u, v) -> D. Throws InvalidArgument if the probe is invalid.
  geometry::TransducerFromUsImage transducer_from_us_image() const;
  /// The pose of the us_image plane in D (columns: u axis, v axis, normal), for the transform above.
  Eigen::Isometry3d transducer_from_us_plane() const;
  /// Throws InvalidArgument naming the field.
  void validate() const;

  /// Marker plate 12 mm above the face on the probe's back, facing away from the tissue
  /// (z_M = -z_D, x_M = x_D), the probe_dots grid centred on the probe axis.
  static Eigen::Isometry3d default_marker_from_transducer();
};

/// Reads a probe YAML (keys as the struct fields; marker_from_transducer as 16 numbers row-major;
/// optional pixel_spacing_mm [u, v] must agree with footprint/width and depth/height within 1%).
/// Missing keys keep their defaults. Throws FileError naming file and key.
LinearProbe read_probe(const std::string& path);
void write_probe(const std::string& path, const LinearProbe& probe);

}  // namespace mcscan::ultrasound
