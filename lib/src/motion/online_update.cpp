#include "mcscan/motion/online_update.h"

#include <ceres/ceres.h>

#include <cmath>
#include <fmt/format.h>
#include <opencv2/calib3d.hpp>

#include "mcscan/core/error.h"

namespace mcscan::motion {

void OnlineUpdateSettings::validate() const {
  if (!(cycles_kept > 0)) throw InvalidArgument("cycles_kept", "must be > 0");
  if (!(min_window_cycles > 0 && min_window_cycles <= cycles_kept))
    throw InvalidArgument("min_window_cycles", "must be in (0, cycles_kept]");
  if (min_samples < 3) throw InvalidArgument("min_samples", "must be >= 3");
  if (!(ransac_reprojection_px > 0)) throw InvalidArgument("ransac_reprojection_px", "must be > 0");
  if (!(min_inlier_fraction >= 0 && min_inlier_fraction <= 1)) throw InvalidArgument("min_inlier_fraction", "must be in [0, 1]");
  if (min_points < 2) throw InvalidArgument("min_points", "must be >= 2");
  if (max_iterations < 1) throw InvalidArgument("max_iterations", "must be >= 1");
}

namespace {
struct PhaseResidual {
  PhaseResidual(double t, double z, const BreathingModel& m) : t_(t), z_(z), m_(m) {}
  template <typename T>
  bool operator()(const T* phi, T* r) const {
    r[0] = breathing_eq1(T(t_), T(m_.z0_mm), T(m_.b_mm), T(m_.tau_frames), phi[0], m_.n) - T(z_);
    return true;
  }
  double t_, z_;
  BreathingModel m_;
};
// phi, z0, b together (the ones not updated are held constant in Ceres).
struct PhaseOffsetAmplitudeResidual {
  PhaseOffsetAmplitudeResidual(double t, double z, const BreathingModel& m) : t_(t), z_(z), m_(m) {}
  template <typename T>
  bool operator()(const T* phi, const T* z0, const T* b, const T* tau, T* r) const {
    r[0] = breathing_eq1(T(t_), z0[0], b[0], tau[0], phi[0], m_.n) - T(z_);
    return true;
  }
  double t_, z_;
  BreathingModel m_;
};

double wrap_pi(double phi) {
  double w = std::fmod(phi, M_PI);
  return w < 0 ? w + M_PI : w;
}
}  // namespace

double phase_error_rad(const BreathingModel& a, const BreathingModel& b, double t) {
  double d = (M_PI * t / a.tau_frames - a.phi_rad) - (M_PI * t / b.tau_frames - b.phi_rad);
  d = std::fmod(d, M_PI);
  if (d > M_PI / 2) d -= M_PI;
  if (d <= -M_PI / 2) d += M_PI;
  return d;
}

OnlinePhaseUpdater::OnlinePhaseUpdater(const BreathingModel& learned, const Eigen::Vector3d& direction_cam,
                                       const cv::Matx33d& K, const cv::Mat& dist,
                                       const OnlineUpdateSettings& settings)
    : model_(learned), learned_tau_(learned.tau_frames), K_(K), dist_(dist.clone()), s_(settings) {
  learned.validate();
  s_.validate();
  if (!direction_cam.allFinite() || direction_cam.norm() < 1e-9)
    throw InvalidArgument("direction_cam", "must be a finite non-zero vector");
  direction_ = direction_cam.normalized();
  for (int i = 0; i < 9; ++i)
    if (!std::isfinite(K_.val[i])) throw InvalidArgument("K", "must be finite");
  if (!(K_(0, 0) > 0 && K_(1, 1) > 0)) throw InvalidArgument("K", "focal lengths must be > 0");
}

RegionPose OnlinePhaseUpdater::add_frame(double t, const std::vector<cv::Point2f>& img,
                                         const std::vector<cv::Point3f>& ref) {
  if (img.size() != ref.size())
    throw InvalidArgument("image_points_px", fmt::format("{} image points but {} reference points", img.size(), ref.size()));
  if (!std::isfinite(t)) throw InvalidArgument("t_frames", "must be finite");
  RegionPose out;
  if (static_cast<int>(img.size()) < s_.min_points) {
    out.message = fmt::format("{} tracked points, need >= {}", img.size(), s_.min_points);
    return out;
  }
  const AlongDirection a = displacement_along_direction(img, ref);
  out.inliers = a.inliers;
  out.rms_px = a.rms_px;
  if (!a.found) {
    out.message = a.message;
    return out;
  }
  out.z_mm = a.s_mm;
  out.displacement_mm = a.s_mm * direction_;
  out.found = true;
  add_sample(t, out.z_mm);
  return out;
}

OnlinePhaseUpdater::AlongDirection OnlinePhaseUpdater::displacement_along_direction(const std::vector<cv::Point2f>& img,
                                                                                  const std::vector<cv::Point3f>& ref) const {
  // The tissue moves along the learned direction d (Eq. (1) is 1-D): the points are P_i + s d,
  // and s is the one unknown. In normalised coordinates (x, y) of the measured point,
  // x (P_z + s d_z) = P_x + s d_x (and y): linear in s, one estimate per point and a weighted
  // least squares over the consensus. (A 6-DOF PnP of the small, nearly flat region, projected on
  // d, trades the depth translation against a tilt: 0.4-1.6 times the true motion, region by region.)
  AlongDirection r;
  const std::size_t n = img.size();
  std::vector<cv::Point2f> und;
  cv::undistortPoints(img, und, cv::Mat(K_), dist_, cv::noArray(), cv::noArray(),
                      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 1e-10));
  const double f = 0.5 * (K_(0, 0) + K_(1, 1));
  const Eigen::Vector3d& d = direction_;
  // Per point: residual(s) = a s - b (2-vector, normalised units), scaled by the depth to the
  // geometric error; s_i = a.b / a.a.
  std::vector<Eigen::Vector2d> A(n), B(n);
  std::vector<double> si, w(n);
  double observable = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double x = und[i].x, y = und[i].y;
    if (!std::isfinite(x) || !std::isfinite(y) || !(ref[i].z > 0)) throw InvalidArgument("points", "must be finite, in front of the camera");
    A[i] = Eigen::Vector2d(x * d.z() - d.x(), y * d.z() - d.y());
    B[i] = Eigen::Vector2d(ref[i].x - x * ref[i].z, ref[i].y - y * ref[i].z);
    w[i] = 1.0 / (static_cast<double>(ref[i].z) * ref[i].z);
    observable += w[i] * A[i].squaredNorm();
    if (A[i].squaredNorm() > 1e-12) si.push_back(A[i].dot(B[i]) / A[i].squaredNorm());
  }
  // Image motion per mm along d (px/mm, RMS over the points): too small and s is not measurable.
  const double px_per_mm = f * std::sqrt(observable / static_cast<double>(n));
  if (!(px_per_mm > 0.2) || si.size() < static_cast<std::size_t>(s_.min_points)) {
    r.message = fmt::format("the learned direction moves the region by {:.2f} px/mm in the image: not measurable", px_per_mm);
    return r;
  }
  std::nth_element(si.begin(), si.begin() + static_cast<std::ptrdiff_t>(si.size() / 2), si.end());
  double s = si[si.size() / 2];
  auto residual_px = [&](std::size_t i, double sv) { return f * std::sqrt(w[i]) * (A[i] * sv - B[i]).norm() /
                                                              std::max(1e-6, 1.0 + sv * d.z() / ref[i].z); };
  std::vector<char> in(n, 0);
  for (int it = 0; it < 4; ++it) {  // inliers of the consensus, then (depth-weighted) least squares on them
    double num = 0, den = 0;
    r.inliers = 0;
    for (std::size_t i = 0; i < n; ++i) {
      in[i] = residual_px(i, s) <= s_.ransac_reprojection_px;
      if (!in[i]) continue;
      ++r.inliers;
      const double wi = w[i] / std::pow(1.0 + s * d.z() / ref[i].z, 2);
      num += wi * A[i].dot(B[i]);
      den += wi * A[i].squaredNorm();
    }
    if (r.inliers < s_.min_points || !(den > 0)) break;
    s = num / den;
  }
  double e2 = 0;
  int m = 0;
  for (std::size_t i = 0; i < n; ++i)
    if (in[i]) e2 += std::pow(residual_px(i, s), 2), ++m;
  r.rms_px = m > 0 ? std::sqrt(e2 / m) : NAN;
  const int need = std::max(s_.min_points, static_cast<int>(std::ceil(s_.min_inlier_fraction * static_cast<double>(n))));
  if (r.inliers < need) {
    r.message = fmt::format("{} of {} points agree on the displacement along the learned direction (within {:.2f} px), need >= {}",
                            r.inliers, n, s_.ransac_reprojection_px, need);
    return r;
  }
  if (!std::isfinite(s)) {
    r.message = "the displacement along the learned direction is not finite";
    return r;
  }
  r.s_mm = s;
  r.found = true;
  return r;
}

void OnlinePhaseUpdater::add_sample(double t, double z) {
  if (!std::isfinite(t) || !std::isfinite(z)) throw InvalidArgument("sample", "t and z must be finite");
  if (!window_.empty() && t <= window_.back().first)
    throw InvalidArgument("t_frames", fmt::format("must increase ({} after {})", t, window_.back().first));
  window_.emplace_back(t, z);
  trim();
}

void OnlinePhaseUpdater::trim() {
  const double keep = s_.cycles_kept * learned_tau_;
  while (!window_.empty() && window_.back().first - window_.front().first > keep) window_.pop_front();
}

PhaseUpdate OnlinePhaseUpdater::update() {
  PhaseUpdate u;
  u.model = model_;
  u.phi_before_rad = u.phi_after_rad = model_.phi_rad;
  u.samples = window_.size();
  const double span = window_.empty() ? 0.0 : window_.back().first - window_.front().first;
  if (static_cast<int>(window_.size()) < s_.min_samples || span < s_.min_window_cycles * learned_tau_) {
    u.message = fmt::format("window holds {} samples over {:.1f} frames; need >= {} samples over {:.1f} frames",
                            window_.size(), span, s_.min_samples, s_.min_window_cycles * learned_tau_);
    return u;
  }
  const bool extra = s_.update_offset || s_.update_amplitude || s_.update_period;
  // For a given phi: z0 and/or b by linear least squares (z = z0 - b c), the others as learned.
  auto solve_linear = [&](double phi, double& z0, double& b) {
    z0 = model_.z0_mm;
    b = model_.b_mm;
    if (!extra) return;
    BreathingModel m = model_;
    m.phi_rad = phi;
    m.z0_mm = 0;
    m.b_mm = -1;  // at_frame = c
    double N = 0, Sc = 0, Scc = 0, Sz = 0, Szc = 0;
    for (const auto& [t, z] : window_) {
      const double c = m.at_frame(t);
      N += 1; Sc += c; Scc += c * c; Sz += z; Szc += z * c;
    }
    if (s_.update_offset && s_.update_amplitude) {
      const double det = N * Scc - Sc * Sc;
      if (det > 1e-12 * N * N) {
        const double z0n = (Sz * Scc - Sc * Szc) / det, bn = (Sc * Sz - N * Szc) / det;
        if (bn > 0.2 * model_.b_mm) { z0 = z0n; b = bn; return; }
      }
      z0 = (Sz + b * Sc) / N;  // amplitude unusable: offset only
    } else if (s_.update_offset) {
      z0 = (Sz + b * Sc) / N;
    } else if (Scc > 0) {
      b = std::max(0.2 * model_.b_mm, (z0 * Sc - Szc) / Scc);
    }
  };
  auto rms_of = [&](double phi, double z0, double b) {
    BreathingModel m = model_;
    m.phi_rad = phi;
    m.z0_mm = z0;
    m.b_mm = b;
    double s = 0;
    for (const auto& [t, z] : window_) s += std::pow(m.at_frame(t) - z, 2);
    return std::sqrt(s / static_cast<double>(window_.size()));
  };
  u.rms_before_mm = rms_of(model_.phi_rad, model_.z0_mm, model_.b_mm);
  double phi = model_.phi_rad, z0 = model_.z0_mm, b = model_.b_mm, tau = model_.tau_frames, best = u.rms_before_mm;
  for (int i = 0; i < 90; ++i) {  // scan, then refine: the cost has a local minimum per pi/n
    const double p = M_PI * i / 90.0;
    double z0p, bp;
    solve_linear(p, z0p, bp);
    const double r = rms_of(p, z0p, bp);
    if (r < best) { best = r; phi = p; z0 = z0p; b = bp; }
  }
  ceres::Problem problem;
  for (const auto& [t, z] : window_) {
    if (extra)
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<PhaseOffsetAmplitudeResidual, 1, 1, 1, 1, 1>(
                                   new PhaseOffsetAmplitudeResidual(t, z, model_)),
                               nullptr, &phi, &z0, &b, &tau);
    else
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<PhaseResidual, 1, 1>(new PhaseResidual(t, z, model_)),
                               nullptr, &phi);
  }
  if (extra) {
    if (!s_.update_offset) problem.SetParameterBlockConstant(&z0);
    if (!s_.update_amplitude) problem.SetParameterBlockConstant(&b);
    else problem.SetParameterLowerBound(&b, 0, 0.2 * model_.b_mm);
    if (!s_.update_period) {
      problem.SetParameterBlockConstant(&tau);
    } else {  // bounded around the learned period (the model's own, which trim() uses)
      problem.SetParameterLowerBound(&tau, 0, 0.75 * learned_tau_);
      problem.SetParameterUpperBound(&tau, 0, 1.25 * learned_tau_);
    }
  }
  ceres::Solver::Options opt;
  opt.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  opt.linear_solver_type = ceres::DENSE_QR;
  opt.max_num_iterations = s_.max_iterations;
  opt.logging_type = ceres::SILENT;
  opt.num_threads = 1;
  ceres::Solver::Summary sum;
  ceres::Solve(opt, &problem, &sum);
  if (!sum.IsSolutionUsable() || !std::isfinite(phi) || !std::isfinite(z0) || !std::isfinite(b) || !std::isfinite(tau)) {
    u.message = "phase refinement failed: " + sum.message;
    return u;
  }
  u.rms_after_mm = rms_of(phi, z0, b);
  u.phi_after_rad = wrap_pi(phi);
  model_.phi_rad = u.phi_after_rad;
  model_.z0_mm = z0;
  model_.b_mm = b;
  model_.tau_frames = tau;
  u.model = model_;
  u.converged = true;
  return u;
}

}  // namespace mcscan::motion
