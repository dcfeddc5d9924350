#include "mcscan/sim/probe_overlay.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "row_pool.h"

namespace mcscan::sim {
namespace {

cv::Mat ray_table(const cv::Mat& K, const cv::Mat& D, cv::Size size) {
  std::vector<cv::Point2f> px;
  px.reserve(static_cast<std::size_t>(size.area()));
  for (int v = 0; v < size.height; ++v)
    for (int u = 0; u < size.width; ++u) px.emplace_back(static_cast<float>(u), static_cast<float>(v));
  std::vector<cv::Point2f> n;
  cv::undistortPoints(px, n, K, D, cv::noArray(), cv::noArray(),
                      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 20, 1e-9));
  return cv::Mat(n, true).reshape(2, size.height);
}

/// Ray (origin o, direction d, in the box frame) against an axis-aligned box: entry distance and
/// the axis of the entry face, or false.
bool hit_box(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::AlignedBox3d& box, double& t_hit, int& axis) {
  double t0 = 0.0, t1 = 1e9;
  axis = -1;
  for (int a = 0; a < 3; ++a) {
    if (std::abs(d[a]) < 1e-12) {
      if (o[a] < box.min()[a] || o[a] > box.max()[a]) return false;
      continue;
    }
    double ta = (box.min()[a] - o[a]) / d[a], tb = (box.max()[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    if (ta > t0) {
      t0 = ta;
      axis = a;
    }
    t1 = std::min(t1, tb);
    if (t0 > t1) return false;
  }
  t_hit = t0;
  return axis >= 0;
}

// Convex hull (counter-clockwise, Andrew's monotone chain) of a few points.
std::vector<Eigen::Vector2d> convex_hull(std::vector<Eigen::Vector2d> p) {
  std::sort(p.begin(), p.end(), [](const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return a.x() < b.x() || (a.x() == b.x() && a.y() < b.y());
  });
  if (p.size() < 3) return p;
  auto cross = [](const Eigen::Vector2d& o, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return (a.x() - o.x()) * (b.y() - o.y()) - (a.y() - o.y()) * (b.x() - o.x());
  };
  std::vector<Eigen::Vector2d> h(2 * p.size());
  std::size_t k = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (std::size_t i = p.size() - 1, t = k + 1; i > 0; --i) {
    while (k >= t && cross(h[k - 2], h[k - 1], p[i - 1]) <= 0) --k;
    h[k++] = p[i - 1];
  }
  h.resize(k - 1);
  return h;
}

// Whether the rectangle [x0, x1] x [y0, y1] meets the convex polygon (counter-clockwise):
// false only when an axis separates them (the rectangle's two or an edge normal of the polygon).
bool rect_meets_convex(double x0, double x1, double y0, double y1, const std::vector<Eigen::Vector2d>& poly) {
  if (poly.empty()) return false;
  double px0 = poly[0].x(), px1 = px0, py0 = poly[0].y(), py1 = py0;
  for (const auto& q : poly) {
    px0 = std::min(px0, q.x());
    px1 = std::max(px1, q.x());
    py0 = std::min(py0, q.y());
    py1 = std::max(py1, q.y());
  }
  if (px0 > x1 || px1 < x0 || py0 > y1 || py1 < y0) return false;
  if (poly.size() < 3) return true;  // degenerate: the bounding boxes decide
  const Eigen::Vector2d rc[4] = {{x0, y0}, {x1, y0}, {x0, y1}, {x1, y1}};
  for (std::size_t i = 0; i < poly.size(); ++i) {
    const Eigen::Vector2d& a = poly[i];
    const Eigen::Vector2d e = poly[(i + 1) % poly.size()] - a;
    bool all_outside = true;  // every rectangle corner right of the edge (outside the polygon)
    for (const auto& c : rc)
      if (e.x() * (c.y() - a.y()) - e.y() * (c.x() - a.x()) >= 0) {
        all_outside = false;
        break;
      }
    if (all_outside) return false;
  }
  return true;
}

}  // namespace

ProbeOverlay::ProbeOverlay(const io::StereoCalibration& calibration, const tracking::MarkerPattern& pattern,
                           const ultrasound::LinearProbe& probe, const ProbeLook& look)
    : pattern_(pattern), probe_(probe), look_(look) {
  calibration.validate();
  pattern.validate();
  probe.validate();
  if (look.supersample < 1 || look.supersample > 8) throw InvalidArgument("supersample", "must be in 1..8");
  eyes_[0].K = calibration.M1;
  eyes_[0].D = calibration.D1;
  eyes_[1].K = calibration.M2;
  eyes_[1].D = calibration.D2;
  Eigen::Matrix3d r;
  Eigen::Vector3d t;
  for (int i = 0; i < 3; ++i) {
    t[i] = calibration.T.at<double>(i);
    for (int j = 0; j < 3; ++j) r(i, j) = calibration.R.at<double>(i, j);
  }
  eyes_[1].eye_from_cam.linear() = r;
  eyes_[1].eye_from_cam.translation() = t;
  for (auto& e : eyes_) e.rays = ray_table(e.K, e.D, calibration.image_size);

  for (const auto& p : pattern.object_points()) dots_in_marker_.emplace_back(p.x, p.y);
  for (const auto& p : dots_in_marker_) plate_in_marker_.extend(p);
  const double grow = 0.5 * pattern.dot_diameter_mm + look.plate_border_mm;
  plate_in_marker_.min() -= Eigen::Vector2d::Constant(grow);
  plate_in_marker_.max() += Eigen::Vector2d::Constant(grow);
  // A fine grid of cells over the plate, each classified (with a little slack, far above the
  // rounding of the sampled points) as off every dot, inside a dot, or touching the rim of one
  // dot (tested exactly) or of several (all tested): a sample costs a lookup, rarely a test.
  const double dot_r = 0.5 * pattern.dot_diameter_mm;
  const double slack = 1e-6;
  dot_cell_mm_ = std::max(pattern.dot_diameter_mm / 32.0, 1e-3);
  dot_grid_origin_ = plate_in_marker_.min();
  const Eigen::Vector2d plate_size = plate_in_marker_.sizes();
  dot_grid_nx_ = std::max(1, static_cast<int>(std::ceil(plate_size.x() / dot_cell_mm_)));
  dot_grid_ny_ = std::max(1, static_cast<int>(std::ceil(plate_size.y() / dot_cell_mm_)));
  dot_cells_.assign(static_cast<std::size_t>(dot_grid_nx_) * dot_grid_ny_, kCellOff);
  for (int cy = 0; cy < dot_grid_ny_; ++cy)
    for (int cx = 0; cx < dot_grid_nx_; ++cx) {
      const Eigen::Vector2d lo = dot_grid_origin_ + dot_cell_mm_ * Eigen::Vector2d(cx, cy);
      const Eigen::AlignedBox2d cell(lo, lo + Eigen::Vector2d::Constant(dot_cell_mm_));
      std::int16_t& code = dot_cells_[static_cast<std::size_t>(cy) * dot_grid_nx_ + cx];
      int touching = 0;
      for (std::size_t k = 0; k < dots_in_marker_.size(); ++k) {
        const Eigen::Vector2d& c = dots_in_marker_[k];
        if (cell.squaredExteriorDistance(c) > (dot_r + slack) * (dot_r + slack)) continue;  // off this dot
        const Eigen::Vector2d far(std::max(std::abs(cell.min().x() - c.x()), std::abs(cell.max().x() - c.x())),
                                  std::max(std::abs(cell.min().y() - c.y()), std::abs(cell.max().y() - c.y())));
        if (far.norm() < dot_r - slack) {
          code = kCellInside;  // wholly inside dot k
          break;
        }
        code = ++touching == 1 && k < 30000 ? static_cast<std::int16_t>(k) : kCellTestAll;
      }
    }

  // The body: from the face (z_D = 0) up to just under the plate, a little wider than the array.
  const Eigen::Vector3d plate_origin_in_d = probe.marker_from_transducer.inverse().translation();
  const double top = plate_origin_in_d.z() + 0.2;  // 0.2 mm below the plate (z_D up is negative)
  body_in_transducer_ = Eigen::AlignedBox3d(
      Eigen::Vector3d(-0.5 * probe.footprint_width_mm - 1.0, -0.5 * look.body_width_mm, top),
      Eigen::Vector3d(0.5 * probe.footprint_width_mm + 1.0, 0.5 * look.body_width_mm, 0.0));
}

IndenterFn ProbeOverlay::indenter(const Scene& scene) const {
  return [this, &scene](double t_frames) {
    if (!visible_) return Indenter{};
    return Indenter::from_probe(probe_, scene.cam_from_surface(t_frames).inverse() * cam_from_transducer_,
                                look_.body_width_mm);
  };
}

ProbeOverlay::~ProbeOverlay() = default;

void ProbeOverlay::set_threads(int threads) {
  if (threads < 1 || threads > 64) throw InvalidArgument("threads", "must be in [1, 64]");
  pool_ = threads > 1 ? std::make_unique<detail::RowPool>(threads) : nullptr;
}

Eigen::Isometry3d ProbeOverlay::cam_from_marker() const {
  return cam_from_transducer_ * probe_.marker_from_transducer.inverse();
}

void ProbeOverlay::draw(int eye, cv::Mat& image, const cv::Mat& depth_mm) const { draw(eye, image, depth_mm, nullptr, true); }

void ProbeOverlay::draw(int eye, cv::Mat& image, const cv::Mat& depth_mm, const std::vector<cv::Rect>* rects, bool inside) const {
  if (!visible_) return;
  if (eye < 0 || eye > 1) throw InvalidArgument("eye", "must be 0 or 1");
  const Eye& e = eyes_[eye];
  const Eigen::Isometry3d eye_from_d = e.eye_from_cam * cam_from_transducer_;
  const Eigen::Isometry3d eye_from_m = e.eye_from_cam * cam_from_marker();
  const Eigen::Isometry3d d_from_eye = eye_from_d.inverse(), m_from_eye = eye_from_m.inverse();

  // Image bounding box of the body and plate corners.
  std::vector<cv::Point3d> corners;
  for (int i = 0; i < 8; ++i) {
    const Eigen::Vector3d c = eye_from_d * body_in_transducer_.corner(static_cast<Eigen::AlignedBox3d::CornerType>(i));
    corners.emplace_back(c.x(), c.y(), c.z());
  }
  for (int i = 0; i < 4; ++i) {
    const Eigen::Vector2d c2 = plate_in_marker_.corner(static_cast<Eigen::AlignedBox2d::CornerType>(i));
    const Eigen::Vector3d c = eye_from_m * Eigen::Vector3d(c2.x(), c2.y(), 0.0);
    corners.emplace_back(c.x(), c.y(), c.z());
  }
  for (const auto& c : corners)
    if (c.z < 1.0) return;  // behind or at the lens: not drawn (the probe is out of view)
  std::vector<cv::Point2d> proj;
  cv::projectPoints(corners, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), e.K, e.D, proj);
  cv::Rect box = cv::boundingRect(std::vector<cv::Point2f>(proj.begin(), proj.end()));
  box.x -= 2;
  box.y -= 2;
  box.width += 4;
  box.height += 4;
  box &= cv::Rect(0, 0, image.cols, image.rows);
  if (box.empty()) return;

  if (reference_) box = cv::Rect(0, 0, image.cols, image.rows);  // test reference: every pixel

  const Eigen::Vector3d light_dir_in_d = d_from_eye.linear() * Eigen::Vector3d(0, 0, -1);  // light at the lens
  // The body's grey per entry face axis (Lambert, the light at the lens), once a frame.
  double face_grey[3];
  for (int a = 0; a < 3; ++a) {
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    n[a] = 1.0;
    const double lambert = std::abs(n.dot(light_dir_in_d.normalized()));
    face_grey[a] = look_.body_grey * (0.35 + 0.65 * lambert);
  }
  const int ss = look_.supersample;
  const bool colour = image.channels() == 3;
  const double r2 = 0.25 * pattern_.dot_diameter_mm * pattern_.dot_diameter_mm;
  const Eigen::Vector3d o = m_from_eye.translation();
  const Eigen::Matrix3d m_rot = m_from_eye.linear();
  // Whether the plate point p lies on a printed dot: only the dots listed for p's cell can
  // contain it (the reference mode tests every dot; both give the same answer).
  const double inv_cell = 1.0 / dot_cell_mm_;
  auto on_dot = [&](const Eigen::Vector2d& p) {
    if (reference_) {
      for (const auto& c : dots_in_marker_)
        if ((p - c).squaredNorm() <= r2) return true;
      return false;
    }
    const int cx = std::clamp(static_cast<int>(std::floor((p.x() - dot_grid_origin_.x()) * inv_cell)), 0, dot_grid_nx_ - 1);
    const int cy = std::clamp(static_cast<int>(std::floor((p.y() - dot_grid_origin_.y()) * inv_cell)), 0, dot_grid_ny_ - 1);
    const std::int16_t code = dot_cells_[static_cast<std::size_t>(cy) * dot_grid_nx_ + cx];
    if (code == kCellOff) return false;
    if (code == kCellInside) return true;
    if (code >= 0) return (p - dots_in_marker_[static_cast<std::size_t>(code)]).squaredNorm() <= r2;
    for (const auto& c : dots_in_marker_)
      if ((p - c).squaredNorm() <= r2) return true;
    return false;
  };
  // Whether rays whose d_eye = (x, y, 1) lie in the convex hull of the four given ones can meet
  // the plate: their plate points lie in the convex hull of the four corner rays' points (a
  // projective map of a convex set, when all four meet the plane in front of the lens). False
  // only when that hull is off the plate; then no such ray hits it.
  auto may_hit_plate = [&](const Eigen::Vector2d (&corner)[4]) {
    Eigen::AlignedBox2d hull;
    for (const Eigen::Vector2d& c : corner) {
      const Eigen::Vector3d dm = m_rot * Eigen::Vector3d(c.x(), c.y(), 1.0);
      const double t = -o.z() / dm.z();
      if (!(std::abs(dm.z()) > 1e-9) || !(t > 0)) return true;  // unknown
      hull.extend(Eigen::Vector2d(o.x() + t * dm.x(), o.y() + t * dm.y()));
    }
    const double slack = 1e-6;  // mm, far above the rounding of the points
    return !(hull.min().x() > plate_in_marker_.max().x() + slack || hull.max().x() < plate_in_marker_.min().x() - slack ||
             hull.min().y() > plate_in_marker_.max().y() + slack || hull.max().y() < plate_in_marker_.min().y() - slack);
  };
  const double fc = 0.5 / ss - 0.5;  // the outermost sub-pixel offsets: +-fc
  // Pixel (u, v)'s ray and its per-pixel steps.
  auto pixel_rays = [&](int v, int u, cv::Vec2f& r0, cv::Vec2f& rx, cv::Vec2f& ry) {
    const cv::Vec2f* ray = e.rays.ptr<cv::Vec2f>(v);
    r0 = ray[u];
    rx = u + 1 < e.rays.cols ? ray[u + 1] - r0 : ray[u] - ray[u - 1];
    ry = v + 1 < e.rays.rows ? e.rays.at<cv::Vec2f>(v + 1, u) - r0 : r0 - e.rays.at<cv::Vec2f>(v - 1, u);
  };
  // A tile whose sub-pixel rays all meet the plate in front of the lens, within one class of
  // plate cells (off every dot or inside one), at ray depths below t_max: each of its pixels
  // has all ss*ss samples on the plate with the same grey.
  struct TileFill {
    bool valid = false;
    double sum = 0.0;  // the samples' grey summed as the supersampling does
    double t_max = 0.0;
  };
  // A set of sub-pixel rays spanned by the four corner rays (a tile's, or one pixel's) whose
  // plate points all lie within one class of plate cells (off every dot or inside one), at ray
  // depths below t_max: all its samples are on the plate with the same grey.
  auto tile_fill = [&](const Eigen::Vector2d (&corner)[4]) {
    TileFill fill;
    if (look_.plate_grey < 0 || look_.dot_grey < 0) return fill;
    Eigen::AlignedBox2d hull;
    double t_max = 0;
    for (const Eigen::Vector2d& c : corner) {
      const Eigen::Vector3d dm = m_rot * Eigen::Vector3d(c.x(), c.y(), 1.0);
      const double t = -o.z() / dm.z();
      if (!(std::abs(dm.z()) > 1e-9) || !(t > 0)) return fill;
      hull.extend(Eigen::Vector2d(o.x() + t * dm.x(), o.y() + t * dm.y()));
      t_max = std::max(t_max, t);  // t is monotonic in dm.z, which is affine in the ray
    }
    const double slack = 1e-6;  // mm, far above the rounding of the sampled points
    hull.min() -= Eigen::Vector2d::Constant(slack);
    hull.max() += Eigen::Vector2d::Constant(slack);
    if (!plate_in_marker_.contains(hull)) return fill;
    const int cx0 = std::clamp(static_cast<int>(std::floor((hull.min().x() - dot_grid_origin_.x()) * inv_cell)) - 1, 0, dot_grid_nx_ - 1);
    const int cx1 = std::clamp(static_cast<int>(std::floor((hull.max().x() - dot_grid_origin_.x()) * inv_cell)) + 1, 0, dot_grid_nx_ - 1);
    const int cy0 = std::clamp(static_cast<int>(std::floor((hull.min().y() - dot_grid_origin_.y()) * inv_cell)) - 1, 0, dot_grid_ny_ - 1);
    const int cy1 = std::clamp(static_cast<int>(std::floor((hull.max().y() - dot_grid_origin_.y()) * inv_cell)) + 1, 0, dot_grid_ny_ - 1);
    const std::int16_t code = dot_cells_[static_cast<std::size_t>(cy0) * dot_grid_nx_ + cx0];
    if (code != kCellOff && code != kCellInside) return fill;
    for (int cy = cy0; cy <= cy1; ++cy)
      for (int cx = cx0; cx <= cx1; ++cx)
        if (dot_cells_[static_cast<std::size_t>(cy) * dot_grid_nx_ + cx] != code) return fill;
    const double grey = code == kCellInside ? look_.dot_grey : look_.plate_grey;
    for (int k = 0; k < ss * ss; ++k) fill.sum += grey;  // as the supersampling adds them
    fill.t_max = t_max * (1.0 + 1e-12) + 1e-9;  // above the samples' depths, rounding included
    fill.valid = true;
    return fill;
  };
  // The body's silhouette in ray space: a ray d_eye = (x, y, 1) meets the box (wholly in front
  // of the lens, checked above) only if (x, y) lies in the convex hull of its 8 corners' (x/z,
  // y/z). A tile whose ray rectangle is off that hull (grown by a slack far above the rounding
  // of hit_box) has no pixel whose ray meets the body.
  std::vector<Eigen::Vector2d> body_hull;
  for (int i = 0; i < 8; ++i) body_hull.emplace_back(corners[i].x / corners[i].z, corners[i].y / corners[i].z);
  body_hull = convex_hull(std::move(body_hull));
  auto may_hit_body = [&](double x0, double x1, double y0, double y1) {
    const double slack = 1e-6;
    return rect_meets_convex(x0 - slack, x1 + slack, y0 - slack, y1 + slack, body_hull);
  };
  const double tissue_far = 1e9;
  auto pixel = [&](int v, int u, bool tile_may_hit_plate, bool tile_may_hit_body, const TileFill& fill) {
    const float* depth = depth_mm.empty() ? nullptr : depth_mm.ptr<float>(v);
    const double tissue = depth && std::isfinite(depth[u]) ? depth[u] : tissue_far;
    // Plate: z_M = 0 plane, supersampled.
    double plate_sum = 0.0;
    int plate_hits = 0;
    double plate_depth = 1e9;
    cv::Vec2f r0, rx, ry;
    pixel_rays(v, u, r0, rx, ry);
    bool supersample = tile_may_hit_plate;
    if (fill.valid && fill.t_max < tissue) {
      plate_hits = ss * ss;
      plate_sum = fill.sum;
      plate_depth = fill.t_max;  // an upper bound of the samples' depths: the same comparison
      supersample = false;
    }
    if (supersample && !reference_) {
      Eigen::Vector2d corner[4];
      for (int k = 0; k < 4; ++k) {
        const double fx = k & 1 ? -fc : fc, fy = k & 2 ? -fc : fc;
        corner[k] = Eigen::Vector2d(r0[0] + fx * rx[0] + fy * ry[0], r0[1] + fx * rx[1] + fy * ry[1]);
      }
      supersample = may_hit_plate(corner);
      if (supersample) {
        // The pixel's own samples in one class of cells (a tile straddling a dot's rim has
        // many such pixels): the bytes of the supersampling, as for a tile.
        const TileFill own = tile_fill(corner);
        if (own.valid && own.t_max < tissue) {
          plate_hits = ss * ss;
          plate_sum = own.sum;
          plate_depth = own.t_max;
          supersample = false;
        }
      }
    }
    for (int sy = 0; sy < ss && supersample; ++sy)
      for (int sx = 0; sx < ss; ++sx) {
        const double fx = (sx + 0.5) / ss - 0.5, fy = (sy + 0.5) / ss - 0.5;
        const Eigen::Vector3d d_eye(r0[0] + fx * rx[0] + fy * ry[0], r0[1] + fx * rx[1] + fy * ry[1], 1.0);
        const Eigen::Vector3d dm = m_rot * d_eye;
        if (std::abs(dm.z()) < 1e-12) continue;
        const double t = -o.z() / dm.z();
        if (t <= 0) continue;
        const Eigen::Vector3d p = o + t * dm;
        const Eigen::Vector2d p2(p.x(), p.y());
        if (!plate_in_marker_.contains(p2)) continue;
        plate_sum += on_dot(p2) ? look_.dot_grey : look_.plate_grey;
        ++plate_hits;
        plate_depth = std::min(plate_depth, t);  // ray z = 1: t is the depth
      }
    double out = -1.0, frac = 1.0;
    if (plate_hits > 0 && plate_depth < tissue) {
      frac = static_cast<double>(plate_hits) / (ss * ss);
      out = plate_sum / plate_hits;
    }
    // Body box (only where the plate does not cover the whole pixel).
    double t_body = 0;
    int axis = 0;
    const auto body_hit = [&] {
      const Eigen::Vector3d dd = d_from_eye.linear() * Eigen::Vector3d(r0[0], r0[1], 1.0);
      return hit_box(d_from_eye.translation(), dd, body_in_transducer_, t_body, axis);
    };
    if ((out < 0 || frac < 1.0) && tile_may_hit_body && body_hit() && t_body < tissue) {
      const double g = face_grey[axis];
      out = out < 0 ? g : frac * out + (1.0 - frac) * g;
      frac = 1.0;
    }
    if (out < 0) return;
    auto blend = [&](uchar& px) { px = cv::saturate_cast<uchar>(frac * out + (1.0 - frac) * px); };
    if (colour) {
      cv::Vec3b& px = image.at<cv::Vec3b>(v, u);
      for (int c = 0; c < 3; ++c) blend(px[c]);
    } else {
      blend(image.at<uchar>(v, u));
    }
  };
  // Rows in bands, each in tiles of kTile x kTile pixels: a tile whose sub-pixel rays all lie in
  // a rectangle of rays that cannot meet the plate skips the per-pixel plate test. Each pixel
  // depends only on its own rays and depth, so neither bands nor tiles change a byte.
  constexpr int kTile = 8;
  // The clip (ClippedOverlayFn): a pixel is drawn iff it lies in one of `rects` == inside.
  auto in_rects = [&](int v, int u) {
    for (const cv::Rect& r : *rects)
      if (r.contains(cv::Point(u, v))) return true;
    return false;
  };
  auto tile_clipped_out = [&](int vt, int vt1, int ut, int ut1) {
    if (!rects) return false;
    const cv::Rect t(ut, vt, ut1 - ut, vt1 - vt);
    for (const cv::Rect& r : *rects) {
      if (inside && (r & t).area() > 0) return false;  // some pixel inside
      if (!inside && (r & t) == t) return true;        // every pixel inside: none drawn
    }
    return inside;
  };
  auto band = [&](int b0, int b1) {
    for (int vt = box.y + b0; vt < box.y + b1; vt += kTile) {
      const int vt1 = std::min(vt + kTile, box.y + b1);
      for (int ut = box.x; ut < box.x + box.width; ut += kTile) {
        const int ut1 = std::min(ut + kTile, box.x + box.width);
        if (tile_clipped_out(vt, vt1, ut, ut1)) continue;
        bool tile_may_hit = true, tile_may_hit_body = true;
        TileFill fill;
        if (!reference_) {
          double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
          for (int v = vt; v < vt1; ++v)
            for (int u = ut; u < ut1; ++u) {
              cv::Vec2f r0, rx, ry;
              pixel_rays(v, u, r0, rx, ry);
              for (int k = 0; k < 4; ++k) {
                const double fx = k & 1 ? -fc : fc, fy = k & 2 ? -fc : fc;
                const double x = r0[0] + fx * rx[0] + fy * ry[0], y = r0[1] + fx * rx[1] + fy * ry[1];
                x0 = std::min(x0, x);
                x1 = std::max(x1, x);
                y0 = std::min(y0, y);
                y1 = std::max(y1, y);
              }
            }
          const Eigen::Vector2d corner[4] = {{x0, y0}, {x1, y0}, {x0, y1}, {x1, y1}};
          tile_may_hit = may_hit_plate(corner);
          if (tile_may_hit) fill = tile_fill(corner);
          tile_may_hit_body = may_hit_body(x0, x1, y0, y1);
          if (!tile_may_hit && !tile_may_hit_body) continue;  // no pixel of the tile is drawn
        }
        for (int v = vt; v < vt1; ++v)
          for (int u = ut; u < ut1; ++u)
            if (!rects || in_rects(v, u) == inside) pixel(v, u, tile_may_hit, tile_may_hit_body, fill);
      }
    }
  };
  if (pool_) pool_->run_rows(box.height, band);
  else band(0, box.height);
}

OverlayFn ProbeOverlay::overlay() {
  return [this](int eye, double, cv::Mat& image, const cv::Mat& depth) { draw(eye, image, depth); };
}

ClippedOverlayFn ProbeOverlay::clipped_overlay() {
  return [this](int eye, double, cv::Mat& image, const cv::Mat& depth, const std::vector<cv::Rect>* rects, bool inside) {
    draw(eye, image, depth, rects, inside);
  };
}

}  // namespace mcscan::sim
