// Hand-eye calibration (see hand_eye.h): checks, closed form, Ceres refinement, residuals.
#include "mcscan/calibration/hand_eye.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan::calibration {

namespace {

constexpr double kDeg = 180.0 / M_PI;

std::string fmt(double v, int digits = 2) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(digits);
  s << v;
  return s.str();
}

// 6-vector (angle-axis rad, translation mm) <-> isometry.
void to_params(const Eigen::Isometry3d& t, double* p) {
  const Eigen::AngleAxisd aa(t.linear());
  const Eigen::Vector3d r = aa.angle() * aa.axis();
  for (int k = 0; k < 3; ++k) p[k] = r[k], p[3 + k] = t.translation()[k];
}
Eigen::Isometry3d from_params(const double* p) {
  return geometry::make_isometry(Eigen::Vector3d(p[0], p[1], p[2]), Eigen::Vector3d(p[3], p[4], p[5]));
}

// One dot of one image: the projection of the dot through
//   cam_from_marker = cam_from_base * base_from_ee * ee_from_marker
// compared in undistorted normalised coordinates (so any OpenCV distortion model works), scaled by
// the focal lengths so that the residual is in (approximately) pixels.
struct DotResidual {
  DotResidual(const Eigen::Isometry3d& base_from_ee, const cv::Point3f& p_in_marker, const cv::Point2d& observed_norm,
              double fx, double fy)
      : r_be(base_from_ee.linear()), t_be(base_from_ee.translation()), p(p_in_marker.x, p_in_marker.y, p_in_marker.z),
        obs(observed_norm), fx(fx), fy(fy) {}

  template <typename T>
  bool operator()(const T* cam_from_base, const T* ee_from_marker, T* residual) const {
    const T pm[3] = {T(p.x()), T(p.y()), T(p.z())};
    T pe[3];
    ceres::AngleAxisRotatePoint(ee_from_marker, pm, pe);
    for (int k = 0; k < 3; ++k) pe[k] += ee_from_marker[3 + k];
    T pb[3];
    for (int r = 0; r < 3; ++r) pb[r] = T(r_be(r, 0)) * pe[0] + T(r_be(r, 1)) * pe[1] + T(r_be(r, 2)) * pe[2] + T(t_be[r]);
    T pc[3];
    ceres::AngleAxisRotatePoint(cam_from_base, pb, pc);
    for (int k = 0; k < 3; ++k) pc[k] += cam_from_base[3 + k];
    residual[0] = T(fx) * (pc[0] / pc[2] - T(obs.x));
    residual[1] = T(fy) * (pc[1] / pc[2] - T(obs.y));
    return true;
  }

  Eigen::Matrix3d r_be;
  Eigen::Vector3d t_be, p;
  cv::Point2d obs;
  double fx, fy;
};

cv::Mat distortion_or_empty(const tracking::CameraIntrinsics& in) { return in.D.empty() ? cv::Mat() : in.D; }

// Closed form: OpenCV's robot-world/hand-eye problem cTw = cTg gTb bTw with its "gripper" = our
// base, its "base" = our end-effector and its "world" = our marker:
//   cam_from_marker_i = cam_from_base * base_from_ee_i * ee_from_marker.
// Its outputs are R_base2world = wTb (our marker_from_ee) and R_gripper2cam = cTg (our cam_from_base).
void closed_form(const std::vector<HandEyeObservation>& obs, Eigen::Isometry3d& base_from_cam,
                 Eigen::Isometry3d& ee_from_marker) {
  std::vector<cv::Mat> r_cm, t_cm, r_be, t_be;
  for (const auto& o : obs) {
    cv::Mat r, t;
    const Eigen::Matrix3d rc = o.cam_from_marker.linear();
    const Eigen::Vector3d tc = o.cam_from_marker.translation();
    cv::eigen2cv(rc, r);
    cv::eigen2cv(tc, t);
    r_cm.push_back(r.clone());
    t_cm.push_back(t.clone());
    const Eigen::Matrix3d rb = o.base_from_ee.linear();
    const Eigen::Vector3d tb = o.base_from_ee.translation();
    cv::eigen2cv(rb, r);
    cv::eigen2cv(tb, t);
    r_be.push_back(r.clone());
    t_be.push_back(t.clone());
  }
  cv::Mat r_me, t_me, r_cb, t_cb;
  cv::calibrateRobotWorldHandEye(r_cm, t_cm, r_be, t_be, r_me, t_me, r_cb, t_cb, cv::CALIB_ROBOT_WORLD_HAND_EYE_SHAH);
  auto iso = [](const cv::Mat& r, const cv::Mat& t) {
    Eigen::Matrix3d re;
    Eigen::Vector3d te;
    cv::cv2eigen(r, re);
    cv::cv2eigen(t, te);
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    m.topLeftCorner<3, 3>() = re;
    m.topRightCorner<3, 1>() = te;
    return geometry::isometry_from_matrix(m, "hand-eye closed form", 1e-2);
  };
  ee_from_marker = iso(r_me, t_me).inverse();
  base_from_cam = iso(r_cb, t_cb).inverse();
}

// RMS / max reprojection (px, distorted image) of every dot under the chain; per-image RMS in out.
void reprojection(const std::vector<HandEyeObservation>& obs, const std::vector<cv::Point3f>& pts,
                  const tracking::CameraIntrinsics& intr, const Eigen::Isometry3d& base_from_cam,
                  const Eigen::Isometry3d& ee_from_marker, double& rms, double& max, std::vector<double>* per_image) {
  double sum = 0.0;
  std::size_t n = 0;
  max = 0.0;
  if (per_image) per_image->clear();
  for (const auto& o : obs) {
    double r = 0.0, m = 0.0;
    tracking::reprojection_error(pts, o.dots_px, intr, base_from_cam.inverse() * o.base_from_ee * ee_from_marker, r, m);
    sum += r * r * static_cast<double>(pts.size());
    n += pts.size();
    max = std::max(max, m);
    if (per_image) per_image->push_back(r);
  }
  rms = std::sqrt(sum / static_cast<double>(n));
}

}  // namespace

void HandEyeSettings::validate() const {
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0.0; };
  if (min_poses < 3) throw InvalidArgument("min_poses", "must be >= 3 (AX = ZB needs three poses), got " + std::to_string(min_poses));
  if (!nonneg(min_rotation_spread_deg) || min_rotation_spread_deg > 180)
    throw InvalidArgument("min_rotation_spread_deg", "must be in [0, 180] deg");
  if (!nonneg(min_axis_spread_deg) || min_axis_spread_deg > 90) throw InvalidArgument("min_axis_spread_deg", "must be in [0, 90] deg");
  if (!nonneg(min_relative_rotation_deg) || min_relative_rotation_deg > 90)
    throw InvalidArgument("min_relative_rotation_deg", "must be in [0, 90] deg");
  if (!nonneg(huber_px)) throw InvalidArgument("huber_px", "must be >= 0 px (0: no robust loss)");
  if (max_iterations < 1) throw InvalidArgument("max_iterations", "must be >= 1");
  if (!(std::isfinite(max_reprojection_rms_px) && max_reprojection_rms_px > 0))
    throw InvalidArgument("max_reprojection_rms_px", "must be > 0 px");
}

RotationSpread rotation_spread(const std::vector<Eigen::Isometry3d>& poses, double min_relative_rotation_deg) {
  RotationSpread s;
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  int axes = 0;
  for (std::size_t i = 0; i < poses.size(); ++i)
    for (std::size_t j = i + 1; j < poses.size(); ++j) {
      // Relative rotation in the base frame: all about one base axis -> every axis the same.
      const Eigen::AngleAxisd aa(poses[j].linear() * poses[i].linear().transpose());
      const double deg = std::abs(aa.angle()) * kDeg;
      s.max_rotation_deg = std::max(s.max_rotation_deg, deg);
      if (deg < min_relative_rotation_deg) continue;
      scatter += aa.axis() * aa.axis().transpose();
      ++axes;
    }
  if (axes > 0) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(scatter / axes);
    const double l1 = es.eigenvalues()[2], l2 = std::max(0.0, es.eigenvalues()[1]);
    s.axis_spread_deg = l1 > 0 ? 2.0 * std::atan(std::sqrt(l2 / l1)) * kDeg : 0.0;
  }
  return s;
}

HandEyeResult solve_hand_eye(const std::vector<HandEyeObservation>& obs, const tracking::MarkerPattern& pattern,
                             const tracking::CameraIntrinsics& intr, const HandEyeSettings& settings) {
  settings.validate();
  pattern.validate();
  intr.validate();
  const std::vector<cv::Point3f> pts = pattern.object_points();
  for (const auto& o : obs) {
    if (o.dots_px.size() != pts.size())
      throw InvalidArgument("dots_px", o.name + ": " + std::to_string(o.dots_px.size()) + " dots, the pattern has " +
                                           std::to_string(pts.size()));
    if (!geometry::is_finite(o.base_from_ee) || !geometry::is_finite(o.cam_from_marker))
      throw InvalidArgument("base_from_ee", o.name + ": pose is not finite");
  }
  HandEyeResult res;
  res.poses_used = static_cast<int>(obs.size());

  // ---- degenerate sets ----
  if (res.poses_used < settings.min_poses) {
    res.message = "too few poses: " + std::to_string(res.poses_used) + " pair(s) with the marker found, need at least " +
                  std::to_string(settings.min_poses) + " (record more poses with the marker in view)";
    return res;
  }
  std::vector<Eigen::Isometry3d> poses;
  for (const auto& o : obs) poses.push_back(o.base_from_ee);
  const RotationSpread spread = rotation_spread(poses, settings.min_relative_rotation_deg);
  res.rotation_spread_deg = spread.max_rotation_deg;
  res.axis_spread_deg = spread.axis_spread_deg;
  if (spread.max_rotation_deg < settings.min_rotation_spread_deg) {
    res.message = "rotation spread too small: the end-effector orientations differ by at most " +
                  fmt(spread.max_rotation_deg) + " deg, need " + fmt(settings.min_rotation_spread_deg) +
                  " deg (tilt the probe more between poses; translations alone do not determine the rotation)";
    return res;
  }
  if (spread.axis_spread_deg < settings.min_axis_spread_deg) {
    res.message = "rotations all about one axis: the relative rotation axes spread over " + fmt(spread.axis_spread_deg) +
                  " deg, need " + fmt(settings.min_axis_spread_deg) +
                  " deg (rotate the probe about at least two different axes, e.g. tilt and roll)";
    return res;
  }

  // ---- closed form, then refinement ----
  try {
    closed_form(obs, res.base_from_cam_initial, res.ee_from_marker_initial);
  } catch (const std::exception& e) {  // a non-rigid result (InvalidArgument) or cv::Exception
    res.message = std::string("the closed-form AX = ZB solution failed (degenerate or inconsistent poses): ") + e.what();
    return res;
  }
  double max0 = 0.0;
  reprojection(obs, pts, intr, res.base_from_cam_initial, res.ee_from_marker_initial, res.initial_reprojection_rms_px, max0,
               nullptr);
  res.base_from_cam = res.base_from_cam_initial;
  res.ee_from_marker = res.ee_from_marker_initial;
  res.converged = true;
  std::string refine_note;
  if (settings.refine) {
    double cam_from_base[6], ee_from_marker[6];
    to_params(res.base_from_cam_initial.inverse(), cam_from_base);
    to_params(res.ee_from_marker_initial, ee_from_marker);
    const double fx = intr.K.at<double>(0, 0), fy = intr.K.at<double>(1, 1);
    ceres::Problem problem;
    for (const auto& o : obs) {
      std::vector<cv::Point2d> in(o.dots_px.begin(), o.dots_px.end()), norm;
      cv::undistortPoints(in, norm, intr.K, distortion_or_empty(intr));
      for (std::size_t k = 0; k < pts.size(); ++k) {
        auto* cost = new ceres::AutoDiffCostFunction<DotResidual, 2, 6, 6>(new DotResidual(o.base_from_ee, pts[k], norm[k], fx, fy));
        problem.AddResidualBlock(cost, settings.huber_px > 0 ? new ceres::HuberLoss(settings.huber_px) : nullptr,
                                 cam_from_base, ee_from_marker);
      }
    }
    ceres::Solver::Options opt;
    opt.linear_solver_type = ceres::DENSE_QR;
    opt.max_num_iterations = settings.max_iterations;
    opt.function_tolerance = 1e-12;
    opt.gradient_tolerance = 1e-14;
    opt.parameter_tolerance = 1e-10;
    opt.logging_type = ceres::SILENT;
    ceres::Solver::Summary sum;
    ceres::Solve(opt, &problem, &sum);
    res.converged = sum.IsSolutionUsable() && sum.termination_type == ceres::CONVERGENCE;
    if (sum.IsSolutionUsable()) {
      res.base_from_cam = from_params(cam_from_base).inverse();
      res.ee_from_marker = from_params(ee_from_marker);
    }
    if (!res.converged) refine_note = "refinement did not converge (" + sum.message + ")";
  }

  // ---- residuals ----
  std::vector<double> per_image;
  reprojection(obs, pts, intr, res.base_from_cam, res.ee_from_marker, res.reprojection_rms_px, res.reprojection_max_px,
               &per_image);
  double st = 0.0, sr = 0.0;
  for (std::size_t i = 0; i < obs.size(); ++i) {
    const Eigen::Isometry3d via_robot = obs[i].base_from_ee * res.ee_from_marker;
    const Eigen::Isometry3d via_camera = res.base_from_cam * obs[i].cam_from_marker;
    HandEyePoseResidual r;
    r.name = obs[i].name;
    r.translation_mm = geometry::translation_error_mm(via_robot, via_camera);
    r.rotation_deg = geometry::rotation_error_rad(via_robot, via_camera) * kDeg;
    r.reprojection_px = per_image[i];
    st += r.translation_mm * r.translation_mm;
    sr += r.rotation_deg * r.rotation_deg;
    res.per_pose.push_back(r);
  }
  res.loop_translation_rms_mm = std::sqrt(st / static_cast<double>(obs.size()));
  res.loop_rotation_rms_deg = std::sqrt(sr / static_cast<double>(obs.size()));

  if (!res.converged) {
    res.message = refine_note;
  } else if (res.reprojection_rms_px > settings.max_reprojection_rms_px) {
    res.message = "reprojection RMS " + fmt(res.reprojection_rms_px, 3) + " px > " + fmt(settings.max_reprojection_rms_px) +
                  " px: the pairs are inconsistent (measured_cp not taken with its image, the arm still moving, or "
                  "a wrong marker pattern)";
  } else {
    res.ok = true;
    res.message = std::to_string(res.poses_used) + " poses: loop closure " + fmt(res.loop_translation_rms_mm, 3) + " mm, " +
                  fmt(res.loop_rotation_rms_deg, 3) + " deg RMS; reprojection " + fmt(res.reprojection_rms_px, 3) +
                  " px RMS (closed form " + fmt(res.initial_reprojection_rms_px, 3) + " px)";
  }
  return res;
}

HandEyeResult calibrate_hand_eye(const std::vector<HandEyePair>& pairs, const tracking::TrackerOptions& tracker_options,
                                 const tracking::CameraIntrinsics& intr, const HandEyeSettings& settings) {
  settings.validate();
  std::vector<HandEyeObservation> obs;
  std::vector<std::string> not_found;
  for (const auto& p : pairs) {
    tracking::MarkerTracker tracker(tracker_options, intr);
    const tracking::MarkerDetection d = tracker.track(p.image);
    if (!d.found) {
      not_found.push_back(p.name + ": " + d.message);
      continue;
    }
    obs.push_back({p.name, p.base_from_ee, d.cam_from_marker, d.image_points});
  }
  HandEyeResult res = solve_hand_eye(obs, tracker_options.pattern, intr, settings);
  res.not_found = not_found;
  if (!res.ok && static_cast<int>(obs.size()) < settings.min_poses)
    res.message = "marker found in " + std::to_string(obs.size()) + " of " + std::to_string(pairs.size()) +
                  " images, need at least " + std::to_string(settings.min_poses) + " (" + res.message + ")";
  return res;
}

io::HandEyeCalibration HandEyeResult::to_file(const std::string& source) const {
  io::HandEyeCalibration c;
  c.base_from_cam = base_from_cam;
  c.ee_from_marker = ee_from_marker;
  c.residuals.translation_mm = loop_translation_rms_mm;
  c.residuals.rotation_deg = loop_rotation_rms_deg;
  c.residuals.reprojection_px = reprojection_rms_px;
  c.residuals.poses = poses_used;
  c.source = source;
  return c;
}

HandEyeError error_against(const io::HandEyeCalibration& estimate, const io::HandEyeCalibration& truth) {
  HandEyeError e;
  e.base_from_cam_mm = geometry::translation_error_mm(estimate.base_from_cam, truth.base_from_cam);
  e.base_from_cam_deg = geometry::rotation_error_rad(estimate.base_from_cam, truth.base_from_cam) * kDeg;
  if (estimate.ee_from_marker && truth.ee_from_marker) {
    e.ee_from_marker_mm = geometry::translation_error_mm(*estimate.ee_from_marker, *truth.ee_from_marker);
    e.ee_from_marker_deg = geometry::rotation_error_rad(*estimate.ee_from_marker, *truth.ee_from_marker) * kDeg;
  } else {
    e.ee_from_marker_mm = e.ee_from_marker_deg = -1.0;
  }
  return e;
}

}  // namespace mcscan::calibration
