// The tissue region for the online phase update (§2.1): textured, clear of the probe along the
// whole path (its silhouette grown by the breathing excursion), free of specular highlights, and
// checked to move with the tissue; and its tracker (RegionTracker).
#include <spdlog/spdlog.h>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>  // constants only: the functions through lk_flow.h

#include "mcscan/core/error.h"
#include "mcscan/live/phases.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/motion/online_update.h"
#include "mcscan/planning/lift.h"
#include "mcscan/stereo/lk_flow.h"

namespace mcscan::live {

namespace {

/// The probe body's silhouette (convex hull of its projected box) at every waypoint, grown by the
/// breathing excursion plus 2 mm.
cv::Mat probe_footprint(const io::StereoCalibration& calib, cv::Size size, const planning::ScanPlan& plan, double b_mm) {
  cv::Mat covered = cv::Mat::zeros(size, CV_8U);
  const double f = calib.M1.at<double>(0, 0);
  int grow = 0;
  for (const auto& w : plan.waypoints) {
    std::vector<cv::Point3d> body;
    for (const double x : {-21.0, 21.0})
      for (const double y : {-7.0, 7.0})
        for (const double z : {0.0, -13.0}) {
          const Eigen::Vector3d p = w.cam_from_transducer_goal * Eigen::Vector3d(x, y, z);
          body.emplace_back(p.x(), p.y(), p.z());
        }
    std::vector<cv::Point2d> px;
    cv::projectPoints(body, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
    std::vector<cv::Point> pts, hull;
    for (const auto& q : px) pts.emplace_back(cvRound(q.x), cvRound(q.y));
    cv::convexHull(pts, hull);
    cv::fillConvexPoly(covered, hull, cv::Scalar(255));
    grow = std::max(grow, static_cast<int>(f * (b_mm + 2.0) / w.p_in_cam.z()));
  }
  cv::dilate(covered, covered, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * grow + 1, 2 * grow + 1)));
  return covered;
}

/// Trackable tissue: no saturated pixel (a specular highlight, which slides over the tissue as it
/// moves) in the reference or in the learning frame farthest from it; its features, tracked from
/// the reference to that frame, come back to where they started (forward-backward, 80 % of
/// them) and move at least a third of the expected image motion.
bool trackable_tissue(const cv::Mat& ref_grey, const cv::Mat& peak_grey, const cv::Rect& c, double expected_px) {
  if (peak_grey.empty()) return false;
  constexpr int kSaturated = 250;
  if (cv::countNonZero(ref_grey(c) >= kSaturated) > 0 || cv::countNonZero(peak_grey(c) >= kSaturated) > 0) return false;
  std::vector<cv::Point2f> a, b, back;
  cv::Mat mask = cv::Mat::zeros(ref_grey.size(), CV_8U);
  mask(c).setTo(255);
  cv::goodFeaturesToTrack(ref_grey, a, 30, 0.01, 6, mask);
  if (a.size() < 8) return false;
  std::vector<uchar> st, st_back;
  std::vector<float> err;
  stereo::lk_flow(ref_grey, peak_grey, a, b, st, err, cv::Size(21, 21), 3);
  stereo::lk_flow(peak_grey, ref_grey, b, back, st_back, err, cv::Size(21, 21), 3);
  std::vector<double> d;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (st[i] && st_back[i] && cv::norm(back[i] - a[i]) < 0.5) d.push_back(cv::norm(b[i] - a[i]));
  if (d.size() < 8 || d.size() < 0.8 * a.size()) return false;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
  return d[d.size() / 2] > expected_px / 3.0;
}

}  // namespace

UpdateRegion choose_update_region(SessionContext& ctx, const LearnResult& learned, const planning::ScanPlan& plan) {
  const io::StereoCalibration& calib = ctx.inputs.calibration;
  const cv::Mat& ref_left = learned.ref_left;
  UpdateRegion r;
  const cv::Mat ref_grey = grey_of(ref_left);
  const cv::Mat peak_grey = learned.peak_left.empty() ? cv::Mat() : grey_of(learned.peak_left);
  // Stereo depth of the reference frame (one band SGBM over the image, reused for every candidate).
  const cv::Mat pts = planning::points_in_cam(calib, ref_left, learned.ref_right, cv::Rect(0, 8, ref_left.cols, ref_left.rows - 16));
  if (ctx.config.update_roi) {
    r.rect = *ctx.config.update_roi & cv::Rect(0, 0, ref_left.cols, ref_left.rows);
  } else {
    // Candidates on a coarse grid; keep the most textured one that the probe never covers.
    const cv::Mat covered = probe_footprint(calib, ref_left.size(), plan, learned.fit.fit.model.b_mm);
    const double f = calib.M1.at<double>(0, 0);
    double best = -1;
    const cv::Size cs(64, 64);
    for (int y = 8; y + cs.height < ref_left.rows - 8; y += 16)
      for (int x = 8; x + cs.width < ref_left.cols - 8; x += 16) {
        const cv::Rect c(cv::Point(x, y), cs);
        if (cv::countNonZero(covered(c)) > 0) continue;
        int valid = 0, samples = 0;
        for (int v = c.y; v < c.y + c.height; v += 8)
          for (int u = c.x; u < c.x + c.width; u += 8, ++samples) valid += std::isfinite(pts.at<cv::Vec3d>(v, u)[2]);
        if (valid < 0.7 * samples) continue;
        const double score = motion::texture_score(ref_left(c));
        if (score <= best) continue;
        const cv::Vec3d p = pts.at<cv::Vec3d>(c.y + c.height / 2, c.x + c.width / 2);
        const double z = std::isfinite(p[2]) ? p[2] : plan.waypoints.front().p_in_cam.z();
        if (trackable_tissue(ref_grey, peak_grey, c, f * learned.peak_mm / z)) {
          best = score;
          r.rect = c;
        }
      }
  }
  if (r.rect.area() <= 0) {
    r.message = "no textured tissue region clear of the probe";
    return r;
  }
  std::vector<cv::Point2f> corners;
  cv::Mat mask = cv::Mat::zeros(ref_grey.size(), CV_8U);
  mask(r.rect).setTo(255);
  cv::goodFeaturesToTrack(ref_grey, corners, 60, 0.01, 8, mask);
  // Each corner's 3D point on its own (sub-pixel) ray, at the stereo depth of its pixel: the
  // reference reprojects exactly onto the reference image.
  std::vector<cv::Point2f> rays;
  if (!corners.empty())
    cv::undistortPoints(corners, rays, calib.M1, calib.D1, cv::noArray(), cv::noArray(),
                        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 1e-10));
  for (std::size_t i = 0; i < corners.size(); ++i) {
    const cv::Vec3d p = pts.at<cv::Vec3d>(cvRound(corners[i].y), cvRound(corners[i].x));
    if (!std::isfinite(p[2])) continue;
    r.ref_px.push_back(corners[i]);
    r.ref_cam.emplace_back(static_cast<float>(rays[i].x * p[2]), static_cast<float>(rays[i].y * p[2]), static_cast<float>(p[2]));
  }
  if (!r.ok()) r.message = "too few trackable points in the region";
  return r;
}

namespace {
/// Mean and standard deviation of the unsaturated pixels of a grey image in a rectangle.
cv::Scalar mean_sd(const cv::Mat& grey, const cv::Rect& box, int saturated_level, double* sd) {
  const cv::Mat roi = grey(box);
  cv::Mat mask = roi < saturated_level;
  cv::Scalar m, s;
  cv::meanStdDev(roi, m, s, mask);
  *sd = s[0];
  return m;
}
cv::Rect bounding_box(const std::vector<cv::Point2f>& px, int grow, cv::Size size) {
  cv::Rect b = cv::boundingRect(px);
  b.x -= grow, b.y -= grow, b.width += 2 * grow, b.height += 2 * grow;
  return b & cv::Rect(cv::Point(0, 0), size);
}
}  // namespace

RegionTracker::RegionTracker(const UpdateRegion& region, const cv::Mat& ref_grey, const io::StereoCalibration& calibration,
                             const Eigen::Vector3d& direction_cam, const Options& options)
    : region_(region), ref_grey_(ref_grey), K_(calibration.M1.clone()), D_(calibration.D1.clone()), direction_(direction_cam.normalized()),
      o_(options) {
  if (!region.ok()) throw InvalidArgument("region", "needs at least 8 tracked points");
  ref_box_ = bounding_box(region.ref_px, 12, ref_grey.size());
}

RegionTracker::Tracked RegionTracker::track(const cv::Mat& grey, double z_guess_mm) const {
  Tracked out;
  const std::size_t n = region_.ref_px.size();
  // Where the points are if the region moved z_guess along the direction.
  std::vector<cv::Point3f> moved;
  for (const auto& p : region_.ref_cam)
    moved.emplace_back(p.x + static_cast<float>(z_guess_mm * direction_.x()), p.y + static_cast<float>(z_guess_mm * direction_.y()),
                       p.z + static_cast<float>(z_guess_mm * direction_.z()));
  std::vector<cv::Point2f> guess;
  cv::projectPoints(moved, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K_, D_, guess);
  // The frame's brightness matched to the reference's over the region (gain and offset).
  const cv::Rect box = bounding_box(guess, 12, grey.size());
  cv::Mat cur = grey;
  double sd_r = 0, sd_c = 0;
  const cv::Scalar m_r = mean_sd(ref_grey_, ref_box_, o_.saturated_level, &sd_r);
  if (box.area() > 0) {
    const cv::Scalar m_c = mean_sd(grey, box, o_.saturated_level, &sd_c);
    if (sd_c > 1 && sd_r > 1) {
      const double g = sd_r / sd_c;
      grey.convertTo(cur, CV_8U, g, m_r[0] - g * m_c[0]);
    }
  }
  // Highlights: saturated pixels of the frame, grown by the LK window's half.
  constexpr int kWin = 21;
  cv::Mat sat = grey >= o_.saturated_level;
  if (cv::countNonZero(sat) > 0) cv::dilate(sat, sat, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(kWin, kWin)));
  std::vector<uchar> st, st_back;
  std::vector<float> err, err_back;
  std::vector<cv::Point2f> now = guess, back = region_.ref_px;
  const cv::TermCriteria tc(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 20, 0.01);
  stereo::lk_flow(ref_grey_, cur, region_.ref_px, now, st, err, cv::Size(kWin, kWin), 3, tc, cv::OPTFLOW_USE_INITIAL_FLOW);
  stereo::lk_flow(cur, ref_grey_, now, back, st_back, err_back, cv::Size(kWin, kWin), 3, tc, cv::OPTFLOW_USE_INITIAL_FLOW);
  std::vector<float> ok_err;
  for (std::size_t i = 0; i < n; ++i)
    if (st[i]) ok_err.push_back(err[i]);
  float med = 0;
  if (!ok_err.empty()) {
    std::nth_element(ok_err.begin(), ok_err.begin() + static_cast<std::ptrdiff_t>(ok_err.size() / 2), ok_err.end());
    med = ok_err[ok_err.size() / 2];
  }
  const cv::Rect image(cv::Point(0, 0), grey.size());
  for (std::size_t i = 0; i < n; ++i) {
    if (!st[i] || !st_back[i] || !image.contains(cv::Point(cvRound(now[i].x), cvRound(now[i].y)))) {
      ++out.lost;
      continue;
    }
    if (sat.at<uchar>(cvRound(now[i].y), cvRound(now[i].x))) {
      ++out.dropped_saturated;
      continue;
    }
    if (cv::norm(back[i] - region_.ref_px[i]) > o_.forward_backward_px) {
      ++out.dropped_forward_backward;
      continue;
    }
    if (med > 0 && err[i] > o_.error_factor * med) {
      ++out.dropped_error;
      continue;
    }
    out.image_px.push_back(now[i]);
    out.reference_cam.push_back(region_.ref_cam[i]);
  }
  // What LK read of the frame: around the starts and the ends, as far as the coarsest level's
  // window (10 px + interpolation and derivatives there, x 8) and the pyramid's filters reach;
  // the brightness box and the highlight mask lie inside.
  constexpr int kLkReachPx = 8 * (kWin / 2 + 3) + 32;
  std::vector<cv::Point2f> seen = guess;
  for (const auto& p : now)
    if (std::isfinite(p.x) && std::isfinite(p.y) && std::abs(p.x) < 1e6f && std::abs(p.y) < 1e6f) seen.push_back(p);
  cv::Rect read = cv::boundingRect(seen);
  read = cv::Rect(read.x - kLkReachPx, read.y - kLkReachPx, read.width + 2 * kLkReachPx, read.height + 2 * kLkReachPx);
  out.read = read & image;
  return out;
}

}  // namespace mcscan::live
