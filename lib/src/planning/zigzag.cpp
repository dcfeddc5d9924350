// §2.2 zig-zag planning. PCL stays in the planning module (this file and surface.cpp).
#include <fmt/format.h>
#include "mcscan/planning/zigzag.h"

#include <pcl/features/normal_3d.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

namespace mcscan::planning {

void PlanOptions::validate() const {
  auto pos = [](double v) { return std::isfinite(v) && v > 0; };
  if (!pos(transducer_width_mm)) throw InvalidArgument("transducer_width_mm", "must be > 0");
  if (!(std::isfinite(line_spacing_mm) && line_spacing_mm >= 0))
    throw InvalidArgument("line_spacing_mm", "must be >= 0 (0 = half the transducer width)");
  if (!pos(step_mm)) throw InvalidArgument("step_mm", "must be > 0");
  if (!pos(normal_radius_mm)) throw InvalidArgument("normal_radius_mm", "must be > 0");
  if (!(std::isfinite(press_mm) && press_mm >= 0 && press_mm < 10)) throw InvalidArgument("press_mm", "must be in [0, 10) mm");
  if (!(std::isfinite(margin_mm) && margin_mm >= 0)) throw InvalidArgument("margin_mm", "must be >= 0");
  if (!(std::isfinite(max_elevation_tilt_deg) && max_elevation_tilt_deg >= 0 && max_elevation_tilt_deg <= 90))
    throw InvalidArgument("max_elevation_tilt_deg", "must be in [0, 90] deg");
}

double path_length_mm(const std::vector<Waypoint>& waypoints) {
  double len = 0.0;
  for (std::size_t i = 1; i < waypoints.size(); ++i) len += (waypoints[i].p_in_cam - waypoints[i - 1].p_in_cam).norm();
  return len;
}

PlanOptions::LineAxis lines_toward_centre(const cv::Rect& region, const cv::Size& image) {
  const double dx = region.x + region.width / 2.0 - image.width / 2.0;
  const double dy = region.y + region.height / 2.0 - image.height / 2.0;
  return std::abs(dx) > std::abs(dy) ? PlanOptions::LineAxis::ImageY : PlanOptions::LineAxis::ImageX;
}

std::vector<cv::Point> rect_region(const cv::Rect& r) {
  return {{r.x, r.y}, {r.x + r.width - 1, r.y}, {r.x + r.width - 1, r.y + r.height - 1}, {r.x, r.y + r.height - 1}};
}

namespace {

bool valid(const cv::Vec3d& p) { return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]); }

/// 3D point at a pixel; where stereo left a hole, the median of valid neighbours within 2 px.
bool lift(const cv::Mat& pts, int x, int y, Eigen::Vector3d& out) {
  const cv::Vec3d p = pts.at<cv::Vec3d>(y, x);
  if (valid(p)) {
    out = {p[0], p[1], p[2]};
    return true;
  }
  std::vector<double> xs, ys, zs;
  for (int dy = -2; dy <= 2; ++dy)
    for (int dx = -2; dx <= 2; ++dx) {
      const int u = x + dx, v = y + dy;
      if (u < 0 || v < 0 || u >= pts.cols || v >= pts.rows) continue;
      const cv::Vec3d q = pts.at<cv::Vec3d>(v, u);
      if (!valid(q)) continue;
      xs.push_back(q[0]);
      ys.push_back(q[1]);
      zs.push_back(q[2]);
    }
  if (xs.size() < 3) return false;
  auto med = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  out = {med(xs), med(ys), med(zs)};
  return true;
}

/// Pixel spans [x0, x1] of the mask on row y (the widest one).
bool row_span(const cv::Mat& mask, int y, int& x0, int& x1) {
  int best = -1;
  int start = -1;
  const uchar* m = mask.ptr<uchar>(y);
  for (int x = 0; x <= mask.cols; ++x) {
    const bool in = x < mask.cols && m[x];
    if (in && start < 0) start = x;
    if (!in && start >= 0) {
      if (x - start > best) {
        best = x - start;
        x0 = start;
        x1 = x - 1;
      }
      start = -1;
    }
  }
  return best > 0;
}

}  // namespace

ScanPlan plan_zigzag(const PointImage& points_in_cam, const std::vector<cv::Point>& region,
                     const cv::Point2d& start, const Eigen::Isometry3d& transducer_from_marker,
                     const PlanOptions& options) {
  options.validate();
  if (options.lines_along == PlanOptions::LineAxis::ImageY) {
    // Lines along y: plan on the transposed image and swap the pixel coordinates back.
    if (points_in_cam.empty()) throw InvalidArgument("points_in_cam", "expected a 3-channel point image");
    PlanOptions o = options;
    o.lines_along = PlanOptions::LineAxis::ImageX;
    std::vector<cv::Point> tr;
    for (const auto& p : region) tr.emplace_back(p.y, p.x);
    ScanPlan plan = plan_zigzag(points_in_cam.t(), tr, cv::Point2d(start.y, start.x), transducer_from_marker, o);
    plan.region = region;
    plan.start = start;
    for (auto& w : plan.waypoints) std::swap(w.pixel.x, w.pixel.y);
    return plan;
  }
  if (points_in_cam.empty() || points_in_cam.channels() != 3)
    throw InvalidArgument("points_in_cam", "expected a 3-channel point image");
  if (region.size() < 3) throw InvalidArgument("region", "needs at least 3 points");
  cv::Mat pts;
  points_in_cam.convertTo(pts, CV_64FC3);

  ScanPlan plan;
  plan.region = region;
  plan.start = start;
  plan.line_spacing_mm = options.line_spacing_mm > 0 ? options.line_spacing_mm : options.transducer_width_mm / 2;

  const cv::Rect image_rect(0, 0, pts.cols, pts.rows);
  for (const auto& p : region)
    if (!image_rect.contains(p))
      throw InvalidArgument("region", "point (" + std::to_string(p.x) + "," + std::to_string(p.y) +
                                          ") is outside the " + std::to_string(pts.cols) + "x" +
                                          std::to_string(pts.rows) + " image");
  cv::Mat mask = cv::Mat::zeros(pts.size(), CV_8U);
  cv::fillPoly(mask, std::vector<std::vector<cv::Point>>{region}, cv::Scalar(255));

  // Local scale (mm per pixel) and depth coverage of the region.
  std::vector<double> mm_per_px;
  std::size_t with_depth = 0;
  for (int y = 0; y < pts.rows; y += 2)
    for (int x = 0; x < pts.cols; x += 2) {
      if (!mask.at<uchar>(y, x)) continue;
      const cv::Vec3d p = pts.at<cv::Vec3d>(y, x);
      if (!valid(p)) continue;
      ++with_depth;
      if (x + 2 < pts.cols && valid(pts.at<cv::Vec3d>(y, x + 2)))
        mm_per_px.push_back(cv::norm(pts.at<cv::Vec3d>(y, x + 2) - p) / 2.0);
    }
  const double samples = cv::countNonZero(mask) / 4.0;
  if (with_depth < 0.25 * samples || mm_per_px.size() < 20) {
    plan.message = "the region has stereo depth at only " + std::to_string(with_depth) + " of ~" +
                   std::to_string(static_cast<int>(samples)) + " samples";
    return plan;
  }
  std::nth_element(mm_per_px.begin(), mm_per_px.begin() + static_cast<long>(mm_per_px.size() / 2), mm_per_px.end());
  const double scale = mm_per_px[mm_per_px.size() / 2];

  // Surface samples for the normals: the region grown by the normal radius, so that waypoints on
  // the region's border get a two-sided neighbourhood.
  cv::Mat grown;
  const int grow_px = std::max(1, static_cast<int>(std::lround(options.normal_radius_mm / scale)) + 1);
  cv::dilate(mask, grown, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * grow_px + 1, 2 * grow_px + 1)));
  pcl::PointCloud<pcl::PointXYZ>::Ptr surface(new pcl::PointCloud<pcl::PointXYZ>);
  const int stride = std::max(1, static_cast<int>(0.5 / scale));  // about one sample per 0.5 mm
  for (int y = 0; y < pts.rows; y += stride)
    for (int x = 0; x < pts.cols; x += stride) {
      if (!grown.at<uchar>(y, x)) continue;
      const cv::Vec3d p = pts.at<cv::Vec3d>(y, x);
      if (valid(p))
        surface->push_back(pcl::PointXYZ(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2])));
    }
  if (options.margin_mm > 0) {
    const int r = std::max(1, static_cast<int>(std::lround(options.margin_mm / scale)));
    cv::erode(mask, mask, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)));
  }
  const cv::Rect box = cv::boundingRect(mask);
  if (box.area() == 0) {
    plan.message = "the region is empty after the margin";
    return plan;
  }

  // Start corner: the path begins at the bounding-box corner nearest to the start point.
  const bool from_top = std::abs(start.y - box.y) <= std::abs(start.y - (box.y + box.height - 1));
  bool left_to_right = std::abs(start.x - box.x) <= std::abs(start.x - (box.x + box.width - 1));

  // Rows of the zig-zag, spaced by the line spacing measured on the surface along image y and
  // centred on the region: n lines cover a region of metric height H with the first and last
  // line (H - (n-1) spacing) / 2 inside its edges (one line through the middle of a short region).
  std::vector<int> candidate_rows;
  std::vector<double> arc;  // metric distance from the first row, along the rows' midpoints
  const int y_begin = from_top ? box.y : box.y + box.height - 1;
  const int dir = from_top ? 1 : -1;
  Eigen::Vector3d prev_mid = Eigen::Vector3d::Zero();
  for (int y = y_begin; y >= box.y && y < box.y + box.height; y += dir) {
    int x0 = 0, x1 = 0;
    if (!row_span(mask, y, x0, x1)) continue;
    Eigen::Vector3d mid;
    if (!lift(pts, (x0 + x1) / 2, y, mid)) continue;
    arc.push_back(arc.empty() ? 0.0 : arc.back() + (mid - prev_mid).norm());
    candidate_rows.push_back(y);
    prev_mid = mid;
  }
  std::vector<int> rows;
  if (!arc.empty()) {
    const double height = arc.back();
    const int n = 1 + static_cast<int>(std::floor(height / plan.line_spacing_mm));
    const double first = 0.5 * (height - (n - 1) * plan.line_spacing_mm);
    for (int k = 0; k < n; ++k) {
      const double target = first + k * plan.line_spacing_mm;
      const auto it = std::lower_bound(arc.begin(), arc.end(), target);
      std::size_t i = static_cast<std::size_t>(it - arc.begin());
      if (i == arc.size()) i = arc.size() - 1;
      if (i > 0 && target - arc[i - 1] < arc[i] - target) --i;
      if (rows.empty() || rows.back() != candidate_rows[i]) rows.push_back(candidate_rows[i]);
    }
  }
  if (rows.empty()) {
    plan.message = "no row of the region has stereo depth";
    return plan;
  }

  // Waypoints along each row, every step_mm on the surface, alternating direction.
  pcl::PointCloud<pcl::PointXYZ>::Ptr path(new pcl::PointCloud<pcl::PointXYZ>);
  for (std::size_t li = 0; li < rows.size(); ++li) {
    const int y = rows[li];
    int x0 = 0, x1 = 0;
    row_span(mask, y, x0, x1);
    const int step = left_to_right ? 1 : -1;
    Eigen::Vector3d prev = Eigen::Vector3d::Zero();
    bool have = false;
    double along = 0.0;
    for (int x = left_to_right ? x0 : x1; x >= x0 && x <= x1; x += step) {
      Eigen::Vector3d p;
      if (!lift(pts, x, y, p)) continue;
      const bool last_px = (left_to_right ? x == x1 : x == x0);
      if (have) along += (p - prev).norm();
      if (!have || along >= options.step_mm || last_px) {
        Waypoint w;
        w.pixel = {static_cast<double>(x), static_cast<double>(y)};
        w.p_in_cam = p;
        w.line = static_cast<int>(li);
        plan.waypoints.push_back(w);
        path->push_back(pcl::PointXYZ(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z())));
        along = 0.0;
      }
      prev = p;
      have = true;
    }
    left_to_right = !left_to_right;
  }
  if (plan.waypoints.size() < 2) {
    plan.message = "the region is too small for a scan path";
    return plan;
  }

  // Normals from neighbouring surface points (PCL), oriented toward the camera (out of the tissue).
  pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setInputCloud(path);
  ne.setSearchSurface(surface);
  pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
  ne.setSearchMethod(tree);
  ne.setRadiusSearch(options.normal_radius_mm);
  ne.setViewPoint(0.f, 0.f, 0.f);
  pcl::PointCloud<pcl::Normal> normals;
  ne.compute(normals);

  // The footprint lies across the scan lines: x_D follows image y (line to line; image x when
  // planning on the transposed image), constant along the whole path so the probe never spins.
  const cv::Point c(box.x + box.width / 2, box.y + box.height / 2);
  Eigen::Vector3d a, b, across = Eigen::Vector3d::UnitY();
  const int dy = std::max(2, box.height / 4);
  if (lift(pts, c.x, std::max(0, c.y - dy), a) && lift(pts, c.x, std::min(pts.rows - 1, c.y + dy), b) && (b - a).norm() > 1e-6)
    across = (b - a).normalized();
  if (options.flip_lateral) across = -across;

  // Unit normals toward the camera (out of the tissue); zero where too few neighbours.
  std::vector<Eigen::Vector3d> nvs(plan.waypoints.size(), Eigen::Vector3d::Zero());
  std::vector<Eigen::Vector3d> line_mean(rows.size(), Eigen::Vector3d::Zero());
  for (std::size_t i = 0; i < plan.waypoints.size(); ++i) {
    const pcl::Normal& n = normals[i];
    Eigen::Vector3d nv(n.normal_x, n.normal_y, n.normal_z);
    if (!nv.allFinite() || nv.norm() < 0.5) continue;
    nv.normalize();
    if (nv.dot(-plan.waypoints[i].p_in_cam) < 0) nv = -nv;
    nvs[i] = nv;
    line_mean[static_cast<std::size_t>(plan.waypoints[i].line)] += nv;
  }
  const double max_tilt = options.max_elevation_tilt_deg * M_PI / 180.0;

  std::vector<Waypoint> kept;
  for (std::size_t i = 0; i < plan.waypoints.size(); ++i) {
    Waypoint w = plan.waypoints[i];
    const Eigen::Vector3d nv = nvs[i];
    if (nv.squaredNorm() < 0.25) continue;  // too few neighbours
    w.normal_in_cam = nv;
    Eigen::Vector3d beam_normal = nv;  // the transducer's axis (out of the tissue)
    const Eigen::Vector3d& mean = line_mean[static_cast<std::size_t>(w.line)];
    if (max_tilt < M_PI / 2 && mean.norm() > 1e-6) {
      // Elevation tilt: the angle of the normal about the lateral axis `a`, measured from the
      // line's mean normal `m` toward the elevation direction `e`; clamp it, keep the lateral part.
      const Eigen::Vector3d m = mean.normalized();
      Eigen::Vector3d a = across - across.dot(m) * m;
      if (a.norm() > 1e-6) {
        a.normalize();
        const Eigen::Vector3d e = m.cross(a);
        const double tilt = std::atan2(nv.dot(e), nv.dot(m));
        const double excess = tilt - std::clamp(tilt, -max_tilt, max_tilt);
        beam_normal = Eigen::AngleAxisd(excess, a) * nv;  // rotating about a by +angle moves e toward m
      }
    }
    const Eigen::Vector3d z = -beam_normal;
    Eigen::Vector3d x = across - across.dot(z) * z;
    if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitX() - z.x() * z;
    x.normalize();
    const Eigen::Vector3d y = z.cross(x);
    w.cam_from_transducer_goal.setIdentity();
    w.cam_from_transducer_goal.linear() << x, y, z;
    w.cam_from_transducer_goal.translation() = w.p_in_cam + options.press_mm * z;
    w.cam_from_marker_goal = w.cam_from_transducer_goal * transducer_from_marker;
    kept.push_back(w);
  }
  plan.waypoints = std::move(kept);
  if (plan.waypoints.size() < 2) {
    plan.message = "surface normals could not be estimated (too few neighbours within " +
                   std::to_string(options.normal_radius_mm) + " mm)";
    return plan;
  }
  plan.lines = static_cast<int>(rows.size());
  plan.path_length_mm = path_length_mm(plan.waypoints);
  plan.ok = true;
  plan.message = std::to_string(plan.lines) + " lines, " + std::to_string(plan.waypoints.size()) + " waypoints";
  return plan;
}

cv::Mat draw_plan(const cv::Mat& image, const ScanPlan& plan, const std::vector<std::vector<cv::Point>>& footprints) {
  cv::Mat img;
  if (image.channels() == 1)
    cv::cvtColor(image, img, cv::COLOR_GRAY2BGR);
  else
    img = image.clone();
  const cv::Scalar region_c(0, 255, 255), path_c(0, 230, 0), start_c(0, 0, 255), tumour_c(255, 0, 255), white(255, 255, 255);
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  cv::polylines(img, std::vector<std::vector<cv::Point>>{plan.region}, true, region_c, 1, cv::LINE_AA);
  for (const auto& f : footprints) {
    // Dashed outline: every other segment of the polygon, densified.
    for (std::size_t k = 0; k < f.size(); ++k) {
      const cv::Point2d a = f[k], b = f[(k + 1) % f.size()];
      const double len = cv::norm(b - a);
      for (double s = 0; s < len; s += 8)
        cv::line(img, a + (b - a) * (s / len), a + (b - a) * (std::min(s + 4, len) / len), tumour_c, 2, cv::LINE_AA);
    }
  }
  const auto& w = plan.waypoints;
  for (std::size_t i = 1; i < w.size(); ++i) cv::line(img, w[i - 1].pixel, w[i].pixel, path_c, 2, cv::LINE_AA);
  // An arrow in the middle of each line (scan direction) and the line's number at its start.
  for (std::size_t a = 0; a < w.size();) {
    std::size_t b = a;
    while (b + 1 < w.size() && w[b + 1].line == w[a].line) ++b;
    if (b > a) {
      const std::size_t m = (a + b) / 2;
      const cv::Point2d d = w[std::min(m + 1, b)].pixel - w[m].pixel;
      const double n = cv::norm(d);
      if (n > 0) cv::arrowedLine(img, w[m].pixel - d * (6 / n), w[m].pixel + d * (10 / n), path_c, 2, cv::LINE_AA, 0, 0.6);
    }
    // Outlined so that it reads on any tissue, left of the line's first waypoint (clear of the start mark).
    const cv::Point at = cv::Point(w[a].pixel + cv::Point2d(-24, 5));
    cv::putText(img, std::to_string(w[a].line + 1), at, font, 0.5, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
    cv::putText(img, std::to_string(w[a].line + 1), at, font, 0.5, path_c, 1, cv::LINE_AA);
    a = b + 1;
  }
  if (!w.empty()) cv::circle(img, w.front().pixel, 6, start_c, 2, cv::LINE_AA);
  // Legend and summary on a strip under the image.
  constexpr int kStrip = 48;
  cv::Mat out(img.rows + kStrip, img.cols, CV_8UC3, cv::Scalar(40, 40, 40));
  img.copyTo(out(cv::Rect(0, 0, img.cols, img.rows)));
  int x = 8;
  const int y = img.rows + 18;
  auto entry = [&](const std::string& label, const cv::Scalar& c, int kind) {
    if (kind == 0) cv::line(out, {x, y - 4}, {x + 22, y - 4}, c, 2, cv::LINE_AA);
    if (kind == 1) cv::circle(out, {x + 11, y - 4}, 5, c, 2, cv::LINE_AA);
    if (kind == 2) cv::arrowedLine(out, {x, y - 4}, {x + 22, y - 4}, c, 2, cv::LINE_AA, 0, 0.4);
    if (kind == 3)
      for (int s = 0; s < 22; s += 8) cv::line(out, {x + s, y - 4}, {x + s + 4, y - 4}, c, 2, cv::LINE_AA);
    cv::putText(out, label, {x + 28, y}, font, 0.42, white, 1, cv::LINE_AA);
    int base = 0;
    x += 28 + cv::getTextSize(label, font, 0.42, 1, &base).width + 18;
  };
  entry("target region", region_c, 0);
  entry("scan path (numbered lines)", path_c, 0);
  entry("direction", path_c, 2);
  entry("start", start_c, 1);
  if (!footprints.empty()) entry("tumour footprint", tumour_c, 3);
  const std::string lines = plan.lines == 1 ? std::string("1 line")
                                             : fmt::format("{} lines, spacing {:.1f} mm", plan.lines, plan.line_spacing_mm);
  const std::string summary = plan.ok ? fmt::format("{}, path {:.1f} mm, {} waypoints", lines, plan.path_length_mm, w.size())
                                      : "no plan: " + plan.message;
  cv::putText(out, summary, {8, img.rows + 40}, font, 0.42, white, 1, cv::LINE_AA);
  return out;
}

}  // namespace mcscan::planning
