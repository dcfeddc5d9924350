#include "mcscan/reconstruction/loft.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <utility>

#include "cgal_ops.h"
#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"

namespace mcscan::reconstruction {
namespace {

Eigen::Vector3d centroid_of(const Contour3d& c) {
  Eigen::Vector3d s = Eigen::Vector3d::Zero();
  for (const auto& p : c) s += p;
  return s / double(c.size());
}

/// Newell's area vector: |n| = polygon area * 2, direction by the winding (right hand).
Eigen::Vector3d newell(const Contour3d& c) {
  Eigen::Vector3d n = Eigen::Vector3d::Zero();
  const Eigen::Vector3d o = centroid_of(c);
  for (std::size_t i = 0; i < c.size(); ++i) n += (c[i] - o).cross(c[(i + 1) % c.size()] - o);
  return n;
}

struct Plane {
  Eigen::Vector3d origin, normal;
};
Plane fit_plane(const Contour3d& c) {
  Plane pl{centroid_of(c), newell(c)};
  if (pl.normal.norm() > 0) {
    pl.normal.normalize();
  } else {  // degenerate polygon: least-squares plane
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto& p : c) cov += (p - pl.origin) * (p - pl.origin).transpose();
    pl.normal = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvectors().col(0);
  }
  return pl;
}

double cross2(const Eigen::Vector2d& a, const Eigen::Vector2d& b) { return a.x() * b.y() - a.y() * b.x(); }

bool segments_cross(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c,
                    const Eigen::Vector2d& d) {
  const double d1 = cross2(b - a, c - a), d2 = cross2(b - a, d - a), d3 = cross2(d - c, a - c),
               d4 = cross2(d - c, b - c);
  return ((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3 > 0 && d4 < 0) || (d3 < 0 && d4 > 0));
}

bool in_triangle(const Eigen::Vector2d& p, const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c) {
  return cross2(b - a, p - a) >= 0 && cross2(c - b, p - b) >= 0 && cross2(a - c, p - c) >= 0;
}

/// Ear clipping of a closed contour projected onto its plane; triangles follow the contour's
/// order (indices into it).
std::vector<std::array<int, 3>> cap(const Contour3d& ring) {
  const Plane pl = fit_plane(ring);  // normal along the winding: the projection turns counter-clockwise
  const Eigen::Vector3d ex = pl.normal.unitOrthogonal(), ey = pl.normal.cross(ex);
  std::vector<Eigen::Vector2d> q;
  for (const auto& p : ring) q.emplace_back((p - pl.origin).dot(ex), (p - pl.origin).dot(ey));
  std::vector<int> idx(ring.size());
  for (std::size_t i = 0; i < idx.size(); ++i) idx[i] = int(i);
  std::vector<std::array<int, 3>> tris;
  while (idx.size() > 3) {
    const std::size_t m = idx.size();
    std::size_t ear = m;
    for (std::size_t k = 0; k < m && ear == m; ++k) {
      const int a = idx[(k + m - 1) % m], b = idx[k], c = idx[(k + 1) % m];
      if (cross2(q[b] - q[a], q[c] - q[b]) <= 0) continue;  // reflex or degenerate
      bool empty = true;
      for (int p : idx)
        if (p != a && p != b && p != c && in_triangle(q[p], q[a], q[b], q[c])) {
          empty = false;
          break;
        }
      if (empty) ear = k;
    }
    if (ear == m) ear = 0;  // numerically degenerate remainder: clip anyway
    tris.push_back({idx[(ear + m - 1) % m], idx[ear], idx[(ear + 1) % m]});
    idx.erase(idx.begin() + long(ear));
  }
  tris.push_back({idx[0], idx[1], idx[2]});
  return tris;
}

Contour3d reversed(const Contour3d& c) {
  Contour3d r(c.rbegin(), c.rend());
  std::rotate(r.begin(), r.end() - 1, r.end());  // keep point 0 first
  return r;
}

}  // namespace

void LoftOptions::validate() const {
  if (points_per_contour < 8 || points_per_contour > 4096)
    throw InvalidArgument("points_per_contour", "must be in [8, 4096], got " + std::to_string(points_per_contour));
  if (!(std::isfinite(min_slice_spacing_mm) && min_slice_spacing_mm >= 0))
    throw InvalidArgument("min_slice_spacing_mm", "must be >= 0 mm (0 keeps every slice)");
}

void WrapOptions::validate() const {
  if (!(alpha_mm >= 0.0) || !std::isfinite(alpha_mm)) throw InvalidArgument("alpha_mm", "must be >= 0 (0 = automatic)");
  if (!(offset_mm >= 0.0) || !std::isfinite(offset_mm)) throw InvalidArgument("offset_mm", "must be >= 0 (0 = automatic)");
  if (!(alpha_factor > 0.0)) throw InvalidArgument("alpha_factor", "must be > 0");
  if (!(offset_factor > 0.0)) throw InvalidArgument("offset_factor", "must be > 0");
  if (!(point_spacing_mm >= 0.0)) throw InvalidArgument("point_spacing_mm", "must be >= 0 (0 = automatic)");
  if (!(std::isfinite(min_slice_spacing_mm) && min_slice_spacing_mm >= 0))
    throw InvalidArgument("min_slice_spacing_mm", "must be >= 0 mm (0 keeps every slice)");
}

void validate_contour(const Contour3d& c, const std::string& what) {
  if (c.size() < 3) throw InvalidArgument(what, "a contour needs at least 3 points, got " + std::to_string(c.size()));
  for (std::size_t i = 0; i < c.size(); ++i)
    if (!c[i].allFinite()) throw InvalidArgument(what, "point " + std::to_string(i) + " is not finite");
  const Eigen::Vector3d n = newell(c);
  double perimeter = 0.0;
  for (std::size_t i = 0; i < c.size(); ++i) perimeter += (c[(i + 1) % c.size()] - c[i]).norm();
  if (!(0.5 * n.norm() > 1e-6 * perimeter * perimeter))
    throw InvalidArgument(what, "the contour encloses no area (collinear or repeated points)");
  // Self-intersection in the contour's plane (O(n^2); contours have at most a few hundred points).
  const Plane pl = fit_plane(c);
  Eigen::Vector3d ex = pl.normal.unitOrthogonal(), ey = pl.normal.cross(ex);
  std::vector<Eigen::Vector2d> q;
  q.reserve(c.size());
  for (const auto& p : c) q.emplace_back((p - pl.origin).dot(ex), (p - pl.origin).dot(ey));
  const std::size_t m = q.size();
  for (std::size_t i = 0; i < m; ++i)
    for (std::size_t j = i + 2; j < m; ++j) {
      if (i == 0 && j == m - 1) continue;  // adjacent through the closing edge
      if (segments_cross(q[i], q[(i + 1) % m], q[j], q[(j + 1) % m]))
        throw InvalidArgument(what, "the contour intersects itself (edges " + std::to_string(i) + " and " +
                                        std::to_string(j) + ")");
    }
}

Contour3d resample_closed(const Contour3d& c, int n) {
  if (c.size() < 2 || n < 1) throw InvalidArgument("contour", "cannot resample fewer than 2 points");
  std::vector<double> cum(c.size() + 1, 0.0);
  for (std::size_t i = 0; i < c.size(); ++i) cum[i + 1] = cum[i] + (c[(i + 1) % c.size()] - c[i]).norm();
  const double total = cum.back();
  if (!(total > 0.0)) throw InvalidArgument("contour", "has zero length");
  Contour3d out;
  out.reserve(std::size_t(n));
  std::size_t seg = 0;
  for (int k = 0; k < n; ++k) {
    const double s = total * double(k) / double(n);
    while (seg + 1 < c.size() && cum[seg + 1] <= s) ++seg;
    const double len = cum[seg + 1] - cum[seg];
    const double t = len > 0 ? (s - cum[seg]) / len : 0.0;
    out.push_back((1.0 - t) * c[seg] + t * c[(seg + 1) % c.size()]);
  }
  return out;
}

SliceSpacing slice_spacing(const std::vector<Contour3d>& slices) {
  std::vector<double> gaps;
  for (std::size_t k = 0; k + 1 < slices.size(); ++k) {
    const Plane pl = fit_plane(slices[k + 1]);
    double sum = 0.0;
    for (const auto& p : slices[k]) sum += std::abs((p - pl.origin).dot(pl.normal));
    gaps.push_back(sum / double(slices[k].size()));
  }
  SliceSpacing s;
  if (gaps.empty()) return s;
  s.max_mm = *std::max_element(gaps.begin(), gaps.end());
  std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
  s.median_mm = gaps[gaps.size() / 2];
  return s;
}

namespace {
// Slices at least min_spacing apart along the sweep (in-plane jitter of the contours does not
// count), first and last kept; 5 % slack: a sweep sampled at exactly the spacing keeps them all.
// With `separate_planes` (the loft) a slice is kept only if it lies wholly on one side of the last
// kept one's plane and that one wholly on the other side of its own, each by half the spacing: the
// probe turns with the surface normal, and planes that cross inside the contours give strips that
// fold. (A sweep that reverses keeps its return slices: that fold is real and is reported.)
std::vector<Contour3d> thin_slices(const std::vector<Contour3d>& all_slices, double min_spacing, bool separate_planes = false) {
  if (all_slices.size() < 3 || min_spacing <= 0) return all_slices;
  const double min_gap = 0.95 * min_spacing;
  Eigen::Vector3d along = centroid_of(all_slices.back()) - centroid_of(all_slices.front());
  along = along.norm() > 1e-9 ? along.normalized() : newell(all_slices.front()).normalized();
  auto gap = [&](const Contour3d& a, const Contour3d& b) { return (centroid_of(a) - centroid_of(b)).dot(along); };
  // Signed distances of c's points to p's plane (normal towards `dir`): the smallest.
  auto clearance = [&](const Contour3d& c, const Contour3d& p, const Eigen::Vector3d& dir) {
    Plane pl = fit_plane(p);
    if (pl.normal.dot(dir) < 0) pl.normal = -pl.normal;
    double lo = std::numeric_limits<double>::infinity();
    for (const auto& q : c) lo = std::min(lo, (q - pl.origin).dot(pl.normal));
    return lo;
  };
  auto separate = [&](const Contour3d& next, const Contour3d& last) {
    const double g = gap(next, last);
    if (std::abs(g) < min_gap) return false;
    if (!separate_planes) return true;
    const Eigen::Vector3d dir = g > 0 ? along : Eigen::Vector3d(-along);
    return clearance(next, last, dir) >= 0.5 * min_gap && clearance(last, next, -dir) >= 0.5 * min_gap;
  };
  std::vector<Contour3d> slices{all_slices.front()};
  for (std::size_t k = 1; k + 1 < all_slices.size(); ++k)
    if (separate(all_slices[k], slices.back())) slices.push_back(all_slices[k]);
  while (slices.size() > 1 && !separate(all_slices.back(), slices.back())) slices.pop_back();
  slices.push_back(all_slices.back());
  return slices;
}
}  // namespace

Mesh loft(const std::vector<Contour3d>& all_slices, const LoftOptions& opt) {
  opt.validate();
  if (all_slices.size() < 2)
    throw InvalidArgument("slices", "lofting needs at least 2 contours, got " + std::to_string(all_slices.size()));
  for (std::size_t k = 0; k < all_slices.size(); ++k) validate_contour(all_slices[k], "slice " + std::to_string(k));
  // Thin dense sweeps: keep slices at least min_slice_spacing_mm apart (first and last always).
  const std::vector<Contour3d> slices = thin_slices(all_slices, opt.min_slice_spacing_mm, /*separate_planes=*/true);
  const int n = opt.points_per_contour;

  // Common winding: every contour turns the same way about the sweep direction.
  Eigen::Vector3d sweep = centroid_of(slices.back()) - centroid_of(slices.front());
  if (sweep.norm() < 1e-9) sweep = newell(slices.front());
  std::vector<Contour3d> rings;
  rings.reserve(slices.size());
  for (const auto& c : slices) {
    Contour3d r = resample_closed(newell(c).dot(sweep) < 0 ? reversed(c) : c, n);
    if (!rings.empty()) {  // start point: the cyclic shift closest to the previous ring
      const Contour3d& prev = rings.back();
      int best = 0;
      double best_cost = std::numeric_limits<double>::infinity();
      for (int s = 0; s < n; ++s) {
        double cost = 0.0;
        for (int i = 0; i < n && cost < best_cost; ++i) cost += (r[(i + s) % n] - prev[i]).squaredNorm();
        if (cost < best_cost) best_cost = cost, best = s;
      }
      std::rotate(r.begin(), r.begin() + best, r.end());
    }
    rings.push_back(std::move(r));
  }

  Mesh m;
  const int K = int(rings.size());
  for (const auto& r : rings) m.vertices.insert(m.vertices.end(), r.begin(), r.end());
  auto id = [n](int k, int i) { return k * n + (i % n); };
  for (int k = 0; k + 1 < K; ++k)  // triangle strips between neighbouring rings
    for (int i = 0; i < n; ++i) {
      m.triangles.push_back({id(k, i), id(k, i + 1), id(k + 1, i + 1)});
      m.triangles.push_back({id(k, i), id(k + 1, i + 1), id(k + 1, i)});
    }
  // Caps: ear-clipped triangulations of the end contours in their planes (also right for concave
  // contours), wound against the strip edges they close.
  for (const auto& t : cap(rings.front())) m.triangles.push_back({id(0, t[0]), id(0, t[2]), id(0, t[1])});
  for (const auto& t : cap(rings.back())) m.triangles.push_back({id(K - 1, t[0]), id(K - 1, t[1]), id(K - 1, t[2])});
  // Outward: positive signed volume.
  double vol = 0.0;
  for (const auto& t : m.triangles) vol += m.vertices[t[0]].dot(m.vertices[t[1]].cross(m.vertices[t[2]]));
  if (vol < 0)
    for (auto& t : m.triangles) std::swap(t[1], t[2]);
  return m;
}

WrapResult wrap(const std::vector<Contour3d>& all_slices, const WrapOptions& opt) {
  opt.validate();
  if (all_slices.size() < 2)
    throw InvalidArgument("slices", "wrapping needs at least 2 contours, got " + std::to_string(all_slices.size()));
  for (std::size_t k = 0; k < all_slices.size(); ++k) {
    if (all_slices[k].size() < 3)
      throw InvalidArgument("slice " + std::to_string(k), "a contour needs at least 3 points, got " +
                                                              std::to_string(all_slices[k].size()));
    for (const auto& p : all_slices[k])
      if (!p.allFinite()) throw InvalidArgument("slice " + std::to_string(k), "non-finite point");
  }
  // As for the loft: dense slices give an alpha (from their gap) below the contours' jitter.
  const std::vector<Contour3d> slices = thin_slices(all_slices, opt.min_slice_spacing_mm);
  const SliceSpacing sp = slice_spacing(slices);
  WrapResult r;
  r.alpha_mm = opt.alpha_mm > 0 ? opt.alpha_mm : opt.alpha_factor * sp.max_mm;
  if (!(r.alpha_mm > 0.0)) throw InvalidArgument("alpha_mm", "slices coincide: give alpha explicitly");
  r.offset_mm = opt.offset_mm > 0 ? opt.offset_mm : opt.offset_factor * r.alpha_mm;
  const double step = opt.point_spacing_mm > 0 ? opt.point_spacing_mm : r.alpha_mm / 4.0;
  // Bounded work (core/limits.h): the wrap's cost grows with (size / alpha)^2, the points with
  // the contours' length / step.
  {
    Eigen::AlignedBox3d box;
    double length = 0.0;
    for (const auto& c : slices)
      for (std::size_t i = 0; i < c.size(); ++i) box.extend(c[i]), length += (c[(i + 1) % c.size()] - c[i]).norm();
    const long double res = static_cast<long double>(box.diagonal().norm() / r.alpha_mm);
    check_limit(limits::wrap_resolution, res * res, "alpha_mm");
    check_limit(limits::sample_points, static_cast<long double>(length / step), "point_spacing_mm");
  }

  std::vector<Eigen::Vector3d> pts;
  auto dense = [&](const Contour3d& c) {
    double len = 0.0;
    for (std::size_t i = 0; i < c.size(); ++i) len += (c[(i + 1) % c.size()] - c[i]).norm();
    return resample_closed(c, std::max(8, int(std::ceil(len / step))));
  };
  for (const auto& c : slices) {
    const Contour3d d = dense(c);
    pts.insert(pts.end(), d.begin(), d.end());
  }
  // Fill both end contours (shrunk copies towards the centroid) so that the wrap closes there.
  // The sections between the ends are filled too, more coarsely (alpha / 2): where consecutive contours are
  // far apart along the surface (near the tumour's poles the section shrinks fast) the alpha ball
  // slips between them, and without interior points it would carve the inside out.
  for (std::size_t k = 0; k < slices.size(); ++k) {
    const bool end = k == 0 || k + 1 == slices.size();
    const double fill_step = end ? step : 0.5 * r.alpha_mm;
    const Contour3d d = dense(slices[k]);
    const Eigen::Vector3d c = centroid_of(d);
    double radius = 0.0;
    for (const auto& p : d) radius = std::max(radius, (p - c).norm());
    const int rings = std::max(1, int(std::ceil(radius / fill_step)));
    for (int j = 1; j < rings; ++j) {
      const double s = 1.0 - double(j) / double(rings);
      const auto stride = std::max<std::size_t>(1, std::size_t(std::lround(1.0 / s)));
      for (std::size_t i = 0; i < d.size(); i += stride) pts.push_back(c + s * (d[i] - c));
    }
    pts.push_back(c);
  }
  r.mesh = detail::alpha_wrap(pts, r.alpha_mm, r.offset_mm);
  if (r.mesh.empty()) throw InvariantError("alpha wrap returned an empty mesh");
  return r;
}

}  // namespace mcscan::reconstruction
