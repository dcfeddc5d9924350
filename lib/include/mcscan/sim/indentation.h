#pragma once
// Tissue that yields under a pressed probe: the flat transducer face pushes the soft surface down
// to its own plane, and the surface around the face rises back to rest over a crater wall
// (parabolic over `falloff_mm`, then straight, rising 1 + |face slope| mm per mm in z_S so it
// climbs in every direction). The renderer draws this surface
// (StereoRenderer::set_indenter) and the ultrasound simulator images the tissue from the face
// down, so both agree on where the surface is. Everything in S (tissue frame), mm.
#include <Eigen/Geometry>

#include "mcscan/ultrasound/probe.h"

namespace mcscan::sim {

struct Indenter {
  bool active = false;
  /// The face is the rectangle |x_D| <= half_width_mm, |y_D| <= half_length_mm of the plane
  /// z_D = 0; +z_D (the beam) points into the tissue.
  Eigen::Isometry3d surface_from_transducer = Eigen::Isometry3d::Identity();
  double half_width_mm = 19.0;   // along the array (x_D)
  double half_length_mm = 6.0;   // across it (y_D, the probe body)
  double falloff_mm = 4.0;       // radius of the crater's rounded rim
  /// The face of `probe` (footprint along x_D, body_width_mm along y_D) at the given pose.
  static Indenter from_probe(const ultrasound::LinearProbe& probe, const Eigen::Isometry3d& surface_from_transducer,
                             double body_width_mm = 12.0);
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// The pressed surface height at (x, y) given the free surface height `h` and its gradient
/// (`gradient`, updated in place when the indenter wins): min(h, face plane + wall(distance
/// outside the face)). Returns h unchanged when inactive or when the face does not look down
/// into the tissue (its beam more than ~70 deg from -z_S).
double indented_height(const Indenter& indenter, double x, double y, double h, Eigen::Vector2d* gradient = nullptr);

/// The largest slope |grad| of the crater wall plus face plane (a Lipschitz bound for the
/// renderer's ray marching); 0 when inactive.
double indenter_max_slope(const Indenter& indenter);

}  // namespace mcscan::sim
