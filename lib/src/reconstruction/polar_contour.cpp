// Star-shaped active contour by dynamic programming over rays, and polygon band contrast
// (polar_contour.h).
#include "polar_contour.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <opencv2/imgproc.hpp>

namespace mcscan::reconstruction::detail {

namespace {

/// Rays without a prior radius (<= 0 or NaN) take the mean of the others, which is returned
/// (0 when no ray has one).
double fill_missing_radii(std::vector<double>& prior) {
  double mean_prior = 0, cnt = 0;
  for (double p : prior)
    if (p > 0) mean_prior += p, cnt += 1;
  if (cnt == 0) return 0.0;
  mean_prior /= cnt;
  for (double& p : prior)
    if (!(p > 0)) p = mean_prior;
  return mean_prior;
}

/// The polygon (vertices at 1/16 px) filled in a mask of `size` whose pixel (0, 0) is `origin`.
cv::Mat polygon_mask(const std::vector<cv::Point2d>& polygon, cv::Size size, cv::Point origin = {0, 0}) {
  constexpr int kShift = 4;
  std::vector<cv::Point> poly;
  for (const auto& p : polygon)
    poly.emplace_back(int(std::lround((p.x - origin.x) * (1 << kShift))), int(std::lround((p.y - origin.y) * (1 << kShift))));
  cv::Mat inside = cv::Mat::zeros(size, CV_8U);
  cv::fillPoly(inside, std::vector<std::vector<cv::Point>>{poly}, cv::Scalar(255), cv::LINE_8, kShift);
  return inside;
}

/// The prior radii of a ray contour with the missing ones filled; none when there are fewer than 8
/// rays or no ray has a prior.
struct RayPrior {
  std::vector<double> radii;
  double mean = 0;
};
std::optional<RayPrior> ray_prior(const std::vector<double>& prior_in) {
  if (prior_in.size() < 8) return std::nullopt;
  RayPrior p{prior_in, 0.0};
  p.mean = fill_missing_radii(p.radii);
  if (!(p.mean > 0)) return std::nullopt;
  return p;
}

/// The closed path r_0 .. r_{n-1} (r_k in [lo_k, hi_k], integers) maximising the sum of
/// score[k][r_k - lo_k], with |(r_{k+1} - shift_{k+1}) - (r_k - shift_k)| <= dmax_k (the last ray
/// joins the first). Empty when there is none.
std::vector<double> best_closed_path(const std::vector<int>& lo, const std::vector<int>& hi,
                                     const std::vector<std::vector<double>>& score, const std::vector<int>& dmax,
                                     const std::vector<int>& shift) {
  const int n = int(lo.size());
  constexpr double kNone = -std::numeric_limits<double>::infinity();
  std::vector<double> cur, nxt;
  std::vector<std::vector<int>> back(static_cast<std::size_t>(n));
  // For every radius of ray 0, the best path around; then the best start again with back pointers.
  auto run = [&](int r0, bool keep) {
    cur.assign(score[0].size(), kNone);
    cur[std::size_t(r0 - lo[0])] = score[0][std::size_t(r0 - lo[0])];
    for (int k = 1; k < n; ++k) {
      const std::size_t K = std::size_t(k), P = std::size_t(k - 1);
      const int d = dmax[P], off = shift[P] - shift[K];
      nxt.assign(score[K].size(), kNone);
      if (keep) back[K].assign(score[K].size(), -1);
      for (int i = 0; i < int(score[K].size()); ++i) {
        const int r = lo[K] + i;
        double best = kNone;
        int arg = -1;
        for (int rp = std::max(lo[P], r + off - d); rp <= std::min(hi[P], r + off + d); ++rp)
          if (cur[std::size_t(rp - lo[P])] > best) best = cur[std::size_t(rp - lo[P])], arg = rp;
        if (arg < 0) continue;
        nxt[std::size_t(i)] = best + score[K][std::size_t(i)];
        if (keep) back[K][std::size_t(i)] = arg;
      }
      std::swap(cur, nxt);
    }
    double best = kNone;
    int arg = -1;
    const std::size_t L = std::size_t(n - 1);
    const int off = shift[L] - shift[0];
    for (int r = std::max(lo[L], r0 + off - dmax[L]); r <= std::min(hi[L], r0 + off + dmax[L]); ++r)
      if (cur[std::size_t(r - lo[L])] > best) best = cur[std::size_t(r - lo[L])], arg = r;
    return std::make_pair(best, arg);
  };
  double best_total = kNone;
  int best_r0 = -1;
  for (int r0 = lo[0]; r0 <= hi[0]; ++r0) {
    const auto [v, last] = run(r0, false);
    if (last >= 0 && v > best_total) best_total = v, best_r0 = r0;
  }
  if (best_r0 < 0) return {};
  const auto [v, last] = run(best_r0, true);
  std::vector<double> r(static_cast<std::size_t>(n));
  int rk = last;
  for (int k = n - 1; k >= 1; --k) {
    r[std::size_t(k)] = rk;
    rk = back[std::size_t(k)][std::size_t(rk - lo[std::size_t(k)])];
  }
  r[0] = best_r0;
  return r;
}

}  // namespace

double BandContrast::cnr() const {
  return valid ? (mean_in - mean_out) / std::max(1e-6, std::sqrt(0.5 * (sd_in * sd_in + sd_out * sd_out))) : 0.0;
}

double BandContrast::evidence(bool bright) const { return (bright ? 1 : -1) * cnr() * std::sqrt(std::min(n_in, n_out)); }

BandContrast polygon_contrast(const cv::Mat& s, const cv::Mat& imaged, const std::vector<cv::Point2d>& polygon,
                              double band_px) {
  BandContrast c;
  if (polygon.size() < 3) return c;
  const int pad = int(std::ceil(band_px)) + 2;
  double x0 = 1e18, y0 = 1e18, x1 = -1e18, y1 = -1e18;
  for (const auto& p : polygon) x0 = std::min(x0, p.x), y0 = std::min(y0, p.y), x1 = std::max(x1, p.x), y1 = std::max(y1, p.y);
  const cv::Rect box = cv::Rect(int(std::floor(x0)) - pad, int(std::floor(y0)) - pad, int(std::ceil(x1 - x0)) + 2 * pad + 2,
                                int(std::ceil(y1 - y0)) + 2 * pad + 2);
  const cv::Rect roi = box & cv::Rect(0, 0, s.cols, s.rows);
  if (roi.area() == 0) return c;
  const cv::Mat inside = polygon_mask(polygon, box.size(), box.tl());
  const double area = cv::countNonZero(inside);
  if (area == 0) return c;
  const cv::Mat k = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * int(band_px) + 1, 2 * int(band_px) + 1));
  cv::Mat eroded, dilated;
  cv::erode(inside, eroded, k, cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::dilate(inside, dilated, k);
  // The parts of the box inside the image.
  const cv::Rect in_box(roi.x - box.x, roi.y - box.y, roi.width, roi.height);
  const cv::Mat im = imaged(roi), sv = s(roi);
  const cv::Mat inner = (inside(in_box) & ~eroded(in_box)) & im, outer = (dilated(in_box) & ~inside(in_box)) & im;
  c.unimaged = 1.0 - double(cv::countNonZero(inside(in_box) & im)) / area;
  c.n_in = cv::countNonZero(inner), c.n_out = cv::countNonZero(outer);
  if (c.n_in < 12 || c.n_out < 12) return c;
  cv::Scalar m, sd;
  cv::meanStdDev(sv, m, sd, inner);
  c.mean_in = m[0], c.sd_in = sd[0];
  cv::meanStdDev(sv, m, sd, outer);
  c.mean_out = m[0], c.sd_out = sd[0];
  c.valid = true;
  return c;
}

std::vector<double> polygon_radii(const std::vector<cv::Point2d>& polygon, cv::Point2d centre, int rays) {
  std::vector<double> r(std::size_t(rays), 0.0);
  for (int k = 0; k < rays; ++k) {
    const double th = 2 * CV_PI * k / rays, dx = std::cos(th), dy = std::sin(th);
    for (std::size_t i = 0; i < polygon.size(); ++i) {
      const cv::Point2d a = polygon[i] - centre, b = polygon[(i + 1) % polygon.size()] - centre, e = b - a;
      const double den = dx * e.y - dy * e.x;
      if (std::abs(den) < 1e-12) continue;
      const double t = (a.x * e.y - a.y * e.x) / den, u = (a.x * dy - a.y * dx) / den;
      if (t >= 0 && u >= 0 && u <= 1) r[std::size_t(k)] = std::max(r[std::size_t(k)], t);
    }
  }
  return r;
}

std::vector<cv::Point2d> polar_contour(const cv::Mat& s, const cv::Mat& imaged, cv::Point2d centre,
                                       const std::vector<double>& prior_in, double lo_frac, double hi_frac, bool bright,
                                       double band_px, double prior_weight) {
  const std::optional<RayPrior> rp = ray_prior(prior_in);
  if (!rp) return {};
  const int n = int(rp->radii.size());
  const std::vector<double>& prior = rp->radii;
  const int w = std::max(2, int(std::lround(band_px)));
  cv::Scalar gm, gsd;
  cv::meanStdDev(s, gm, gsd, imaged);
  const double spread = std::max(1e-3, gsd[0]);
  // Per ray: the radius range and the score of each radius.
  std::vector<int> lo(static_cast<std::size_t>(n)), hi(static_cast<std::size_t>(n));
  std::vector<std::vector<double>> score(static_cast<std::size_t>(n)), step(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) {
    const double th = 2 * CV_PI * k / n, dx = std::cos(th), dy = std::sin(th);
    const std::size_t K = std::size_t(k);
    lo[K] = std::max(w, int(std::floor(lo_frac * prior[K])));
    hi[K] = std::max(lo[K], int(std::ceil(hi_frac * prior[K])));
    const int tmax = hi[K] + w + 1;
    // Prefix sums of the imaged samples along the ray (bilinear in s, nearest in imaged).
    std::vector<double> sum(std::size_t(tmax + 1), 0.0), num(std::size_t(tmax + 1), 0.0);
    for (int t = 0; t < tmax; ++t) {
      const double x = centre.x + t * dx, y = centre.y + t * dy;
      double v = 0, ok = 0;
      const int xi = int(std::floor(x)), yi = int(std::floor(y));
      if (xi >= 0 && yi >= 0 && xi + 1 < s.cols && yi + 1 < s.rows &&
          imaged.at<uchar>(int(std::lround(y)), int(std::lround(x)))) {
        const double fx = x - xi, fy = y - yi;
        const float* r0 = s.ptr<float>(yi);
        const float* r1 = s.ptr<float>(yi + 1);
        v = (1 - fy) * ((1 - fx) * r0[xi] + fx * r0[xi + 1]) + fy * ((1 - fx) * r1[xi] + fx * r1[xi + 1]);
        ok = 1;
      }
      sum[std::size_t(t + 1)] = sum[std::size_t(t)] + v;
      num[std::size_t(t + 1)] = num[std::size_t(t)] + ok;
    }
    const int m = hi[K] - lo[K] + 1;
    score[K].assign(std::size_t(m), 0.0);
    step[K].assign(std::size_t(m), 0.0);
    for (int i = 0; i < m; ++i) {
      const int r = lo[K] + i;
      const double ni = num[std::size_t(r)] - num[std::size_t(r - w)], no = num[std::size_t(r + w)] - num[std::size_t(r)];
      double st = 0;
      if (ni >= 0.5 * w && no >= 0.5 * w) {
        const double mi = (sum[std::size_t(r)] - sum[std::size_t(r - w)]) / ni;
        const double mo = (sum[std::size_t(r + w)] - sum[std::size_t(r)]) / no;
        st = (bright ? mi - mo : mo - mi) / spread;
      }
      const double q = (r - prior[K]) / prior[K];
      step[K][std::size_t(i)] = st;
      score[K][std::size_t(i)] = st - prior_weight * q * q;
    }
  }
  // Largest radius change from ray k to k + 1: half the arc between them.
  std::vector<int> dmax(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k)
    dmax[std::size_t(k)] =
        std::max(1, int(std::lround(0.5 * CV_PI * (prior[std::size_t(k)] + prior[std::size_t((k + 1) % n)]) / n)));
  const std::vector<int> shift(static_cast<std::size_t>(n), 0);
  std::vector<double> r = best_closed_path(lo, hi, score, dmax, shift);
  if (r.empty()) return {};
  // Sub-pixel: a parabola through the step at r - 1, r, r + 1; then a [1 2 1] smoothing.
  for (int k = 0; k < n; ++k) {
    const std::size_t K = std::size_t(k);
    const int i = int(r[K]) - lo[K];
    if (i <= 0 || i + 1 >= int(step[K].size())) continue;
    const double a = step[K][std::size_t(i - 1)], b = step[K][std::size_t(i)], c = step[K][std::size_t(i + 1)];
    if (a - 2 * b + c < 0) r[K] += std::clamp(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5);
  }
  std::vector<double> sm(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k)
    sm[std::size_t(k)] = 0.25 * (r[std::size_t((k + n - 1) % n)] + 2 * r[std::size_t(k)] + r[std::size_t((k + 1) % n)]);
  std::vector<cv::Point2d> poly;
  poly.reserve(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) {
    const double th = 2 * CV_PI * k / n;
    poly.emplace_back(centre.x + sm[std::size_t(k)] * std::cos(th), centre.y + sm[std::size_t(k)] * std::sin(th));
  }
  return poly;
}

namespace {

/// Median and spread (1.4826 x the median absolute deviation) of `s` where `mask` is set: a
/// region's level that the other region's pixels (a dim margin left outside, a bright structure
/// in the ring) barely move.
void robust_level(std::vector<float>& v, double* level, double* spread, double q = 0.5) {
  auto median = [](std::vector<float>& a, double qq = 0.5) {
    const std::size_t i = std::min(a.size() - 1, std::size_t(qq * double(a.size())));
    std::nth_element(a.begin(), a.begin() + std::ptrdiff_t(i), a.end());
    return double(a[i]);
  };
  *level = median(v, q);
  for (float& x : v) x = std::abs(x - float(*level));
  *spread = std::max(0.5, 1.4826 * median(v));
}

void robust_level(const cv::Mat& s, const cv::Mat& mask, double* level, double* spread, double q = 0.5) {
  std::vector<float> v;
  for (int y = 0; y < s.rows; ++y) {
    const float* p = s.ptr<float>(y);
    const uchar* m = mask.ptr<uchar>(y);
    for (int x = 0; x < s.cols; ++x)
      if (m[x]) v.push_back(p[x]);
  }
  robust_level(v, level, spread, q);
}

/// Levels of `s` over the imaged pixels inside the polygon and in a ring of `ring_px` outside it.
bool region_means(const cv::Mat& s, const cv::Mat& imaged, const std::vector<cv::Point2d>& polygon, double ring_px,
                  bool bright, double outer_quantile, double* c_in, double* c_out, double* sd_in, double* sd_out) {
  const cv::Mat inside = polygon_mask(polygon, s.size());
  const int rp = std::max(1, int(std::lround(ring_px)));
  cv::Mat grown;
  cv::dilate(inside, grown, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * rp + 1, 2 * rp + 1)));
  const cv::Mat in = inside & imaged, out = (grown & ~inside) & imaged;
  if (cv::countNonZero(in) < 12 || cv::countNonZero(out) < 12) return false;
  robust_level(s, in, c_in, sd_in);
  robust_level(s, out, c_out, sd_out, bright ? outer_quantile : 1 - outer_quantile);
  return true;
}

}  // namespace

std::vector<cv::Point2d> region_contour(const cv::Mat& s, const cv::Mat& imaged, cv::Point2d centre,
                                        const std::vector<double>& prior_in, bool bright, double band_px,
                                        const RegionContourOptions& opt, RegionContourStats* stats) {
  const std::optional<RayPrior> rp = ray_prior(prior_in);
  if (!rp) return {};
  const int n = int(rp->radii.size());
  const std::vector<double>& prior = rp->radii;
  const double mean_prior = rp->mean;
  const int w = std::max(2, int(std::lround(band_px)));
  const double sgn = bright ? 1.0 : -1.0;
  // Samples along each ray (bilinear in s, nearest in imaged), once.
  std::vector<int> lo(static_cast<std::size_t>(n)), hi(static_cast<std::size_t>(n)), shift(static_cast<std::size_t>(n));
  std::vector<std::vector<double>> val(static_cast<std::size_t>(n));
  std::vector<std::vector<char>> ok(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) {
    const std::size_t K = std::size_t(k);
    const double th = 2 * CV_PI * k / n, dx = std::cos(th), dy = std::sin(th);
    lo[K] = std::max(w, int(std::floor(opt.lo_frac * prior[K])));
    hi[K] = std::max(lo[K], int(std::ceil(opt.hi_frac * prior[K])));
    shift[K] = int(std::lround(prior[K]));
    const int tmax = hi[K] + w + 1;
    val[K].assign(std::size_t(tmax), 0.0);
    ok[K].assign(std::size_t(tmax), 0);
    for (int t = 0; t < tmax; ++t) {
      const double x = centre.x + t * dx, y = centre.y + t * dy;
      const int xi = int(std::floor(x)), yi = int(std::floor(y));
      if (xi < 0 || yi < 0 || xi + 1 >= s.cols || yi + 1 >= s.rows || !imaged.at<uchar>(int(std::lround(y)), int(std::lround(x))))
        continue;
      const double fx = x - xi, fy = y - yi;
      const float* r0 = s.ptr<float>(yi);
      const float* r1 = s.ptr<float>(yi + 1);
      val[K][std::size_t(t)] = (1 - fy) * ((1 - fx) * r0[xi] + fx * r0[xi + 1]) + fy * ((1 - fx) * r1[xi] + fx * r1[xi + 1]);
      ok[K][std::size_t(t)] = 1;
    }
  }
  // Neighbouring rays: their deviations from the prior differ by at most half the arc between them.
  std::vector<int> dmax(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k)
    dmax[std::size_t(k)] =
        std::max(1, int(std::lround(0.5 * CV_PI * (prior[std::size_t(k)] + prior[std::size_t((k + 1) % n)]) / n)));
  auto polygon_of = [&](const std::vector<double>& r) {
    std::vector<cv::Point2d> poly;
    for (int k = 0; k < n; ++k) {
      const double th = 2 * CV_PI * k / n;
      poly.emplace_back(centre.x + r[std::size_t(k)] * std::cos(th), centre.y + r[std::size_t(k)] * std::sin(th));
    }
    return poly;
  };
  std::vector<cv::Point2d> poly = polygon_of(prior);
  std::vector<cv::Point2d> result;
  std::vector<std::vector<double>> score(static_cast<std::size_t>(n));
  for (int it = 0; it < opt.iterations; ++it) {
    double c_in = 0, c_out = 0, sd_in = 0, sd_out = 0;
    if (!region_means(s, imaged, poly, opt.ring_frac * mean_prior, bright, opt.outer_quantile, &c_in, &c_out, &sd_in, &sd_out))
      break;
    const double contrast = sgn * (c_in - c_out);
    if (!(contrast > 1e-3)) break;  // no region of this polarity
    // The level as many standard deviations from both means (a heterogeneous inside and a uniform
    // outside: closer to the outside's).
    const double tau = (c_in * sd_out + c_out * sd_in) / std::max(1e-6, sd_in + sd_out);
    if (stats) *stats = RegionContourStats{c_in, c_out, sd_in, sd_out, tau};
    for (int k = 0; k < n; ++k) {
      const std::size_t K = std::size_t(k);
      const auto& v = val[K];
      const auto& o = ok[K];
      // g(t): the region term per sample (+-0.5 for the two means), weighted by the polar Jacobian.
      double region = 0;
      const double lk = tau, ck = contrast;
      auto g = [&](int t) {
        return (o[std::size_t(t)] ? std::clamp(sgn * (v[std::size_t(t)] - lk) / ck, -1.0, 1.0) : -0.5) * t / mean_prior;
      };
      for (int t = 0; t < lo[K]; ++t) region += g(t);
      const int m = hi[K] - lo[K] + 1;
      score[K].assign(std::size_t(m), 0.0);
      for (int i = 0; i < m; ++i) {
        const int r = lo[K] + i;
        double si = 0, ni = 0, so = 0, no = 0;
        for (int t = r - w; t < r; ++t)
          if (o[std::size_t(t)]) si += v[std::size_t(t)], ni += 1;
        for (int t = r; t < r + w; ++t)
          if (o[std::size_t(t)]) so += v[std::size_t(t)], no += 1;
        const double step = ni >= 0.5 * w && no >= 0.5 * w ? sgn * (si / ni - so / no) / ck : 0.0;
        const double q = (r - prior[K]) / prior[K];
        score[K][std::size_t(i)] = region / w + opt.edge_weight * step - opt.prior_weight * q * q;
        region += g(r);
      }
    }
    const std::vector<double> r = best_closed_path(lo, hi, score, dmax, shift);
    if (r.empty()) break;
    std::vector<double> sm(static_cast<std::size_t>(n));
    for (int k = 0; k < n; ++k)
      sm[std::size_t(k)] = 0.25 * (r[std::size_t((k + n - 1) % n)] + 2 * r[std::size_t(k)] + r[std::size_t((k + 1) % n)]);
    poly = result = polygon_of(sm);
  }
  return result;
}

double region_functional(const cv::Mat& s, const cv::Mat& imaged, const std::vector<cv::Point2d>& polygon, bool bright,
                         double level, double contrast) {
  if (polygon.size() < 3 || !(contrast > 0)) return 0.0;
  const cv::Mat inside = polygon_mask(polygon, s.size());
  const double sgn = bright ? 1.0 : -1.0;
  double sum = 0;
  for (int y = 0; y < s.rows; ++y) {
    const uchar* in = inside.ptr<uchar>(y);
    const uchar* im = imaged.ptr<uchar>(y);
    const float* v = s.ptr<float>(y);
    for (int x = 0; x < s.cols; ++x)
      if (in[x]) sum += im[x] ? std::clamp(sgn * (v[x] - level) / contrast, -1.0, 1.0) : -0.5;
  }
  return sum;
}

}  // namespace mcscan::reconstruction::detail
