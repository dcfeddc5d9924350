// Point-to-surface squared distances for compare's Hausdorff and mean surface distance: a
// bounding-volume hierarchy in plain doubles finds the few triangles that can be nearest, and
// CGAL's own projection and exact distance comparison pick the answer among them, so the values
// are those of CGAL::AABB_tree::squared_distance (the reference, DistanceMethod::aabb_tree).
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>

#include <algorithm>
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
    for (const auto& t : tris) centroids_.push_back((t[0] + t[1] + t[2]) / 3.0);
    nodes_.reserve(2 * tris.size());
    build(0, int(tris.size()));
    V lo = nodes_[0].lo.cwiseAbs(), hi = nodes_[0].hi.cwiseAbs();
    scale_ = std::max(1.0, lo.cwiseMax(hi).maxCoeff());
  }

  /// Every triangle whose distance to p is within rounding of the smallest; `seed` (a triangle
  /// index, or -1) is tried first so that a nearby previous answer bounds the search at once.
  void candidates(const V& p, int seed, std::vector<int>& out) const {
    // Both this distance and CGAL's projection round to within ~1e-15 of the coordinates' size:
    // any triangle within `slack` of the best found here may be CGAL's nearest.
    const double slack = 1e-9 * std::max(scale_, p.cwiseAbs().maxCoeff());
    double best = std::numeric_limits<double>::infinity(), bound = best;
    found_.clear();
    auto test = [&](int t) {
      const auto& tri = tris_[std::size_t(t)];
      const double d = squared_distance(p, tri[0], tri[1], tri[2]);
      if (d > bound) return;
      found_.push_back({d, t});
      if (d < best) best = d, bound = std::pow(std::sqrt(d) + slack, 2);
    };
    if (seed >= 0) test(seed);
    std::pair<int, double> stack[128];  // node, its box's squared distance; depth <= log2(n) + 1
    int top = 0;
    stack[top++] = {0, box_distance(p, nodes_[0])};
    while (top > 0) {
      const auto [index, box] = stack[--top];
      if (box > bound) continue;
      const Node& n = nodes_[std::size_t(index)];
      if (n.count > 0) {
        for (int k = n.first; k < n.first + n.count; ++k)
          if (order_[std::size_t(k)] != seed) test(order_[std::size_t(k)]);
        continue;
      }
      const int left = index + 1;
      const double dl = box_distance(p, nodes_[std::size_t(left)]), dr = box_distance(p, nodes_[std::size_t(n.right)]);
      if (dl <= dr) stack[top++] = {n.right, dr}, stack[top++] = {left, dl};  // the nearer child first
      else stack[top++] = {left, dl}, stack[top++] = {n.right, dr};
    }
    out.clear();
    for (const auto& [d, t] : found_)
      if (d <= bound) out.push_back(t);
  }

 private:
  static double box_distance(const V& p, const Node& n) {
    return (n.lo - p).cwiseMax(p - n.hi).cwiseMax(0.0).squaredNorm();
  }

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
  std::vector<V> centroids_;
  std::vector<Node> nodes_;
  double scale_ = 1.0;
  mutable std::vector<std::pair<double, int>> found_;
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
