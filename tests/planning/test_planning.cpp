#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>

#include "mcscan/core/error.h"
#include "mcscan/planning/zigzag.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::planning;

namespace {
// A pinhole view (f = 800 px, 720x576) of a sphere of radius 50 mm centred 140 mm in front of the
// camera: a dome whose exact normals are known.
constexpr double kF = 800, kCx = 360, kCy = 288, kR = 50;
const Eigen::Vector3d kCentre(0, 0, 140);

cv::Mat sphere_points() {
  cv::Mat pts(576, 720, CV_64FC3, cv::Scalar::all(std::nan("")));
  for (int v = 0; v < pts.rows; ++v)
    for (int u = 0; u < pts.cols; ++u) {
      const Eigen::Vector3d d = Eigen::Vector3d((u - kCx) / kF, (v - kCy) / kF, 1).normalized();
      const double b = d.dot(kCentre), c = kCentre.squaredNorm() - kR * kR, disc = b * b - c;
      if (disc < 0) continue;
      const Eigen::Vector3d p = (b - std::sqrt(disc)) * d;
      pts.at<cv::Vec3d>(v, u) = cv::Vec3d(p.x(), p.y(), p.z());
    }
  return pts;
}
}  // namespace

TEST(ZigZag, LinesAreHalfTheTransducerWidthApartAndNormalsMatchTheSurface) {
  const cv::Mat pts = sphere_points();
  PlanOptions opt;
  opt.transducer_width_mm = 10.0;
  opt.step_mm = 1.0;
  opt.press_mm = 0.0;
  const auto region = rect_region(cv::Rect(260, 200, 200, 180));
  const ScanPlan plan = plan_zigzag(pts, region, {260, 200}, Eigen::Isometry3d::Identity(), opt);
  ASSERT_TRUE(plan.ok) << plan.message;
  EXPECT_DOUBLE_EQ(plan.line_spacing_mm, 5.0);
  ASSERT_GE(plan.lines, 3);
  // Starts at the side nearest the start point (top-left): the left end of the top line, which
  // lies at most half a spacing (~35 px here) inside the region.
  EXPECT_NEAR(plan.waypoints.front().pixel.x, 260, 2);
  EXPECT_GE(plan.waypoints.front().pixel.y, 200);
  EXPECT_LT(plan.waypoints.front().pixel.y, 240);
  // Centred: the first and last lines are equally far inside the top and bottom edges (mm).
  const cv::Vec3d top = pts.at<cv::Vec3d>(200, 360), bottom = pts.at<cv::Vec3d>(379, 360);
  const cv::Vec3d first_line = pts.at<cv::Vec3d>(static_cast<int>(plan.waypoints.front().pixel.y), 360);
  const cv::Vec3d last_line = pts.at<cv::Vec3d>(static_cast<int>(plan.waypoints.back().pixel.y), 360);
  EXPECT_NEAR(cv::norm(first_line - top), cv::norm(last_line - bottom), 0.6);
  // Consecutive lines: the metric distance between the starts of line k and k+1's ends.
  std::vector<Eigen::Vector3d> line_mid(static_cast<std::size_t>(plan.lines));
  std::vector<double> line_y(static_cast<std::size_t>(plan.lines));
  for (const auto& w : plan.waypoints) line_y[static_cast<std::size_t>(w.line)] = w.pixel.y;
  for (int k = 0; k + 1 < plan.lines; ++k) {
    Eigen::Vector3d a, b;
    const cv::Vec3d pa = pts.at<cv::Vec3d>(static_cast<int>(line_y[k]), 360);
    const cv::Vec3d pb = pts.at<cv::Vec3d>(static_cast<int>(line_y[k + 1]), 360);
    // Arc length on the sphere between the two rows' centre points ~ spacing (within a pixel's worth).
    const double chord = cv::norm(pa - pb);
    EXPECT_NEAR(chord, 5.0, 0.35) << "lines " << k << "," << k + 1;
  }
  // Along a line the waypoints are about step_mm apart; the direction alternates.
  int reversals = 0;
  for (std::size_t i = 1; i < plan.waypoints.size(); ++i) {
    const auto& a = plan.waypoints[i - 1];
    const auto& b = plan.waypoints[i];
    if (a.line == b.line) {
      EXPECT_LE((b.p_in_cam - a.p_in_cam).norm(), 1.3);
    }
    if (i >= 2 && a.line == b.line && plan.waypoints[i - 2].line == a.line) {
      const double d0 = a.pixel.x - plan.waypoints[i - 2].pixel.x, d1 = b.pixel.x - a.pixel.x;
      EXPECT_GT(d0 * d1, 0);
    }
    if (a.line != b.line) ++reversals;
  }
  EXPECT_EQ(reversals, plan.lines - 1);
  // Normals: exact sphere normal within 2 degrees; transducer beam into the tissue; footprint
  // axis the same on every waypoint up to the surface curvature.
  const Eigen::Vector3d x0 = plan.waypoints.front().cam_from_transducer_goal.linear().col(0);
  for (const auto& w : plan.waypoints) {
    const Eigen::Vector3d n_true = (w.p_in_cam - kCentre).normalized();
    EXPECT_GT(w.normal_in_cam.dot(n_true), std::cos(2.0 * M_PI / 180)) << w.pixel;
    const Eigen::Matrix3d r = w.cam_from_transducer_goal.linear();
    EXPECT_NEAR((r.transpose() * r - Eigen::Matrix3d::Identity()).norm(), 0, 1e-9);
    EXPECT_NEAR(r.col(2).dot(-w.normal_in_cam), 1.0, 1e-9);
    EXPECT_GT(r.col(0).dot(x0), 0.8);
    EXPECT_GT(r.col(0).y(), 0.5);  // across the lines (image y)
  }
}

TEST(ZigZag, MarkerGoalComposesTheTransducerOffset) {
  const cv::Mat pts = sphere_points();
  const Eigen::Isometry3d transducer_from_marker = geometry::make_isometry({0.1, 0, 0.2}, {0, 0, -30});
  PlanOptions opt;
  opt.transducer_width_mm = 24;
  const ScanPlan plan = plan_zigzag(pts, rect_region(cv::Rect(300, 250, 100, 80)), {400, 330}, transducer_from_marker, opt);
  ASSERT_TRUE(plan.ok) << plan.message;
  // The region (about 9 mm high) is shorter than one spacing (12 mm): a single line through its
  // middle, starting at the right end (nearest the start point).
  EXPECT_EQ(plan.lines, 1);
  EXPECT_NEAR(plan.waypoints.front().pixel.x, 399, 2);
  EXPECT_NEAR(plan.waypoints.front().pixel.y, 290, 4);
  for (const auto& w : plan.waypoints)
    EXPECT_THAT(w.cam_from_marker_goal, test::IsNearPose(Eigen::Isometry3d(w.cam_from_transducer_goal * transducer_from_marker), 1e-12, 1e-9));
  // Press: the face sits press_mm below the surface along the beam.
  const auto& w = plan.waypoints.front();
  EXPECT_NEAR((w.cam_from_transducer_goal.translation() - w.p_in_cam).dot(-w.normal_in_cam), opt.press_mm, 1e-9);
}

TEST(ZigZag, ExpectedFailuresAndBadInput) {
  const cv::Mat pts = sphere_points();
  PlanOptions opt;
  // The image corner sees no sphere: no depth there.
  const ScanPlan none = plan_zigzag(pts, rect_region(cv::Rect(0, 0, 60, 60)), {0, 0}, Eigen::Isometry3d::Identity(), opt);
  EXPECT_FALSE(none.ok);
  EXPECT_THAT(none.message, ::testing::HasSubstr("depth"));
  EXPECT_THROW(plan_zigzag(pts, rect_region(cv::Rect(700, 500, 100, 100)), {0, 0}, Eigen::Isometry3d::Identity(), opt), InvalidArgument);
  EXPECT_THROW(plan_zigzag(pts, {{1, 1}, {2, 2}}, {0, 0}, Eigen::Isometry3d::Identity(), opt), InvalidArgument);
  opt.transducer_width_mm = -1;
  EXPECT_THROW(opt.validate(), InvalidArgument);
}

TEST(ZigZag, LinesAlongImageYSwapTheRoles) {
  const cv::Mat pts = sphere_points();
  PlanOptions opt;
  opt.transducer_width_mm = 10.0;
  opt.lines_along = PlanOptions::LineAxis::ImageY;
  const ScanPlan plan = plan_zigzag(pts, rect_region(cv::Rect(260, 200, 200, 180)), {260, 200}, Eigen::Isometry3d::Identity(), opt);
  ASSERT_TRUE(plan.ok) << plan.message;
  ASSERT_GE(plan.lines, 3);
  // Within a line x is constant and y changes; the footprint axis follows image x.
  for (std::size_t i = 1; i < plan.waypoints.size(); ++i)
    if (plan.waypoints[i].line == plan.waypoints[i - 1].line) {
      EXPECT_EQ(plan.waypoints[i].pixel.x, plan.waypoints[i - 1].pixel.x);
    }
  EXPECT_NEAR(plan.waypoints.front().pixel.y, 200, 2);
  for (const auto& w : plan.waypoints) EXPECT_GT(w.cam_from_transducer_goal.linear().col(0).x(), 0.5);
}

TEST(ZigZag, LinesRunTowardTheImageCentre) {
  const cv::Size image(720, 576);
  // Off-centre mostly in x: lines along y (the probe stays at the region's x, nearer the centre).
  EXPECT_EQ(lines_toward_centre(cv::Rect(500, 250, 100, 80), image), PlanOptions::LineAxis::ImageY);
  // Off-centre mostly in y: lines along x.
  EXPECT_EQ(lines_toward_centre(cv::Rect(330, 20, 60, 80), image), PlanOptions::LineAxis::ImageX);
}

TEST(ZigZag, ElevationTiltLimitKeepsImagePlanesParallelOnACurvedSurface) {
  // On the sphere every normal passes through its centre: normal-following image planes (spanned by
  // the array axis x_D and the beam z_D) all contain the centre, so a target there is never swept.
  const cv::Mat pts = sphere_points();
  PlanOptions opt;
  opt.transducer_width_mm = 40;  // spacing 20 mm: one line through the region
  opt.press_mm = 0.0;
  const auto region = rect_region(cv::Rect(250, 270, 220, 40));
  auto plane_offsets = [&](double limit_deg) {
    opt.max_elevation_tilt_deg = limit_deg;
    const ScanPlan plan = plan_zigzag(pts, region, {250, 270}, Eigen::Isometry3d::Identity(), opt);
    EXPECT_TRUE(plan.ok) << plan.message;
    EXPECT_EQ(plan.lines, 1);
    std::vector<double> off;  // signed distance of the sphere centre from each image plane (mm)
    for (const auto& w : plan.waypoints) {
      const Eigen::Matrix3d r = w.cam_from_transducer_goal.linear();
      off.push_back(r.col(1).dot(kCentre - w.cam_from_transducer_goal.translation()));
      EXPECT_NEAR((r.transpose() * r - Eigen::Matrix3d::Identity()).norm(), 0, 1e-9);
      // The lateral tilt follows the surface: the beam has no component along the array axis
      // beyond the normal's own.
      EXPECT_NEAR(r.col(2).dot(r.col(0)), 0, 1e-9);
      EXPECT_NEAR(r.col(0).dot(w.normal_in_cam), 0, 0.02) << w.pixel;
    }
    return std::make_pair(plan, off);
  };
  const auto [follow, follow_off] = plane_offsets(90.0);
  const auto [parallel, parallel_off] = plane_offsets(0.0);
  ASSERT_GE(follow_off.size(), 10u);
  const auto spread = [](const std::vector<double>& v) { return *std::max_element(v.begin(), v.end()) - *std::min_element(v.begin(), v.end()); };
  EXPECT_LT(spread(follow_off), 1.5);  // the fan pivots about the centre (normals within 2 deg)
  // Parallel planes: the centre is swept across nearly the whole path (chord of the line).
  const double chord = (parallel.waypoints.back().p_in_cam - parallel.waypoints.front().p_in_cam).norm();
  EXPECT_GT(spread(parallel_off), 0.9 * chord);
  // All parallel planes share one beam direction (zero tilt from the line's mean normal).
  const Eigen::Vector3d z0 = parallel.waypoints.front().cam_from_transducer_goal.linear().col(2);
  for (const auto& w : parallel.waypoints) EXPECT_GT(w.cam_from_transducer_goal.linear().col(2).dot(z0), std::cos(0.5 * M_PI / 180));
  opt.max_elevation_tilt_deg = 91;
  EXPECT_THROW(opt.validate(), InvalidArgument);
}

TEST(ZigZag, FlipLateralTurnsTheProbeAboutItsBeam) {
  const cv::Mat pts = sphere_points();
  PlanOptions opt;
  opt.transducer_width_mm = 24;
  const auto region = rect_region(cv::Rect(300, 250, 100, 80));
  const Eigen::Isometry3d transducer_from_marker = geometry::make_translation({8, 0, -30});  // marker off-centre along x_D
  const ScanPlan a = plan_zigzag(pts, region, {400, 330}, transducer_from_marker, opt);
  opt.flip_lateral = true;
  const ScanPlan b = plan_zigzag(pts, region, {400, 330}, transducer_from_marker, opt);
  ASSERT_TRUE(a.ok && b.ok);
  ASSERT_EQ(a.waypoints.size(), b.waypoints.size());
  for (std::size_t i = 0; i < a.waypoints.size(); ++i) {
    const Eigen::Matrix3d ra = a.waypoints[i].cam_from_transducer_goal.linear(), rb = b.waypoints[i].cam_from_transducer_goal.linear();
    EXPECT_NEAR(ra.col(2).dot(rb.col(2)), 1.0, 1e-9);   // same beam
    EXPECT_NEAR(ra.col(0).dot(rb.col(0)), -1.0, 1e-9);  // array axis reversed
    // The marker sits on the other side of the transducer: 16 mm apart.
    EXPECT_NEAR((a.waypoints[i].cam_from_marker_goal.translation() - b.waypoints[i].cam_from_marker_goal.translation()).norm(), 16.0, 1e-6);
  }
}

TEST(ZigZag, StereoPointsOffTheSurfaceAreDroppedAndTheArrayStaysAcrossTheLines) {
  // A specular highlight matched between the two views: a 60 px patch 8 mm too deep, in the
  // middle of the region (where the footprint axis is measured). Lines along image y, as on a
  // region taller than wide.
  cv::Mat pts = sphere_points();
  const cv::Rect region(300, 180, 120, 220);
  for (int v = 260; v < 320; ++v)
    for (int u = 330; u < 390; ++u) pts.at<cv::Vec3d>(v, u) *= (cv::norm(pts.at<cv::Vec3d>(v, u)) + 8.0) / cv::norm(pts.at<cv::Vec3d>(v, u));
  PlanOptions opt;
  opt.transducer_width_mm = 38.0;
  opt.lines_along = PlanOptions::LineAxis::ImageY;
  const ScanPlan plan = plan_zigzag(pts, rect_region(region), {300, 180}, Eigen::Isometry3d::Identity(), opt);
  ASSERT_TRUE(plan.ok) << plan.message;
  EXPECT_NE(plan.message.find("off the surface dropped"), std::string::npos) << plan.message;
  for (const auto& w : plan.waypoints) {
    EXPECT_NEAR((w.p_in_cam - kCentre).norm(), kR, 0.3) << "waypoint at " << w.pixel;  // on the sphere
    EXPECT_GT(std::abs(w.cam_from_transducer_goal.linear().col(0).x()), 0.8) << w.pixel;  // array across the lines
  }
  opt.depth_outlier_mm = -1;
  EXPECT_THROW(opt.validate(), InvalidArgument);
}
