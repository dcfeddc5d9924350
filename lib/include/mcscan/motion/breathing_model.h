#pragma once
// The respiratory model of the paper's Eq. (1): z(t) = z0 - b cos^(2n)(pi t / tau - phi),
// t and tau in frames. z0 is the exhale position (the model's resting value), z0 - b full inhale.
#include <cmath>
#include <string>
#include <vector>

namespace mcscan::motion {

/// Eq. (1), templated so Ceres can differentiate it (t, tau in frames).
template <typename T>
T breathing_eq1(const T& t_frames, const T& z0, const T& b, const T& tau, const T& phi, int n) {
  using std::cos;
  using std::pow;
  const T c = cos(T(M_PI) * t_frames / tau - phi);
  T c2 = c * c, p = T(1.0);
  for (int i = 0; i < n; ++i) p = p * c2;
  return z0 - b * p;
}

struct BreathingModel {
  double z0_mm = 0.0;       // exhale position (mm, along the principal direction)
  double b_mm = 0.0;        // amplitude (mm)
  double tau_frames = 1.0;  // period (frames)
  double phi_rad = 0.0;     // phase (rad)
  int n = 3;                // asymmetry degree (cos^(2n))
  double fps = 25.0;        // frames per second, converts tau and t to seconds

  /// Throws InvalidArgument naming the field when a parameter is out of range.
  void validate() const;

  double at_frame(double t_frames) const {
    return breathing_eq1(t_frames, z0_mm, b_mm, tau_frames, phi_rad, n);
  }
  double at_time(double t_s) const { return at_frame(t_s * fps); }
  double tau_s() const { return tau_frames / fps; }

  /// Frame times (fractional frames) in [t0, t1] at which the model is at exhale (z = z0 and the
  /// cosine term is zero): pi t / tau - phi = pi/2 + k pi.
  std::vector<double> exhale_frames(double t0_frames, double t1_frames) const;
  /// Frame times of full inhale (z = z0 - b): pi t / tau - phi = k pi.
  std::vector<double> inhale_frames(double t0_frames, double t1_frames) const;
};

/// A named profile of the paper (§3): P1 tau 75 frames b 3 mm, P2 tau 125 b 3, P3 tau 125 b 5.
/// Throws InvalidArgument for an unknown profile number.
BreathingModel paper_profile(int profile, double fps = 25.0);

}  // namespace mcscan::motion
