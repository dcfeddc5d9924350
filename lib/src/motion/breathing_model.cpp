#include "mcscan/motion/breathing_model.h"

#include <cmath>

#include "mcscan/core/error.h"

namespace mcscan::motion {

void BreathingModel::validate() const {
  auto finite = [](double v) { return std::isfinite(v); };
  if (!finite(z0_mm)) throw InvalidArgument("z0_mm", "must be finite");
  if (!finite(b_mm) || b_mm < 0) throw InvalidArgument("b_mm", "must be finite and >= 0");
  if (!finite(tau_frames) || tau_frames <= 1.0) throw InvalidArgument("tau_frames", "must be > 1 frame");
  if (!finite(phi_rad)) throw InvalidArgument("phi_rad", "must be finite");
  if (n < 1 || n > 8) throw InvalidArgument("n", "must be in 1..8");
  if (!finite(fps) || fps <= 0) throw InvalidArgument("fps", "must be > 0");
}

namespace {
std::vector<double> times_with_offset(const BreathingModel& m, double offset, double t0, double t1) {
  // pi t / tau - phi = offset + k pi  <=>  t = tau (phi + offset + k pi) / pi
  std::vector<double> out;
  const double base = m.tau_frames * (m.phi_rad + offset) / M_PI;
  const double k0 = std::ceil((t0 - base) / m.tau_frames);
  for (double k = k0;; k += 1.0) {
    const double t = base + k * m.tau_frames;
    if (t > t1) break;
    out.push_back(t);
  }
  return out;
}
}  // namespace

std::vector<double> BreathingModel::exhale_frames(double t0, double t1) const {
  return times_with_offset(*this, M_PI / 2, t0, t1);
}
std::vector<double> BreathingModel::inhale_frames(double t0, double t1) const {
  return times_with_offset(*this, 0.0, t0, t1);
}

BreathingModel paper_profile(int profile, double fps) {
  BreathingModel m;
  m.fps = fps;
  m.n = 3;
  switch (profile) {
    case 1: m.tau_frames = 75; m.b_mm = 3; break;
    case 2: m.tau_frames = 125; m.b_mm = 3; break;
    case 3: m.tau_frames = 125; m.b_mm = 5; break;
    default: throw InvalidArgument("profile", "must be 1, 2 or 3 (got " + std::to_string(profile) + ")");
  }
  return m;
}

}  // namespace mcscan::motion
