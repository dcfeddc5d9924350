// Simulated hand-eye dataset (see sim_hand_eye.h).
#include "mcscan/live/sim_hand_eye.h"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "mcscan/calibration/hand_eye_dataset.h"
#include "mcscan/core/error.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::live {

namespace fs = std::filesystem;

namespace {

constexpr double kRad = M_PI / 180.0;

tracking::CameraIntrinsics left_intrinsics(const io::StereoCalibration& c) {
  tracking::CameraIntrinsics in;
  in.K = c.M1.clone();
  in.D = c.D1.reshape(1, 1).clone();
  return in;
}

std::vector<cv::Point2f> project(const std::vector<cv::Point3f>& pts, const tracking::CameraIntrinsics& in,
                                 const Eigen::Isometry3d& cam_from_marker) {
  cv::Mat r, rvec, tvec;
  const Eigen::Matrix3d re = cam_from_marker.linear();
  cv::eigen2cv(re, r);
  cv::Rodrigues(r, rvec);
  const Eigen::Vector3d t = cam_from_marker.translation();
  tvec = (cv::Mat_<double>(3, 1) << t.x(), t.y(), t.z());
  std::vector<cv::Point2f> out;
  cv::projectPoints(pts, rvec, tvec, in.K, in.D, out);
  return out;
}

// The marker facing the camera with every dot well inside the image.
bool marker_in_view(const Eigen::Isometry3d& cam_from_marker, const tracking::MarkerPattern& pattern,
                    const tracking::CameraIntrinsics& in, cv::Size size, double border_px) {
  const auto pts = pattern.object_points();
  for (const auto& p : pts)
    if ((cam_from_marker * Eigen::Vector3d(p.x, p.y, p.z)).z() < 10.0) return false;
  const Eigen::Vector3d to_cam = -cam_from_marker.translation().normalized();
  if (cam_from_marker.linear().col(2).dot(to_cam) < std::cos(70.0 * kRad)) return false;
  const double margin = border_px + 0.5 * pattern.dot_diameter_mm * in.K.at<double>(0, 0) / cam_from_marker.translation().z();
  for (const auto& q : project(pts, in, cam_from_marker))
    if (q.x < margin || q.y < margin || q.x > size.width - margin || q.y > size.height - margin) return false;
  return true;
}

// Redraws the marker plate and its dots, each dot displaced by its own offset (px): dot-centre
// noise of known size in the image (a printed plate seen through a real camera's noise and blur).
void redraw_marker_with_noise(cv::Mat& image, const tracking::MarkerPattern& pattern, const tracking::CameraIntrinsics& in,
                              const Eigen::Isometry3d& cam_from_marker, const std::vector<cv::Point2f>& offsets_px,
                              double plate_border_mm, double plate_grey, double dot_grey) {
  const auto centres = pattern.object_points();
  float x0 = 1e9f, x1 = -1e9f, y0 = 1e9f, y1 = -1e9f;
  for (const auto& c : centres) x0 = std::min(x0, c.x), x1 = std::max(x1, c.x), y0 = std::min(y0, c.y), y1 = std::max(y1, c.y);
  const float b = static_cast<float>(plate_border_mm + 0.5 * pattern.dot_diameter_mm);
  constexpr int kShift = 4;
  auto fill = [&](const std::vector<cv::Point3f>& outline, cv::Point2f offset, double grey) {
    std::vector<cv::Point> poly;
    for (const auto& q : project(outline, in, cam_from_marker))
      poly.emplace_back(cvRound((q.x + offset.x) * (1 << kShift)), cvRound((q.y + offset.y) * (1 << kShift)));
    cv::fillConvexPoly(image, poly, cv::Scalar::all(grey), cv::LINE_AA, kShift);
  };
  // The plate polygon sampled along its edges (distortion bends straight edges).
  std::vector<cv::Point3f> plate;
  const cv::Point3f corners[4] = {{x0 - b, y0 - b, 0}, {x1 + b, y0 - b, 0}, {x1 + b, y1 + b, 0}, {x0 - b, y1 + b, 0}};
  for (int e = 0; e < 4; ++e)
    for (int k = 0; k < 8; ++k) plate.push_back(corners[e] + (corners[(e + 1) % 4] - corners[e]) * (k / 8.0f));
  fill(plate, {0, 0}, plate_grey);
  const float r = static_cast<float>(0.5 * pattern.dot_diameter_mm);
  std::vector<cv::Point3f> circle(48);
  for (std::size_t d = 0; d < centres.size(); ++d) {
    for (std::size_t k = 0; k < circle.size(); ++k) {
      const float a = static_cast<float>(2.0 * M_PI * static_cast<double>(k) / static_cast<double>(circle.size()));
      circle[k] = {centres[d].x + r * std::cos(a), centres[d].y + r * std::sin(a), 0.0f};
    }
    fill(circle, offsets_px[d], dot_grey);
  }
}

}  // namespace

void SimHandEyeOptions::validate() const {
  world.scene.validate();
  world.probe.validate();
  world.marker.validate();
  auto in = [](double v, double lo, double hi) { return std::isfinite(v) && v >= lo && v <= hi; };
  if (poses < 1 || poses > 500) throw InvalidArgument("poses", "must be in 1..500 (got " + std::to_string(poses) + ")");
  if (!in(noise_px, 0, 10)) throw InvalidArgument("noise_px", "must be in [0, 10] px");
  if (!in(pose_noise_mm, 0, 20)) throw InvalidArgument("pose_noise_mm", "must be in [0, 20] mm");
  if (!in(pose_noise_deg, 0, 10)) throw InvalidArgument("pose_noise_deg", "must be in [0, 10] deg");
  if (!in(max_tilt_deg, 0, 70)) throw InvalidArgument("max_tilt_deg", "must be in [0, 70] deg");
  if (!in(max_roll_deg, 0, 180)) throw InvalidArgument("max_roll_deg", "must be in [0, 180] deg");
  if (!in(lift_min_mm, 0, 100) || !in(lift_max_mm, lift_min_mm, 100))
    throw InvalidArgument("lift_max_mm", "need 0 <= lift_min_mm <= lift_max_mm <= 100 mm");
  if (!in(lateral_mm, 0, 100)) throw InvalidArgument("lateral_mm", "must be in [0, 100] mm");
  if (!in(border_px, 0, 200)) throw InvalidArgument("border_px", "must be in [0, 200] px");
  if (out_dir.empty()) throw InvalidArgument("out_dir", "must be given");
}

SimHandEyeResult simulate_hand_eye_dataset(const SimHandEyeOptions& o, const ProgressFn& progress) {
  o.validate();
  if (fs::exists(o.out_dir) && (!fs::is_directory(o.out_dir) || !fs::is_empty(o.out_dir)))
    throw FileError(o.out_dir, "must be an empty folder or absent");
  fs::create_directories(fs::path(o.out_dir) / "left");

  SimWorldOptions wo = o.world;
  wo.psm.noise_translation_mm = o.pose_noise_mm;
  wo.psm.noise_rotation_rad = o.pose_noise_deg * kRad;
  wo.psm.seed = o.seed;
  SimWorld world(wo);
  world.set_probe_visible(true);
  const tracking::CameraIntrinsics intr = left_intrinsics(world.calibration());
  const cv::Size size = world.calibration().image_size;
  const tracking::MarkerPattern& pattern = world.marker();

  // Nominal pose: the transducer where the world's camera placement puts it with the arm in the
  // middle of its ranges (on the tissue centre, facing it), i.e. the marker facing the camera.
  const sim::PsmKinematics& kin = world.psm().kinematics();
  const Eigen::Isometry3d cam_from_transducer_nom =
      world.base_from_cam().inverse() * kin.forward(kin.mid_configuration(0.6)) * world.ee_from_transducer();
  const Eigen::Isometry3d cam_from_marker_nom = cam_from_transducer_nom * world.probe().marker_from_transducer.inverse();
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& p : pattern.object_points()) centre += Eigen::Vector3d(p.x, p.y, p.z);
  centre /= pattern.dot_count();

  std::mt19937_64 rng(o.seed * 0x9E3779B97F4A7C15ull + 7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> gauss(0.0, 1.0);
  tracking::TrackerOptions topts;
  topts.pattern = pattern;

  SimHandEyeResult res;
  res.dir = o.out_dir;
  std::vector<calibration::HandEyeDatasetEntry> entries;
  StereoFrame frame;
  const int max_attempts = 40 * o.poses;
  while (res.poses < o.poses) {
    if (res.attempts >= max_attempts)
      throw InvariantError("simulate hand-eye: only " + std::to_string(res.poses) + " usable poses in " +
                           std::to_string(res.attempts) + " attempts (reduce max_tilt_deg / max_roll_deg / lateral_mm)");
    ++res.attempts;
    // Tilt about a random axis in the marker plane, roll about its normal, both about the dots' centre.
    const double phi = 2.0 * M_PI * u(rng), tilt = o.max_tilt_deg * kRad * std::sqrt(u(rng));
    const double roll = o.max_roll_deg * kRad * (2.0 * u(rng) - 1.0);
    Eigen::Isometry3d nom_from_marker = Eigen::Isometry3d::Identity();
    nom_from_marker.linear() = (Eigen::AngleAxisd(tilt, Eigen::Vector3d(std::cos(phi), std::sin(phi), 0.0)) *
                                Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()))
                                   .toRotationMatrix();
    nom_from_marker.translation() = centre - nom_from_marker.linear() * centre;
    Eigen::Isometry3d cam_from_marker = cam_from_marker_nom * nom_from_marker;
    const double lift = o.lift_min_mm + (o.lift_max_mm - o.lift_min_mm) * u(rng);
    cam_from_marker.translation() += cam_from_transducer_nom.linear() * Eigen::Vector3d(0, 0, -lift) +
                                     Eigen::Vector3d(o.lateral_mm * (2 * u(rng) - 1), o.lateral_mm * (2 * u(rng) - 1), 0.0);
    if (!marker_in_view(cam_from_marker, pattern, intr, size, o.border_px)) continue;

    const Eigen::Isometry3d goal = world.base_from_cam() * cam_from_marker * world.ee_from_marker().inverse();
    if (!world.psm().servo_cp(goal).accepted) continue;
    for (int k = 0; k < 400 && (world.psm().measured_js() - world.psm().setpoint_js()).norm() > 1e-9; ++k)
      world.psm().step(0.02);  // settle (first-order joints, velocity limits)

    const auto t0 = std::chrono::steady_clock::now();
    world.grab(frame, false);
    res.render_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const Eigen::Isometry3d cam_from_marker_true =
        world.base_from_cam().inverse() * world.psm().true_cp() * world.ee_from_marker();
    if (!marker_in_view(cam_from_marker_true, pattern, intr, size, o.border_px)) continue;
    cv::Mat image = frame.left;
    if (o.noise_px > 0) {
      std::vector<cv::Point2f> offsets(static_cast<std::size_t>(pattern.dot_count()));
      for (auto& d : offsets) d = cv::Point2f(static_cast<float>(o.noise_px * gauss(rng)), static_cast<float>(o.noise_px * gauss(rng)));
      const sim::ProbeLook look;
      redraw_marker_with_noise(image, pattern, intr, cam_from_marker_true, offsets, look.plate_border_mm, look.plate_grey,
                               look.dot_grey);
    }
    // Keep only poses where the marker is detected (as an operator checks the marker is tracked).
    tracking::MarkerTracker tracker(topts, intr);
    if (!tracker.track(image).found) continue;

    char name[32];
    std::snprintf(name, sizeof name, "left/%06d.png", res.poses);
    const std::string path = (fs::path(o.out_dir) / name).string();
    io::write_image_atomic(path, image, /*sync=*/false);
    entries.push_back({name, world.psm().measured_cp()});
    ++res.poses;
    report(progress, static_cast<std::size_t>(res.poses), static_cast<std::size_t>(o.poses));
  }

  calibration::write_hand_eye_poses(o.out_dir, entries);
  io::write_stereo_calibration((fs::path(o.out_dir) / calibration::kHandEyeCalibrationFile).string(), world.calibration());
  io::HandEyeCalibration truth;
  truth.base_from_cam = world.base_from_cam();
  truth.ee_from_marker = world.ee_from_marker();
  truth.residuals.poses = res.poses;
  truth.source = "ground truth of mcscan simulate hand-eye (scene " + wo.scene.scene_name() + ", seed " +
                 std::to_string(wo.scene.seed) + ", poses seed " + std::to_string(o.seed) + ", noise " +
                 std::to_string(o.noise_px) + " px, pose noise " + std::to_string(o.pose_noise_mm) + " mm " +
                 std::to_string(o.pose_noise_deg) + " deg)";
  io::write_hand_eye((fs::path(o.out_dir) / calibration::kHandEyeTruthFile).string(), truth);
  return res;
}

}  // namespace mcscan::live
