// The pressed surface under a flat probe face (indentation.h).
#include "mcscan/sim/indentation.h"

#include <algorithm>
#include <cmath>

#include "mcscan/core/error.h"

namespace mcscan::sim {

Indenter Indenter::from_probe(const ultrasound::LinearProbe& probe, const Eigen::Isometry3d& surface_from_transducer,
                              double body_width_mm) {
  Indenter i;
  i.active = true;
  i.surface_from_transducer = surface_from_transducer;
  i.half_width_mm = 0.5 * probe.footprint_width_mm + 1.0;  // the body is 1 mm wider than the array (ProbeOverlay)
  i.half_length_mm = 0.5 * body_width_mm;
  return i;
}

void Indenter::validate() const {
  if (!surface_from_transducer.matrix().allFinite())
    throw InvalidArgument("surface_from_transducer", "non-finite pose");
  if (!(half_width_mm > 0 && half_width_mm < 200)) throw InvalidArgument("half_width_mm", "must be in (0, 200) mm");
  if (!(half_length_mm > 0 && half_length_mm < 200)) throw InvalidArgument("half_length_mm", "must be in (0, 200) mm");
  if (!(falloff_mm > 0 && falloff_mm < 50)) throw InvalidArgument("falloff_mm", "must be in (0, 50) mm");
}

namespace {
constexpr double kMinDown = 0.34;  // the beam within ~70 deg of -z_S
}

double indented_height(const Indenter& ind, double x, double y, double h, Eigen::Vector2d* gradient) {
  if (!ind.active) return h;
  const Eigen::Matrix3d& r = ind.surface_from_transducer.linear();
  const Eigen::Vector3d o = ind.surface_from_transducer.translation();
  const Eigen::Vector3d n = r.col(2);
  if (n.z() > -kMinDown) return h;
  // The face plane as a height field and the point of it above (x, y).
  const double gpx = -n.x() / n.z(), gpy = -n.y() / n.z();
  const double zp = o.z() + gpx * (x - o.x()) + gpy * (y - o.y());
  if (zp >= h) return h;  // the face is above the free surface here: no contact
  const Eigen::Vector3d rel(x - o.x(), y - o.y(), zp - o.z());
  const double qx = r.col(0).dot(rel), qy = r.col(1).dot(rel);
  const double ex = std::max(0.0, std::abs(qx) - ind.half_width_mm);
  const double ey = std::max(0.0, std::abs(qy) - ind.half_length_mm);
  const double d = std::hypot(ex, ey);
  const double rr = ind.falloff_mm;
  const double k = 1.0 + std::hypot(gpx, gpy);  // the wall rises faster than the face plane falls
  const double wall = k * (d < rr ? 0.5 * d * d / rr : d - 0.5 * rr);
  const double zw = zp + wall;
  if (zw >= h) return h;
  if (gradient) {
    double gx = gpx, gy = gpy;
    if (d > 0) {
      const double slope = k * (d < rr ? d / rr : 1.0);
      const Eigen::Vector3d dpx(1.0, 0.0, gpx), dpy(0.0, 1.0, gpy);
      const double sx = qx < 0 ? -1.0 : 1.0, sy = qy < 0 ? -1.0 : 1.0;
      const double ddx = (ex * sx * r.col(0).dot(dpx) + ey * sy * r.col(1).dot(dpx)) / d;
      const double ddy = (ex * sx * r.col(0).dot(dpy) + ey * sy * r.col(1).dot(dpy)) / d;
      gx += slope * ddx;
      gy += slope * ddy;
    }
    *gradient = Eigen::Vector2d(gx, gy);
  }
  return zw;
}

double indenter_max_slope(const Indenter& ind) {
  if (!ind.active) return 0.0;
  const Eigen::Vector3d n = ind.surface_from_transducer.linear().col(2);
  if (n.z() > -kMinDown) return 0.0;
  const double g = std::hypot(n.x(), n.y()) / -n.z();
  return g + 1.05 * (1.0 + g) * std::sqrt(1.0 + g * g);
}

}  // namespace mcscan::sim
