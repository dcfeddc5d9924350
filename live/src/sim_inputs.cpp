// The simulator's side of the session: the files a real user would have for its world, and its
// ground truth (metrics only). The session reads these files like any other.
#include <cmath>
#include <filesystem>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/planning/zigzag.h"
#include "mcscan/reconstruction/segmentation.h"

namespace fs = std::filesystem;

namespace mcscan::live {

namespace {

cv::Rect project_box(const io::StereoCalibration& calib, const std::vector<Eigen::Vector3d>& pts_cam) {
  std::vector<cv::Point3d> p;
  for (const auto& q : pts_cam) p.emplace_back(q.x(), q.y(), q.z());
  std::vector<cv::Point2d> px;
  cv::projectPoints(p, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
  return cv::boundingRect(std::vector<cv::Point2f>(px.begin(), px.end()));
}

/// The tumour seen nearest the image centre (the surgeon points the endoscope at it).
std::size_t target_tumour(const sim::Scene& scene, const io::StereoCalibration& calib) {
  std::size_t best_i = 0;
  double best = 1e18;
  for (std::size_t i = 0; i < scene.tumours().size(); ++i) {
    const cv::Rect r = project_box(calib, {scene.cam_from_surface(0.0) * scene.tumours()[i].surface_from_tumour.translation()});
    const double d = std::hypot(r.x - calib.image_size.width / 2.0, r.y - calib.image_size.height / 2.0);
    if (d < best) {
      best = d;
      best_i = i;
    }
  }
  return best_i;
}

/// The target region a user draws from pre-operative imaging: the surface above the tumour
/// (along the normal, where the probe will stand, not the tumour's own oblique projection),
/// grown along the scan direction so that the sweep starts and ends beyond the tumour.
cv::Rect target_roi(const sim::Scene& scene, const sim::Tumour& tumour, const io::StereoCalibration& calib, int margin_px) {
  std::vector<Eigen::Vector3d> pts;
  const Eigen::Isometry3d cam_from_surface0 = scene.cam_from_surface(0.0);
  for (int i = 0; i < 64; ++i) {
    const double a = 2 * M_PI * i / 64;
    for (const double e : {-1.0, 0.0, 1.0}) {
      const Eigen::Vector3d p_in_surface = tumour.surface_from_tumour *
          Eigen::Vector3d(tumour.radii_mm.x() * std::cos(a), tumour.radii_mm.y() * std::sin(a), e * tumour.radii_mm.z());
      pts.push_back(cam_from_surface0 * scene.surface_point(p_in_surface.x(), p_in_surface.y()));
    }
  }
  cv::Rect roi = project_box(calib, pts);
  const bool along_y = planning::lines_toward_centre(roi, calib.image_size) == planning::PlanOptions::LineAxis::ImageY;
  const int along = margin_px, across = 4;
  const int gx = along_y ? across : along, gy = along_y ? along : across;
  return cv::Rect(roi.x - gx, roi.y - gy, roi.width + 2 * gx, roi.height + 2 * gy);
}

}  // namespace

reconstruction::Mesh ellipsoid_mesh(const Eigen::Vector3d& r, int stacks, int slices) {
  reconstruction::Mesh m;
  m.vertices.push_back(Eigen::Vector3d(0, 0, r.z()));
  for (int i = 1; i < stacks; ++i) {
    const double th = M_PI * i / stacks;
    for (int j = 0; j < slices; ++j) {
      const double ph = 2 * M_PI * j / slices;
      m.vertices.push_back(Eigen::Vector3d(r.x() * std::sin(th) * std::cos(ph), r.y() * std::sin(th) * std::sin(ph), r.z() * std::cos(th)));
    }
  }
  m.vertices.push_back(Eigen::Vector3d(0, 0, -r.z()));
  const int south = static_cast<int>(m.vertices.size()) - 1;
  auto ring = [&](int i, int j) { return 1 + (i - 1) * slices + (j % slices); };
  for (int j = 0; j < slices; ++j) m.triangles.push_back({0, ring(1, j), ring(1, j + 1)});
  for (int i = 1; i + 1 < stacks; ++i)
    for (int j = 0; j < slices; ++j) {
      m.triangles.push_back({ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)});
      m.triangles.push_back({ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)});
    }
  for (int j = 0; j < slices; ++j) m.triangles.push_back({south, ring(stacks - 1, j + 1), ring(stacks - 1, j)});
  return m;
}

std::vector<Eigen::Vector2d> SimGroundTruth::expert_contour_px(const Eigen::Isometry3d& cam_from_transducer, double t_s,
                                                               const geometry::TransducerFromUsImage& t_from_u, int width,
                                                               int height) const {
  // The tumour's cross-section with the true image plane, traced on the pixel grid (as an
  // annotator would trace it): p_in_tumour(u, v) = o + u du + v dv, scaled by the radii.
  const sim::Tumour& tumour = w_.scene().tumours().at(tumour_);
  const Eigen::Isometry3d tumour_from_transducer =
      (w_.scene().cam_from_surface(t_s * w_.fps()) * tumour.surface_from_tumour).inverse() * cam_from_transducer;
  const Eigen::Matrix4d a = t_from_u.matrix();
  const Eigen::Vector3d inv_r = tumour.radii_mm.cwiseInverse();
  const Eigen::Vector3d o = (tumour_from_transducer * Eigen::Vector3d(a.block<3, 1>(0, 3))).cwiseProduct(inv_r);
  const Eigen::Vector3d du = (tumour_from_transducer.linear() * a.block<3, 1>(0, 0)).cwiseProduct(inv_r);
  const Eigen::Vector3d dv = (tumour_from_transducer.linear() * a.block<3, 1>(0, 1)).cwiseProduct(inv_r);
  cv::Mat mask(height, width, CV_8U);
  for (int v = 0; v < mask.rows; ++v) {
    uchar* row = mask.ptr<uchar>(v);
    for (int u = 0; u < mask.cols; ++u) row[u] = (o + u * du + v * dv).squaredNorm() <= 1.0 ? 255 : 0;
  }
  if (cv::countNonZero(mask) < 30) return {};
  return reconstruction::outer_contour(mask);
}

SimInputs write_sim_inputs(const SimWorld& w, const SimInputOptions& o, const std::string& dir_s) {
  const fs::path dir(dir_s);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw FileError(dir_s, "cannot create the inputs folder: " + ec.message());
  SimInputs r;
  SessionInputFiles& f = r.files;
  f.base_dir = fs::absolute(dir).string();
  f.calibration = (fs::absolute(dir) / "calibration.yaml").string();
  io::write_stereo_calibration(f.calibration, w.calibration());
  // The hand-eye calibration, with an error of the set size (a real calibration is not exact).
  std::mt19937_64 rng(o.seed * 7919 + 17);
  std::normal_distribution<double> nd(0.0, 1.0);
  const Eigen::Vector3d he_t = Eigen::Vector3d(nd(rng), nd(rng), nd(rng)).normalized() * o.hand_eye_error_mm;
  const Eigen::Vector3d he_r = Eigen::Vector3d(nd(rng), nd(rng), nd(rng)).normalized() * o.hand_eye_error_deg * M_PI / 180;
  io::HandEyeCalibration he;
  he.base_from_cam = w.base_from_cam() * geometry::make_isometry(he_r, he_t);
  he.ee_from_marker = w.ee_from_marker();
  he.source = "mcscan simulator (error " + std::to_string(o.hand_eye_error_mm) + " mm, " + std::to_string(o.hand_eye_error_deg) + " deg)";
  f.hand_eye = (fs::absolute(dir) / "hand_eye.yaml").string();
  io::write_hand_eye(f.hand_eye, he);
  f.probe = (fs::absolute(dir) / "probe.yaml").string();
  ultrasound::write_probe(f.probe, w.probe());
  if (!o.marker_file.empty()) {
    f.marker = (fs::absolute(dir) / "marker.yaml").string();
    fs::copy_file(o.marker_file, f.marker, fs::copy_options::overwrite_existing, ec);
    if (ec) throw FileError(f.marker, "cannot copy the marker pattern " + o.marker_file + ": " + ec.message());
  }
  // The target and its "CT": the tumour mesh in its own frame, registered to the camera.
  r.tumour = target_tumour(w.scene(), w.calibration());
  const sim::Tumour& t = w.scene().tumours().at(r.tumour);
  f.target.roi = target_roi(w.scene(), t, w.calibration(), o.roi_margin_px);
  f.ct_mesh = (fs::absolute(dir) / "ct_tumour.stl").string();
  reconstruction::write_mesh(f.ct_mesh, ellipsoid_mesh(t.radii_mm));
  // Registered at the first exhale (as a CT at end-exhale is), the reference the session's
  // reconstruction returns to whenever it started.
  const std::vector<double> exhales = w.scene().exhale_frames(0.0, 1e4);
  const double t_exhale = exhales.empty() ? 0.0 : exhales.front();
  const Eigen::Isometry3d cam_from_ct = w.scene().cam_from_surface(t_exhale) * t.surface_from_tumour;
  f.cam_from_ct = (fs::absolute(dir) / "cam_from_ct.txt").string();
  {
    std::ostringstream s;
    s.precision(12);
    s << "# cam_from_ct: the CT tumour mesh's registration to the camera frame (4x4 row-major, mm)\n";
    for (int i = 0; i < 4; ++i) s << cam_from_ct.matrix()(i, 0) << ' ' << cam_from_ct.matrix()(i, 1) << ' ' << cam_from_ct.matrix()(i, 2) << ' ' << cam_from_ct.matrix()(i, 3) << '\n';
    io::write_text_atomic(f.cam_from_ct, s.str());
  }
  f.tumour_seed_cam = cam_from_ct.translation();
  f.tumour_echo = t.echogenicity > 1 ? "bright" : "dark";  // hyper- or hypoechoic, as pre-operative imaging tells
  write_session_inputs_yaml((dir / "session_inputs.yaml").string(), f);
  return r;
}

}  // namespace mcscan::live
