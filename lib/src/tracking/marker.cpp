#include "mcscan/tracking/marker.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <array>
#include <functional>
#include <cmath>
#include <filesystem>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

namespace mcscan::tracking {

namespace {

bool finite_positive(double v) { return std::isfinite(v) && v > 0.0; }

cv::Mat to_grey(const cv::Mat& image) {
  if (image.empty()) throw InvalidArgument("image", "is empty");
  if (image.depth() != CV_8U) throw InvalidArgument("image", "must be 8-bit (got depth " + std::to_string(image.depth()) + ")");
  if (image.channels() == 1) return image;
  cv::Mat grey;
  if (image.channels() == 3) cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  else if (image.channels() == 4) cv::cvtColor(image, grey, cv::COLOR_BGRA2GRAY);
  else throw InvalidArgument("image", "must have 1, 3 or 4 channels");
  return grey;
}

int grid_flags(const MarkerPattern& p) {
  return p.kind == GridKind::Symmetric ? cv::CALIB_CB_SYMMETRIC_GRID : cv::CALIB_CB_ASYMMETRIC_GRID;
}

// One dot candidate: a dark (or light) connected region of one threshold level.
struct Blob {
  cv::Point2f centre;
  float area = 0.0f;
  float ring = 0.0f;  // grey level just outside the blob (a dot's plate/paper is bright)
};

// Candidate dots of `grey` at one threshold `level`: the outer contours of the dark (light)
// regions, filtered like cv::SimpleBlobDetector (area, circularity, convexity, inertia), with the
// contour's centroid. One level instead of SimpleBlobDetector's sweep with centres averaged over
// levels: that averaging merged an oblique dot with its neighbour (phantom1 profile 3 axis y).
void blobs_at_level(const cv::Mat& grey, double level, const TrackerOptions& o, double min_area, double max_area,
                    std::vector<Blob>& out) {
  out.clear();
  cv::Mat bin;
  cv::threshold(grey, bin, level, 255, o.dark_dots ? cv::THRESH_BINARY_INV : cv::THRESH_BINARY);
  std::vector<std::vector<cv::Point>> contours;
  std::vector<cv::Vec4i> hierarchy;
  cv::findContours(bin, contours, hierarchy, cv::RETR_CCOMP, cv::CHAIN_APPROX_NONE);
  std::vector<cv::Point> hull;
  for (std::size_t i = 0; i < contours.size(); ++i) {
    if (hierarchy[i][3] >= 0) continue;  // a hole
    const auto& c = contours[i];
    if (c.size() < 5) continue;
    const cv::Moments m = cv::moments(c);
    const double area = m.m00;
    if (area < min_area || area > max_area) continue;
    const double perimeter = cv::arcLength(c, true);
    if (4.0 * M_PI * area / (perimeter * perimeter) < o.min_circularity) continue;
    const double den = std::sqrt((m.mu20 - m.mu02) * (m.mu20 - m.mu02) + 4.0 * m.mu11 * m.mu11);
    const double ratio = m.mu20 + m.mu02 + den > 1e-9 ? (m.mu20 + m.mu02 - den) / (m.mu20 + m.mu02 + den) : 1.0;
    if (ratio < o.min_inertia_ratio) continue;
    cv::convexHull(c, hull);
    const double hull_area = cv::contourArea(hull);
    if (hull_area <= 0.0 || area / hull_area < o.min_convexity) continue;
    Blob b;
    b.centre = cv::Point2f(static_cast<float>(m.m10 / m.m00), static_cast<float>(m.m01 / m.m00));
    b.area = static_cast<float>(area);
    // The ring: 12 samples on the blob's moment ellipse scaled by 1.7 (outside the dot, inside
    // the plate for dots not at its edge).
    const double l1 = 0.5 * (m.mu20 + m.mu02 + den) / m.m00, l2 = std::max(0.0, 0.5 * (m.mu20 + m.mu02 - den) / m.m00);
    const double th = 0.5 * std::atan2(2.0 * m.mu11, m.mu20 - m.mu02);
    const double a = 1.7 * 2.0 * std::sqrt(l1) + 1.0, bb = std::max(1.7 * 2.0 * std::sqrt(l2), 2.0 * std::sqrt(l2) + 2.0) + 1.0;
    std::array<int, 12> v{};
    for (int k = 0; k < 12; ++k) {
      const double t = 2.0 * M_PI * k / 12.0;
      const double x = b.centre.x + a * std::cos(t) * std::cos(th) - bb * std::sin(t) * std::sin(th);
      const double y = b.centre.y + a * std::cos(t) * std::sin(th) + bb * std::sin(t) * std::cos(th);
      const int xi = std::clamp(static_cast<int>(std::lround(x)), 0, grey.cols - 1);
      const int yi = std::clamp(static_cast<int>(std::lround(y)), 0, grey.rows - 1);
      v[static_cast<std::size_t>(k)] = grey.at<unsigned char>(yi, xi);
    }
    std::nth_element(v.begin(), v.begin() + 6, v.end());
    b.ring = static_cast<float>(o.dark_dots ? v[6] : 255 - v[6]);
    out.push_back(b);
  }
}

bool grid_from(const std::vector<cv::Point2f>& candidates, const MarkerPattern& p, std::vector<cv::Point2f>& out) {
  if (static_cast<int>(candidates.size()) < p.dot_count()) return false;
  const cv::Ptr<cv::FeatureDetector> none;  // the points are the input
  bool ok = cv::findCirclesGrid(candidates, p.pattern_size(), out, grid_flags(p), none);
  // The default grid finder misses some rotated, foreshortened asymmetric grids that the
  // clustering one finds (seen on the simulated probe marker): try it second.
  if (!ok) ok = cv::findCirclesGrid(candidates, p.pattern_size(), out, grid_flags(p) | cv::CALIB_CB_CLUSTERING, none);
  return ok && static_cast<int>(out.size()) == p.dot_count();
}

// The grid among one level's candidates: all of them, or (among many, or when that fails) only
// those whose surround is bright like the marker's plate (tissue speckles sit on darker tissue).
bool grid_from_blobs(const std::vector<Blob>& blobs, const MarkerPattern& p, std::vector<cv::Point2f>& out) {
  const std::size_t n = static_cast<std::size_t>(p.dot_count());
  if (blobs.size() < n) return false;
  std::vector<cv::Point2f> all;
  all.reserve(blobs.size());
  for (const auto& b : blobs) all.push_back(b.centre);
  std::vector<cv::Point2f> bright;
  if (blobs.size() > n) {
    std::vector<float> rings;
    for (const auto& b : blobs) rings.push_back(b.ring);
    // The n-th brightest surround: the plate's level when all dots are among the candidates.
    std::nth_element(rings.begin(), rings.begin() + static_cast<long>(n - 1), rings.end(), std::greater<>());
    const float cut = 0.8f * rings[n - 1];
    for (const auto& b : blobs)
      if (b.ring >= cut) bright.push_back(b.centre);
  }
  const bool gated = bright.size() >= n && bright.size() < all.size();
  // The grid finders are slow and fragile among many candidates: at most 4 per dot are tried.
  const std::size_t most = 4 * n;
  if (gated && bright.size() <= most && grid_from(bright, p, out)) return true;
  return all.size() <= most && grid_from(all, p, out);
}

// The grid in `grey` (a whole image or a region): threshold levels from the middle of the
// options' range outwards, stopping at the first level where the grid is found.
bool find_grid(const cv::Mat& grey, const TrackerOptions& o, double min_area, double max_area,
               std::vector<cv::Point2f>& out) {
  std::vector<double> levels;
  for (double t = o.threshold_min; t < o.threshold_max; t += o.threshold_step) levels.push_back(t);
  if (levels.empty()) levels.push_back(o.threshold_min);
  const double mid = 0.5 * (levels.front() + levels.back());
  std::stable_sort(levels.begin(), levels.end(), [&](double a, double b) { return std::abs(a - mid) < std::abs(b - mid); });
  std::vector<Blob> blobs;
  for (const double level : levels) {
    blobs_at_level(grey, level, o, min_area, max_area, blobs);
    if (grid_from_blobs(blobs, o.pattern, out)) return true;
  }
  return false;
}

// One dot's sub-pixel centre in window `w` (dark dots; `e` the estimate, window pixels): the dark
// component at the window's mid grey level that holds the estimate, or the one with the dark pixel
// nearest to it within `search_px`; its centre is the darkness-weighted centroid over the
// component grown by one pixel (anti-aliased edges count by their grey level). False when there
// is no such component or it touches the window (cut by the border, merged with its surround).
bool refine_one(const cv::Mat& w, bool dark, cv::Point2f e, double search_px, cv::Point2f& centre, cv::Mat& seen,
                std::vector<cv::Point>& stack) {
  double lo = 0, hi = 0;
  cv::minMaxLoc(w, &lo, &hi);
  if (!dark) std::swap(lo, hi), lo = 255 - lo, hi = 255 - hi;
  if (hi - lo < 20.0) return false;  // no contrast: no dot
  const int level = static_cast<int>(0.5 * (lo + hi));
  auto v = [&](int x, int y) { const int g = w.at<unsigned char>(y, x); return dark ? g : 255 - g; };
  // Seed: the dark pixel nearest the estimate.
  cv::Point seed(-1, -1);
  double best = search_px * search_px + 1e-9;
  const int x0 = std::max(0, static_cast<int>(std::floor(e.x - search_px))), x1 = std::min(w.cols - 1, static_cast<int>(std::ceil(e.x + search_px)));
  const int y0 = std::max(0, static_cast<int>(std::floor(e.y - search_px))), y1 = std::min(w.rows - 1, static_cast<int>(std::ceil(e.y + search_px)));
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      const double d = (x - e.x) * (x - e.x) + (y - e.y) * (y - e.y);
      if (d < best && v(x, y) < level) best = d, seed = {x, y};
    }
  if (seed.x < 0) return false;
  seen.create(w.rows, w.cols, CV_8U);
  seen.setTo(0);
  stack.clear();
  stack.push_back(seed);
  seen.at<unsigned char>(seed) = 1;
  const double span = hi - lo;
  double sw = 0, sx = 0, sy = 0;
  auto add = [&](int x, int y) {
    const double wt = std::clamp((hi - v(x, y)) / span, 0.0, 1.0);
    sw += wt, sx += wt * x, sy += wt * y;
  };
  std::size_t head = 0;
  while (head < stack.size()) {  // 8-connected flood fill of the dark component
    const cv::Point p = stack[head++];
    if (p.x == 0 || p.y == 0 || p.x == w.cols - 1 || p.y == w.rows - 1) return false;
    add(p.x, p.y);
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int x = p.x + dx, y = p.y + dy;
        unsigned char& s = seen.at<unsigned char>(y, x);
        if (s) continue;
        if (v(x, y) < level) {
          s = 1;
          stack.push_back({x, y});
        } else {
          s = 2;  // the grown ring: edge pixels count by their darkness
          add(x, y);
        }
      }
  }
  if (stack.size() < 3 || sw <= 0) return false;
  centre = cv::Point2f(static_cast<float>(sx / sw), static_cast<float>(sy / sw));
  return true;
}

// Sub-pixel dot centres in `grey` from estimates `pts` (both in `grey`'s pixels; `r_px` the dot
// radius, `max_shift_px` how far a dot may have moved), each in its own window. Used after every
// search and for frame-to-frame tracking, so that both give the same centres. False when a dot is
// not found whole.
bool refine_centres(const cv::Mat& grey, bool dark, double r_px, double max_shift_px, std::vector<cv::Point2f>& pts) {
  const double h = std::max(1.5 * r_px, 3.0) + max_shift_px;
  const double search = std::max(1.0, std::min(max_shift_px + 0.35 * r_px, 0.9 * r_px + 1.0));
  cv::Mat seen;
  std::vector<cv::Point> stack;
  for (auto& p : pts) {
    const cv::Rect win = cv::Rect(cv::Point(static_cast<int>(std::floor(p.x - h)), static_cast<int>(std::floor(p.y - h))),
                                  cv::Point(static_cast<int>(std::ceil(p.x + h)) + 1, static_cast<int>(std::ceil(p.y + h)) + 1)) &
                         cv::Rect(0, 0, grey.cols, grey.rows);
    if (win.width < 5 || win.height < 5) return false;
    const cv::Point2f off(static_cast<float>(win.x), static_cast<float>(win.y));
    cv::Point2f c;
    if (!refine_one(grey(win), dark, p - off, search, c, seen, stack)) return false;
    p = c + off;
  }
  return true;
}

// The printed dot radius in the image, from the largest image distance of the first row's and
// column's neighbours (foreshortening shrinks, never grows, a distance). `pts` in grid order.
double dot_radius_px_of(const std::vector<cv::Point2f>& pts, const MarkerPattern& p) {
  const auto obj = p.object_points();
  double px_per_mm = 0.0;
  const cv::Point3f a = obj[0];
  auto use = [&](std::size_t k) {
    const double mm = std::hypot(obj[k].x - a.x, obj[k].y - a.y);
    px_per_mm = std::max(px_per_mm, cv::norm(pts[k] - pts[0]) / mm);
  };
  for (int j = 1; j < p.cols; ++j) use(static_cast<std::size_t>(j));
  for (int i = 1; i < p.rows; ++i) use(static_cast<std::size_t>(i * p.cols));
  return 0.5 * p.dot_diameter_mm * px_per_mm;
}

// The grid in a whole grey image: blobs on a half-size copy first (a quarter of the pixels; dots
// of a few pixels' radius are still blobs there), then at full size; centres refined at full size.
bool search_grid(const cv::Mat& grey, const TrackerOptions& o, std::vector<cv::Point2f>& pts) {
  if (std::min(grey.cols, grey.rows) >= 240) {
    cv::Mat half;
    cv::resize(grey, half, cv::Size(grey.cols / 2, grey.rows / 2), 0, 0, cv::INTER_AREA);
    if (find_grid(half, o, std::max(4.0, 0.25 * o.min_dot_area_px), 0.25 * o.max_dot_area_px, pts)) {
      for (auto& p : pts) p = 2.0f * p + cv::Point2f(0.5f, 0.5f);
      if (refine_centres(grey, o.dark_dots, dot_radius_px_of(pts, o.pattern), 2.0, pts)) return true;
    }
  }
  return find_grid(grey, o, o.min_dot_area_px, o.max_dot_area_px, pts) &&
         refine_centres(grey, o.dark_dots, dot_radius_px_of(pts, o.pattern), 0.0, pts);
}

// Signed area orientation of the grid in the image: > 0 when marker x (along a row) and the row
// direction (increasing i) form a clockwise-on-screen pair, i.e. the printed side faces the camera
// with our marker frame (y = -i).
double handedness(const std::vector<cv::Point2f>& pts, int cols) {
  const cv::Point2f a = pts[1] - pts[0];
  const cv::Point2f b = pts[cols] - pts[0];
  return a.x * b.y - a.y * b.x;
}

// The re-orderings under which a symmetric grid maps onto itself (old index for each new index).
std::vector<std::vector<int>> symmetric_orderings(int rows, int cols) {
  std::vector<std::vector<int>> out;
  auto make = [&](auto f) {
    std::vector<int> perm(static_cast<size_t>(rows * cols));
    for (int i = 0; i < rows; ++i)
      for (int j = 0; j < cols; ++j) {
        const auto [oi, oj] = f(i, j);
        perm[static_cast<size_t>(i * cols + j)] = oi * cols + oj;
      }
    out.push_back(std::move(perm));
  };
  using P = std::pair<int, int>;
  make([&](int i, int j) { return P{i, j}; });
  make([&](int i, int j) { return P{rows - 1 - i, cols - 1 - j}; });
  make([&](int i, int j) { return P{rows - 1 - i, j}; });
  make([&](int i, int j) { return P{i, cols - 1 - j}; });
  if (rows == cols) {
    const int n = rows;
    make([&](int i, int j) { return P{j, n - 1 - i}; });
    make([&](int i, int j) { return P{n - 1 - j, i}; });
    make([&](int i, int j) { return P{j, i}; });
    make([&](int i, int j) { return P{n - 1 - j, n - 1 - i}; });
  }
  return out;
}

// Chooses the ordering of a symmetric grid: right-handed (printed side towards the camera) and,
// when there is a previous detection, the one closest to it; otherwise dot 0 nearest the top-left.
std::vector<cv::Point2f> canonical_order(const std::vector<cv::Point2f>& pts, const MarkerPattern& p,
                                         const std::vector<cv::Point2f>& previous) {
  if (p.kind != GridKind::Symmetric) return pts;
  std::vector<cv::Point2f> best = pts, cand(pts.size());
  double best_cost = std::numeric_limits<double>::infinity();
  for (const auto& perm : symmetric_orderings(p.rows, p.cols)) {
    for (size_t k = 0; k < perm.size(); ++k) cand[k] = pts[static_cast<size_t>(perm[k])];
    if (handedness(cand, p.cols) <= 0) continue;
    double cost = 0.0;
    if (previous.size() == cand.size()) {
      for (size_t k = 0; k < cand.size(); ++k) {
        const cv::Point2f d = cand[k] - previous[k];
        cost += d.dot(d);
      }
    } else {
      cost = cand[0].x + cand[0].y;
    }
    if (cost < best_cost) {
      best_cost = cost;
      best = cand;
    }
  }
  return best;
}

geometry::Isometry3d pose_from_rt(const cv::Mat& rvec, const cv::Mat& tvec) {
  cv::Mat r;
  cv::Rodrigues(rvec, r);
  Eigen::Matrix3d re;
  cv::cv2eigen(r, re);
  geometry::Isometry3d t = geometry::Isometry3d::Identity();
  t.linear() = re;
  t.translation() = Eigen::Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
  return t;
}

void rt_from_pose(const geometry::Isometry3d& t, cv::Mat& rvec, cv::Mat& tvec) {
  cv::Mat r;
  const Eigen::Matrix3d re = t.linear();
  cv::eigen2cv(re, r);
  cv::Rodrigues(r, rvec);
  tvec = (cv::Mat_<double>(3, 1) << t.translation().x(), t.translation().y(), t.translation().z());
}

cv::Mat distortion_or_empty(const CameraIntrinsics& in) { return in.D.empty() ? cv::Mat() : in.D; }

}  // namespace

void MarkerPattern::validate() const {
  if (rows < 2 || rows > 64) throw InvalidArgument("rows", "must be in 2..64 (got " + std::to_string(rows) + ")");
  if (cols < 2 || cols > 64) throw InvalidArgument("cols", "must be in 2..64 (got " + std::to_string(cols) + ")");
  if (kind == GridKind::Asymmetric && rows < 3)
    throw InvalidArgument("rows", "an asymmetric grid needs at least 3 rows");
  if (!finite_positive(spacing_mm)) throw InvalidArgument("spacing_mm", "must be finite and > 0");
  if (!finite_positive(dot_diameter_mm)) throw InvalidArgument("dot_diameter_mm", "must be finite and > 0");
  // Neighbouring dots must not touch: symmetric pitch is spacing, asymmetric nearest neighbours
  // are spacing*sqrt(2) apart (diagonal).
  const double nearest = kind == GridKind::Symmetric ? spacing_mm : spacing_mm * std::sqrt(2.0);
  if (dot_diameter_mm >= nearest)
    throw InvalidArgument("dot_diameter_mm", "dots would touch (diameter " + std::to_string(dot_diameter_mm) +
                                                 " mm >= neighbour distance " + std::to_string(nearest) + " mm)");
}

std::vector<cv::Point3f> MarkerPattern::object_points() const {
  std::vector<cv::Point3f> pts;
  pts.reserve(static_cast<size_t>(dot_count()));
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j) {
      const double x = kind == GridKind::Symmetric ? j * spacing_mm : (2 * j + i % 2) * spacing_mm;
      const double y = -i * spacing_mm;  // y opposite to the row index: z = x × y out of the print
      pts.emplace_back(static_cast<float>(x), static_cast<float>(y), 0.0f);
    }
  return pts;
}

MarkerPattern read_marker_pattern(const std::string& path) try {
  if (!std::filesystem::exists(path)) throw FileError(path, "does not exist");
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("YAML parse error: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(path, "expected a mapping with rows, cols, kind, spacing_mm, dot_diameter_mm");
  MarkerPattern p;
  auto need = [&](const char* key) {
    if (!root[key]) throw FileError(path, std::string("missing key '") + key + "'");
    return root[key];
  };
  try {
    p.rows = need("rows").as<int>();
    p.cols = need("cols").as<int>();
    p.spacing_mm = need("spacing_mm").as<double>();
    p.dot_diameter_mm = need("dot_diameter_mm").as<double>();
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("bad value: ") + e.what());
  }
  const std::string kind = root["kind"] ? root["kind"].as<std::string>() : "symmetric";
  if (kind == "symmetric") p.kind = GridKind::Symmetric;
  else if (kind == "asymmetric") p.kind = GridKind::Asymmetric;
  else throw FileError(path, "kind: must be symmetric or asymmetric (got '" + kind + "')");
  try {
    p.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  }
  return p;
} catch (const YAML::Exception& e) {  // a conversion deep inside (e.g. a list where a number goes)
  throw FileError(path, std::string("YAML: ") + e.what());
}

void CameraIntrinsics::validate() const {
  if (K.rows != 3 || K.cols != 3 || K.type() != CV_64F) throw InvalidArgument("K", "must be a 3x3 CV_64F matrix");
  if (!cv::checkRange(K)) throw InvalidArgument("K", "has non-finite values");
  if (K.at<double>(0, 0) <= 0 || K.at<double>(1, 1) <= 0) throw InvalidArgument("K", "focal lengths must be > 0");
  if (!D.empty()) {
    if (D.type() != CV_64F || (D.rows != 1 && D.cols != 1)) throw InvalidArgument("D", "must be a 1xN CV_64F vector");
    const int n = static_cast<int>(D.total());
    if (n != 4 && n != 5 && n != 8 && n != 12 && n != 14)
      throw InvalidArgument("D", "must have 4, 5, 8, 12 or 14 coefficients (got " + std::to_string(n) + ")");
    if (!cv::checkRange(D)) throw InvalidArgument("D", "has non-finite values");
  }
}

void TrackerOptions::validate() const {
  pattern.validate();
  if (!finite_positive(min_dot_area_px)) throw InvalidArgument("min_dot_area_px", "must be > 0");
  if (!(std::isfinite(max_dot_area_px) && max_dot_area_px > min_dot_area_px))
    throw InvalidArgument("max_dot_area_px", "must be > min_dot_area_px");
  auto unit = [](double v) { return std::isfinite(v) && v > 0.0 && v <= 1.0; };
  if (!unit(min_circularity)) throw InvalidArgument("min_circularity", "must be in (0, 1]");
  if (!unit(min_convexity)) throw InvalidArgument("min_convexity", "must be in (0, 1]");
  if (!unit(min_inertia_ratio)) throw InvalidArgument("min_inertia_ratio", "must be in (0, 1]");
  if (!(threshold_min >= 0 && threshold_min < 255)) throw InvalidArgument("threshold_min", "must be in [0, 255)");
  if (!(threshold_max > threshold_min && threshold_max <= 255))
    throw InvalidArgument("threshold_max", "must be in (threshold_min, 255]");
  if (!finite_positive(threshold_step)) throw InvalidArgument("threshold_step", "must be > 0");
  if (!(std::isfinite(roi_margin) && roi_margin >= 0.0 && roi_margin <= 10.0))
    throw InvalidArgument("roi_margin", "must be in [0, 10]");
  if (roi_min_size_px < 8) throw InvalidArgument("roi_min_size_px", "must be >= 8");
  if (!finite_positive(max_reprojection_rms_px)) throw InvalidArgument("max_reprojection_rms_px", "must be > 0");
}

bool find_dot_grid(const cv::Mat& image, const TrackerOptions& options, std::vector<cv::Point2f>& centres_px) {
  options.validate();
  const cv::Mat grey = to_grey(image);
  if (!search_grid(grey, options, centres_px)) return false;
  centres_px = canonical_order(centres_px, options.pattern, {});
  return true;
}

void reprojection_error(const std::vector<cv::Point3f>& object_points, const std::vector<cv::Point2f>& image_points,
                        const CameraIntrinsics& intr, const geometry::Isometry3d& cam_from_marker, double& rms_px,
                        double& max_px) {
  if (object_points.size() != image_points.size() || object_points.empty())
    throw InvalidArgument("image_points", "must match object_points in size and be non-empty");
  cv::Mat rvec, tvec;
  rt_from_pose(cam_from_marker, rvec, tvec);
  std::vector<cv::Point2f> proj;
  cv::projectPoints(object_points, rvec, tvec, intr.K, distortion_or_empty(intr), proj);
  double sum = 0.0;
  max_px = 0.0;
  for (size_t k = 0; k < proj.size(); ++k) {
    const cv::Point2f d = proj[k] - image_points[k];
    const double e2 = d.dot(d);
    sum += e2;
    max_px = std::max(max_px, std::sqrt(e2));
  }
  rms_px = std::sqrt(sum / static_cast<double>(proj.size()));
}

GridCalibration calibrate_from_dot_grids(const std::vector<cv::Mat>& images, const TrackerOptions& options) {
  options.validate();
  GridCalibration out;
  std::vector<std::vector<cv::Point3f>> obj;
  std::vector<std::vector<cv::Point2f>> img;
  cv::Size size;
  const auto pts3 = options.pattern.object_points();
  for (size_t k = 0; k < images.size(); ++k) {
    if (images[k].empty()) throw InvalidArgument("images", "image " + std::to_string(k) + " is empty");
    if (size.area() == 0) size = images[k].size();
    if (images[k].size() != size) throw InvalidArgument("images", "image " + std::to_string(k) + " has a different size");
    std::vector<cv::Point2f> c;
    if (!find_dot_grid(images[k], options, c)) continue;
    obj.push_back(pts3);
    img.push_back(c);
    out.used.push_back(static_cast<int>(k));
  }
  if (obj.size() < 3)
    throw InvalidArgument("images", "the dot grid was found in " + std::to_string(obj.size()) +
                                        " image(s); calibration needs at least 3");
  cv::Mat K, D;
  std::vector<cv::Mat> rvecs, tvecs;
  // Few views of one plane: estimate k1, k2, p1, p2 only (k3 poorly conditioned).
  out.rms_px = cv::calibrateCamera(obj, img, size, K, D, rvecs, tvecs, cv::CALIB_FIX_K3);
  out.intrinsics.K = K;
  out.intrinsics.D = D.reshape(1, 1);
  for (size_t k = 0; k < rvecs.size(); ++k) out.cam_from_marker.push_back(pose_from_rt(rvecs[k], tvecs[k]));
  return out;
}

MarkerTracker::MarkerTracker(TrackerOptions options, CameraIntrinsics intrinsics)
    : options_(std::move(options)), intrinsics_(std::move(intrinsics)) {
  options_.validate();
  intrinsics_.validate();
  object_points_ = options_.pattern.object_points();
}

void MarkerTracker::reset() {
  previous_.clear();
}

double MarkerTracker::dot_radius_px(const std::vector<cv::Point2f>& pts) const {
  return dot_radius_px_of(pts, options_.pattern);
}

MarkerDetection MarkerTracker::track(const cv::Mat& image) {
  if (image.empty()) throw InvalidArgument("image", "is empty");
  if (image.depth() != CV_8U) throw InvalidArgument("image", "must be 8-bit (got depth " + std::to_string(image.depth()) + ")");
  MarkerDetection det;
  const cv::Rect full(0, 0, image.cols, image.rows);
  std::vector<cv::Point2f> pts;
  std::string why;

  // 1. Frame to frame: each dot refined around its previous centre (a few small windows); the
  //    pose checks below decide, else the searches follow.
  if (options_.use_roi && previous_.size() == object_points_.size()) {
    const double r_px = dot_radius_px(previous_);
    const cv::Rect box = refine_box() & full;
    pts = previous_;
    for (auto& p : pts) p -= cv::Point2f(static_cast<float>(box.x), static_cast<float>(box.y));
    if (box.area() > 0 && refine_centres(to_grey(image(box)), options_.dark_dots, r_px, std::max(2.0, 0.6 * r_px), pts)) {
      for (auto& p : pts) p += cv::Point2f(static_cast<float>(box.x), static_cast<float>(box.y));
      det.search_rect = box;
      det.used_roi = true;
      const std::vector<cv::Point2f> before = previous_;
      if (accept(image, pts, det)) return det;
      previous_ = before;  // rejected here: the searches below start from it
    }
    det = MarkerDetection{};
  }
  // 2. A search in a window around the previous detection.
  bool ok = false;
  if (options_.use_roi && previous_.size() == object_points_.size()) {
    const cv::Rect box = search_box() & full;
    if (box.area() > 0) {
      det.search_rect = box;
      // Blob areas bounded around the previous dots' size: tissue cut by the ROI border must not
      // pass as dots.
      const double r_px = dot_radius_px(previous_);
      const double min_area = std::max(options_.min_dot_area_px, 0.25 * M_PI * r_px * r_px);
      const double max_area = std::min(options_.max_dot_area_px, 4.0 * M_PI * r_px * r_px);
      const cv::Mat grey = to_grey(image(box));  // convert the ROI only
      ok = max_area > min_area && find_grid(grey, options_, min_area, max_area, pts) &&
           refine_centres(grey, options_.dark_dots, dot_radius_px(pts), 0.0, pts);
      if (ok) {
        for (auto& p : pts) p += cv::Point2f(static_cast<float>(box.x), static_cast<float>(box.y));
        det.used_roi = true;
      }
    }
  }
  // 3. The whole image (a downscaled copy first).
  if (!ok) {
    det.search_rect = full;
    det.used_roi = false;
    ok = search_grid(to_grey(image), options_, pts);
  }
  if (!ok) {
    reset();
    det.message = "marker not found (" + std::to_string(options_.pattern.rows) + "x" +
                  std::to_string(options_.pattern.cols) + " dot grid not detected)";
    return det;
  }
  accept(image, pts, det);
  return det;
}

cv::Rect MarkerTracker::refine_box() const {
  const int g = static_cast<int>(std::ceil(3.0 * dot_radius_px(previous_))) + 2;
  const cv::Rect box = cv::boundingRect(previous_);
  return {box.x - g, box.y - g, box.width + 2 * g, box.height + 2 * g};
}

cv::Rect MarkerTracker::search_box() const {
  cv::Rect box = cv::boundingRect(previous_);
  const int gx = static_cast<int>(std::ceil(box.width * options_.roi_margin));
  const int gy = static_cast<int>(std::ceil(box.height * options_.roi_margin));
  box.x -= gx;
  box.y -= gy;
  box.width += 2 * gx;
  box.height += 2 * gy;
  if (box.width < options_.roi_min_size_px) {
    box.x -= (options_.roi_min_size_px - box.width) / 2;
    box.width = options_.roi_min_size_px;
  }
  if (box.height < options_.roi_min_size_px) {
    box.y -= (options_.roi_min_size_px - box.height) / 2;
    box.height = options_.roi_min_size_px;
  }
  return box;
}

cv::Rect MarkerTracker::roi_read_rect() const {
  if (!options_.use_roi || previous_.size() != object_points_.size()) return {};
  return refine_box() | search_box();  // track()'s steps 1 and 2, before clipping to the image
}

bool MarkerTracker::accept(const cv::Mat& image, std::vector<cv::Point2f> pts, MarkerDetection& det) {
  pts = canonical_order(pts, options_.pattern, previous_);
  if (options_.reject_at_border) {
    const double r_px = dot_radius_px(pts);
    for (const auto& p : pts) {
      if (p.x < r_px + 1.0 || p.y < r_px + 1.0 || p.x > image.cols - 2.0 - r_px || p.y > image.rows - 2.0 - r_px) {
        reset();
        det.message = "marker at the image border (a dot is cut; pose would be biased)";
        return false;
      }
    }
  }
  cv::Mat rvec, tvec;
  const bool pnp = cv::solvePnP(object_points_, pts, intrinsics_.K, distortion_or_empty(intrinsics_), rvec, tvec,
                                false, cv::SOLVEPNP_IPPE);
  if (!pnp || !cv::checkRange(rvec) || !cv::checkRange(tvec)) {
    reset();
    det.message = "solvePnP failed";
    return false;
  }
  det.cam_from_marker = pose_from_rt(rvec, tvec);
  reprojection_error(object_points_, pts, intrinsics_, det.cam_from_marker, det.reprojection_rms_px,
                     det.reprojection_max_px);
  det.image_points = pts;
  if (det.reprojection_rms_px > options_.max_reprojection_rms_px) {
    reset();
    det.found = false;
    det.message = "grid found but pose rejected: reprojection RMS " + std::to_string(det.reprojection_rms_px) +
                  " px > " + std::to_string(options_.max_reprojection_rms_px) + " px";
    return false;
  }
  if (det.cam_from_marker.translation().z() <= 0.0) {
    reset();
    det.message = "pose rejected: marker behind the camera";
    return false;
  }
  det.found = true;
  det.message = det.used_roi ? "found (ROI)" : "found (full image)";
  previous_ = pts;
  return true;
}

void draw_marker(cv::Mat& image, const MarkerPattern& pattern, const CameraIntrinsics& intrinsics,
                 const geometry::Isometry3d& cam_from_marker, double plate_border_mm, int dot_grey, int plate_grey) {
  if (image.empty() || image.depth() != CV_8U) throw InvalidArgument("image", "must be a non-empty 8-bit image");
  pattern.validate();
  intrinsics.validate();
  if (!geometry::is_finite(cam_from_marker)) throw InvalidArgument("cam_from_marker", "must be finite");
  cv::Mat rvec, tvec;
  rt_from_pose(cam_from_marker, rvec, tvec);
  const auto centres = pattern.object_points();
  auto project = [&](const std::vector<cv::Point3f>& pts, std::vector<cv::Point>& out) {
    for (const auto& p : pts) {
      const Eigen::Vector3d pc = cam_from_marker * Eigen::Vector3d(p.x, p.y, p.z);
      if (pc.z() <= 1e-3) return false;
    }
    std::vector<cv::Point2f> proj;
    cv::projectPoints(pts, rvec, tvec, intrinsics.K, distortion_or_empty(intrinsics), proj);
    out.clear();
    constexpr int kShift = 4;  // sub-pixel polygon vertices
    for (const auto& q : proj) out.emplace_back(cvRound(q.x * (1 << kShift)), cvRound(q.y * (1 << kShift)));
    return true;
  };
  const cv::Scalar plate = image.channels() == 1 ? cv::Scalar(plate_grey) : cv::Scalar(plate_grey, plate_grey, plate_grey);
  const cv::Scalar dot = image.channels() == 1 ? cv::Scalar(dot_grey) : cv::Scalar(dot_grey, dot_grey, dot_grey);
  float xmin = 1e9f, xmax = -1e9f, ymin = 1e9f, ymax = -1e9f;
  for (const auto& c : centres) {
    xmin = std::min(xmin, c.x), xmax = std::max(xmax, c.x), ymin = std::min(ymin, c.y), ymax = std::max(ymax, c.y);
  }
  const float b = static_cast<float>(plate_border_mm + pattern.dot_diameter_mm / 2.0);
  std::vector<cv::Point3f> corners = {{xmin - b, ymin - b, 0}, {xmax + b, ymin - b, 0}, {xmax + b, ymax + b, 0},
                                      {xmin - b, ymax + b, 0}};
  std::vector<cv::Point> poly;
  if (project(corners, poly)) cv::fillConvexPoly(image, poly, plate, cv::LINE_AA, 4);
  const float r = static_cast<float>(pattern.dot_diameter_mm / 2.0);
  std::vector<cv::Point3f> circle(32);
  for (const auto& c : centres) {
    for (size_t k = 0; k < circle.size(); ++k) {
      const float a = static_cast<float>(2.0 * M_PI * static_cast<double>(k) / static_cast<double>(circle.size()));
      circle[k] = {c.x + r * std::cos(a), c.y + r * std::sin(a), 0.0f};
    }
    if (project(circle, poly)) cv::fillConvexPoly(image, poly, dot, cv::LINE_AA, 4);
  }
}

}  // namespace mcscan::tracking
