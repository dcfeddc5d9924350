// Point-to-surface squared distances for compare's Hausdorff and mean surface distance: a
// bounding-volume hierarchy in plain doubles finds the few triangles that can be nearest, and
// CGAL's own projection and exact distance comparison pick the answer among them, so the values
// are those of CGAL::AABB_tree::squared_distance (the reference, DistanceMethod::aabb_tree).
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numeric>

#include "cgal_ops.h"
#include "mcscan/core/error.h"

namespace mcscan::reconstruction::detail {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using V = Eigen::Vector3d;

// Squared distance from p to the triangle abc (Ericson, Real-Time Collision Detection 5.1.5).
double squared_distance(const V& p, const V& a, const V& b, const V& c) {
  const V ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return ap.squaredNorm();
  const V bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return bp.squaredNorm();
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return (ap - d1 / (d1 - d3) * ab).squaredNorm();
  const V cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return cp.squaredNorm();
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return (ap - d2 / (d2 - d6) * ac).squaredNorm();
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0)
    return (bp - (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)).squaredNorm();
  const double denom = 1.0 / (va + vb + vc);
  return (ap - ab * (vb * denom) - ac * (vc * denom)).squaredNorm();
}

struct Node {
  V lo, hi;
  int first = 0, count = 0;  // leaf: triangles [first, first + count) of the order; else count = 0
  int right = 0;             // inner node: left child is the next node, right child here
};

class Bvh {
 public:
  explicit Bvh(const std::vector<Triangle>& tris) : tris_(tris), order_(tris.size()) {  // tris outlives it
    std::iota(order_.begin(), order_.end(), 0);
    centroids_.reserve(tris.size());
    for (const auto& t : tris) {
      centroids_.push_back((t[0] + t[1] + t[2]) / 3.0);
      tri_lo_.push_back(t[0].cwiseMin(t[1]).cwiseMin(t[2]));
      tri_hi_.push_back(t[0].cwiseMax(t[1]).cwiseMax(t[2]));
    }
    nodes_.reserve(2 * tris.size());
    build(0, int(tris.size()));
    V lo = nodes_[0].lo.cwiseAbs(), hi = nodes_[0].hi.cwiseAbs();
    scale_ = std::max(1.0, lo.cwiseMax(hi).maxCoeff());
    build_grid();
    stamp_.assign(tris.size(), 0);
  }

  /// Every triangle whose distance to p is within rounding of the smallest; `seed` (a triangle
  /// index, or -1) is tried first so that a nearby previous answer bounds the search at once.
  void candidates(const V& p, int seed, std::vector<int>& out) const {
    // Both this distance and CGAL's projection round to within ~1e-15 of the coordinates' size:
    // any triangle within `slack` of the best found here may be CGAL's nearest.
    const double slack = 1e-9 * std::max(scale_, p.cwiseAbs().maxCoeff());
    double best = std::numeric_limits<double>::infinity(), bound = best;
    found_.clear();
    if (++query_ == 0) std::fill(stamp_.begin(), stamp_.end(), 0u), query_ = 1;
    auto test = [&](int t) {
      if (stamp_[std::size_t(t)] == query_) return;  // a triangle in several cells, or the seed
      stamp_[std::size_t(t)] = query_;
      if (box_distance(p, tri_lo_[std::size_t(t)], tri_hi_[std::size_t(t)]) > bound) return;  // cheap first
      const auto& tri = tris_[std::size_t(t)];
      const double d = squared_distance(p, tri[0], tri[1], tri[2]);
      if (d > bound) return;
      found_.push_back({d, t});
      if (d < best) best = d, bound = (std::sqrt(d) + slack) * (std::sqrt(d) + slack);
    };
    if (seed >= 0) test(seed);
    // Near the seed's bound the grid's few cells hold every triangle that can be nearer; else (no
    // seed, far from the surface) the hierarchy.
    auto cells = [&](std::array<int, 3>& lo, std::array<int, 3>& hi) {
      const double r = std::sqrt(bound);
      long n = 1;
      for (int k = 0; k < 3; ++k) {
        lo[k] = int(std::clamp(std::floor((p[k] - r - g0_[k]) / h_), 0.0, double(n_[k] - 1)));
        hi[k] = int(std::clamp(std::floor((p[k] + r - g0_[k]) / h_), 0.0, double(n_[k] - 1)));
        n *= hi[k] - lo[k] + 1;
      }
      return n;
    };
    auto visit = [&](const std::array<int, 3>& lo, const std::array<int, 3>& hi) {
      for (int i = lo[0]; i <= hi[0]; ++i)
        for (int j = lo[1]; j <= hi[1]; ++j)
          for (int k = lo[2]; k <= hi[2]; ++k) {
            const std::size_t c = (std::size_t(i) * std::size_t(n_[1]) + std::size_t(j)) * std::size_t(n_[2]) + std::size_t(k);
            for (int e = cell_start_[c]; e < cell_start_[c + 1]; ++e) test(cell_tris_[std::size_t(e)]);
          }
    };
    std::array<int, 3> lo{}, hi{};
    if (std::isfinite(bound) && cells(lo, hi) > 27) {  // the query's own cell first: a tighter bound
      std::array<int, 3> own{};
      for (int k = 0; k < 3; ++k) own[k] = int(std::clamp(std::floor((p[k] - g0_[k]) / h_), 0.0, double(n_[k] - 1)));
      visit(own, own);
    }
    if (std::isfinite(bound) && cells(lo, hi) <= 64) {
      visit(lo, hi);
      finish(bound, out);
      return;
    }
    std::pair<int, double> stack[128];  // node, its box's squared distance; depth <= log2(n) + 1
    int top = 0;
    stack[top++] = {0, box_distance(p, nodes_[0])};
    while (top > 0) {
      const auto [index, box] = stack[--top];
      if (box > bound) continue;
      const Node& n = nodes_[std::size_t(index)];
      if (n.count > 0) {
        for (int k = n.first; k < n.first + n.count; ++k) test(order_[std::size_t(k)]);
        continue;
      }
      const int left = index + 1;
      const double dl = box_distance(p, nodes_[std::size_t(left)]), dr = box_distance(p, nodes_[std::size_t(n.right)]);
      if (dl <= dr) stack[top++] = {n.right, dr}, stack[top++] = {left, dl};  // the nearer child first
      else stack[top++] = {left, dl}, stack[top++] = {n.right, dr};
    }
    finish(bound, out);
  }

 private:
  void finish(double bound, std::vector<int>& out) const {
    out.clear();
    for (const auto& [d, t] : found_)
      if (d <= bound) out.push_back(t);
  }

  // A uniform grid over the triangles' bounding box, cells about a triangle's size (at most 64
  // a side): each cell lists the triangles whose boxes overlap it.
  void build_grid() {
    const V lo = nodes_[0].lo, extent = nodes_[0].hi - nodes_[0].lo;
    double mean = 0.0;
    for (std::size_t t = 0; t < tris_.size(); ++t) mean += (tri_hi_[t] - tri_lo_[t]).maxCoeff() / double(tris_.size());
    h_ = std::max(mean, extent.maxCoeff() / 64.0);
    if (!(h_ > 0.0)) h_ = 1.0;
    g0_ = lo;
    for (int k = 0; k < 3; ++k) n_[k] = std::min(64, int(std::floor(extent[k] / h_)) + 1);
    auto cell_of = [&](double x, int k) { return int(std::clamp(std::floor((x - g0_[k]) / h_), 0.0, double(n_[k] - 1))); };
    const std::size_t cells = std::size_t(n_[0]) * std::size_t(n_[1]) * std::size_t(n_[2]);
    std::vector<int> count(cells + 1, 0);
    for (int pass = 0; pass < 2; ++pass) {
      for (std::size_t t = 0; t < tris_.size(); ++t)
        for (int i = cell_of(tri_lo_[t][0], 0); i <= cell_of(tri_hi_[t][0], 0); ++i)
          for (int j = cell_of(tri_lo_[t][1], 1); j <= cell_of(tri_hi_[t][1], 1); ++j)
            for (int k = cell_of(tri_lo_[t][2], 2); k <= cell_of(tri_hi_[t][2], 2); ++k) {
              const std::size_t c = (std::size_t(i) * std::size_t(n_[1]) + std::size_t(j)) * std::size_t(n_[2]) + std::size_t(k);
              if (pass == 0) ++count[c + 1];
              else cell_tris_[std::size_t(count[c]++)] = int(t);
            }
      if (pass == 0) {
        for (std::size_t c = 0; c < cells; ++c) count[c + 1] += count[c];
        cell_start_ = count;
        cell_tris_.resize(std::size_t(count[cells]));
      }
    }
  }

  static double box_distance(const V& p, const V& lo, const V& hi) {
    double d = 0.0;
    for (int k = 0; k < 3; ++k) {
      const double e = std::max({lo[k] - p[k], p[k] - hi[k], 0.0});
      d += e * e;
    }
    return d;
  }
  static double box_distance(const V& p, const Node& n) { return box_distance(p, n.lo, n.hi); }

  int build(int first, int last) {
    const int index = int(nodes_.size());
    nodes_.emplace_back();
    V lo = V::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (int k = first; k < last; ++k)
      for (const auto& v : tris_[std::size_t(order_[std::size_t(k)])]) lo = lo.cwiseMin(v), hi = hi.cwiseMax(v);
    nodes_[std::size_t(index)].lo = lo, nodes_[std::size_t(index)].hi = hi;
    if (last - first <= 4) {
      nodes_[std::size_t(index)].first = first, nodes_[std::size_t(index)].count = last - first;
      return index;
    }
    int axis = 0;
    (hi - lo).maxCoeff(&axis);
    const int mid = (first + last) / 2;
    std::nth_element(order_.begin() + first, order_.begin() + mid, order_.begin() + last,
                     [&](int a, int b) { return centroids_[std::size_t(a)][axis] < centroids_[std::size_t(b)][axis]; });
    build(first, mid);
    const int right = build(mid, last);
    nodes_[std::size_t(index)].right = right;
    return index;
  }

  const std::vector<Triangle>& tris_;
  std::vector<int> order_;
  std::vector<V> centroids_, tri_lo_, tri_hi_;
  std::vector<Node> nodes_;
  double scale_ = 1.0;
  V g0_ = V::Zero();
  double h_ = 1.0;
  std::array<int, 3> n_{1, 1, 1};
  std::vector<int> cell_start_, cell_tris_;
  mutable std::vector<std::pair<double, int>> found_;
  mutable std::vector<unsigned> stamp_;  // the last query that tested each triangle
  mutable unsigned query_ = 0;
};

}  // namespace

struct NearestTriangles::Impl {
  explicit Impl(const std::vector<Triangle>& t) : triangles(t), bvh(triangles) {
    cgal.reserve(triangles.size());
    for (const auto& c : triangles)
      cgal.emplace_back(K::Point_3(c[0].x(), c[0].y(), c[0].z()), K::Point_3(c[1].x(), c[1].y(), c[1].z()),
                        K::Point_3(c[2].x(), c[2].y(), c[2].z()));
  }
  std::vector<Triangle> triangles;
  Bvh bvh;
  std::vector<K::Triangle_3> cgal;
  std::vector<int> candidates;
  int seed = -1;  // the previous query's nearest triangle
};

NearestTriangles::NearestTriangles(const std::vector<Triangle>& triangles) {
  if (triangles.empty()) throw InvalidArgument("mesh", "has no triangle to measure distances to");
  impl_ = std::make_unique<Impl>(triangles);
}

NearestTriangles::~NearestTriangles() = default;

double NearestTriangles::squared_distance(const Eigen::Vector3d& point) {
  Impl& m = *impl_;
  m.bvh.candidates(point, m.seed, m.candidates);
  if (m.candidates.empty()) {  // only if every distance in doubles was NaN (degenerate slivers): all
    m.candidates.resize(m.cgal.size());
    std::iota(m.candidates.begin(), m.candidates.end(), 0);
  }
  const K k;
  const auto project = k.construct_projected_point_3_object();
  const auto compare = k.compare_distance_3_object();
  const K::Point_3 p(point.x(), point.y(), point.z());
  // CGAL's nearest: the projection whose exact distance to p is the smallest.
  K::Point_3 closest = project(m.cgal[std::size_t(m.candidates[0])], p);
  m.seed = m.candidates[0];
  for (std::size_t c = 1; c < m.candidates.size(); ++c) {
    const K::Point_3 q = project(m.cgal[std::size_t(m.candidates[c])], p);
    if (compare(p, q, closest) == CGAL::SMALLER) closest = q, m.seed = m.candidates[c];
  }
  return k.compute_squared_distance_3_object()(p, closest);
}

}  // namespace mcscan::reconstruction::detail
