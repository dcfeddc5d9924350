#include "mcscan/motion/farneback.h"

#include <algorithm>
#include <cmath>
#include <fmt/format.h>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

// The arithmetic types below (float where OpenCV uses float, double where it uses double, the same
// order of operations) are what makes the flows agree with cv::calcOpticalFlowFarneback to the bit.

namespace mcscan::motion {

void FarnebackSettings::validate() const {
  if (!(pyr_scale > 0 && pyr_scale < 1)) throw InvalidArgument("pyr_scale", "must be in (0, 1)");
  if (levels < 0) throw InvalidArgument("levels", "must be >= 0");
  if (winsize < 3) throw InvalidArgument("winsize", "must be >= 3");
  if (poly_n != 5 && poly_n != 7) throw InvalidArgument("poly_n", "must be 5 or 7");
  if (!(poly_sigma > 0)) throw InvalidArgument("poly_sigma", "must be > 0");
}

namespace {

constexpr int kMinLevelPx = 32;  // a level narrower or lower than this is not used

// The Gaussian applicability of the expansion and the four distinct entries of the inverse of its
// Gram matrix over the basis (1, x, y, x^2, y^2, xy) (Farnebäck 2003, §3, "normalized convolution").
struct Applicability {
  std::vector<float> g, xg, xxg;  // index k = offset k (symmetric)
  double ig11 = 0, ig03 = 0, ig33 = 0, ig55 = 0;
};

Applicability make_applicability(int n, double sigma) {
  std::vector<float> g(static_cast<std::size_t>(2 * n + 1));
  auto at = [&](int x) -> float& { return g[static_cast<std::size_t>(x + n)]; };
  double sum = 0;
  for (int x = -n; x <= n; ++x) {
    at(x) = static_cast<float>(std::exp(-x * x / (2 * sigma * sigma)));
    sum += at(x);
  }
  sum = 1. / sum;
  Applicability a;
  for (int x = -n; x <= n; ++x) at(x) = static_cast<float>(at(x) * sum);
  for (int k = 0; k <= n; ++k) {
    a.g.push_back(at(k));
    a.xg.push_back(static_cast<float>(k) * at(k));
    a.xxg.push_back(static_cast<float>(k * k) * at(k));
  }
  cv::Mat_<double> G = cv::Mat_<double>::zeros(6, 6);
  for (int y = -n; y <= n; ++y)
    for (int x = -n; x <= n; ++x) {
      const float gg = at(y) * at(x);
      const float fx = static_cast<float>(x), fy = static_cast<float>(y);
      G(0, 0) += gg;
      G(1, 1) += gg * fx * fx;
      G(3, 3) += gg * fx * fx * fx * fx;
      G(5, 5) += gg * fx * fx * fy * fy;
    }
  G(2, 2) = G(0, 3) = G(0, 4) = G(3, 0) = G(4, 0) = G(1, 1);
  G(4, 4) = G(3, 3);
  G(3, 4) = G(4, 3) = G(5, 5);
  const cv::Mat_<double> inv = G.inv(cv::DECOMP_CHOLESKY);
  a.ig11 = inv(1, 1);
  a.ig03 = inv(0, 3);
  a.ig33 = inv(3, 3);
  a.ig55 = inv(5, 5);
  return a;
}

// Rows [y0, y1) of the expansion of src (CV_32F) into dst (CV_32FC5): a separable correlation
// with g, x g, x^2 g (vertical pass in float, horizontal in double), borders replicated.
void expand_rows(const cv::Mat& src, cv::Mat& dst, const Applicability& a, int n, int y0, int y1) {
  const int w = src.cols, h = src.rows;
  std::vector<float> buf(static_cast<std::size_t>((w + 2 * n) * 3));
  float* row = buf.data() + 3 * n;  // per column: sums with g, y g, y^2 g
  for (int y = y0; y < y1; ++y) {
    const float* s = src.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      row[3 * x] = s[x] * a.g[0];
      row[3 * x + 1] = row[3 * x + 2] = 0.f;
    }
    for (int k = 1; k <= n; ++k) {
      const float g = a.g[k], xg = a.xg[k], xxg = a.xxg[k];
      const float* up = src.ptr<float>(std::max(y - k, 0));
      const float* dn = src.ptr<float>(std::min(y + k, h - 1));
      for (int x = 0; x < w; ++x) {
        const float p = up[x] + dn[x];
        row[3 * x] = row[3 * x] + g * p;
        row[3 * x + 1] = row[3 * x + 1] + xg * (dn[x] - up[x]);
        row[3 * x + 2] = row[3 * x + 2] + xxg * p;
      }
    }
    for (int x = 0; x < 3 * n; ++x) {  // replicate the first and last columns
      row[-1 - x] = row[2 - x];
      row[3 * w + x] = row[3 * w + x - 3];
    }
    float* d = dst.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      const float* c = row + 3 * x;
      double b1 = c[0] * a.g[0], b2 = 0, b3 = c[1] * a.g[0], b4 = 0, b5 = c[2] * a.g[0], b6 = 0;
      for (int k = 1; k <= n; ++k) {
        const float* r = c + 3 * k;
        const float* l = c - 3 * k;
        const double tg = r[0] + l[0];
        b1 += tg * a.g[k];
        b4 += tg * a.xxg[k];
        b2 += (r[0] - l[0]) * a.xg[k];
        b3 += (r[1] + l[1]) * a.g[k];
        b6 += (r[1] - l[1]) * a.xg[k];
        b5 += (r[2] + l[2]) * a.g[k];
      }
      d[5 * x] = static_cast<float>(b3 * a.ig11);                // b_y
      d[5 * x + 1] = static_cast<float>(b2 * a.ig11);            // b_x
      d[5 * x + 2] = static_cast<float>(b1 * a.ig03 + b5 * a.ig33);  // A_yy
      d[5 * x + 3] = static_cast<float>(b1 * a.ig03 + b4 * a.ig33);  // A_xx
      d[5 * x + 4] = static_cast<float>(b6 * a.ig55);            // A_xy (x 2)
    }
  }
}

// The displacement equations of every pixel (Farnebäck 2003, Eqs. 6-9): with A = (A1 + A2(x+d)) / 2
// and db = -(b2(x+d) - b1) / 2 + A d, M = (A^T A, A^T db), five floats (G11, G12, G22, h1, h2);
// a's coefficients at x, b's bilinearly at x + d; weights fall off over the 5 border pixels.
// Rows [y0, y1) of M (created by the caller): rows are independent.
void update_matrices(const cv::Mat& R0, const cv::Mat& R1, const cv::Mat& flow, cv::Mat& M, int y0, int y1) {
  constexpr int kBorder = 5;
  static const float border[kBorder] = {0.14f, 0.14f, 0.4472f, 0.4472f, 0.4472f};
  const int w = flow.cols, h = flow.rows;
  const float* r1 = R1.ptr<float>();
  const std::size_t step = R1.step / sizeof(float);
  for (int y = y0; y < y1; ++y) {
    const float* f = flow.ptr<float>(y);
    const float* r0 = R0.ptr<float>(y);
    float* m = M.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      const float dx = f[2 * x], dy = f[2 * x + 1];
      float fx = static_cast<float>(x) + dx, fy = static_cast<float>(y) + dy;
      const int x1 = cvFloor(fx), y1 = cvFloor(fy);
      fx -= static_cast<float>(x1);
      fy -= static_cast<float>(y1);
      const float* q = r0 + 5 * x;
      float r2, r3, r4, r5, r6;
      if (static_cast<unsigned>(x1) < static_cast<unsigned>(w - 1) && static_cast<unsigned>(y1) < static_cast<unsigned>(h - 1)) {
        const float* p = r1 + static_cast<std::size_t>(y1) * step + static_cast<std::size_t>(x1) * 5;
        const float a00 = (1.f - fx) * (1.f - fy), a01 = fx * (1.f - fy), a10 = (1.f - fx) * fy, a11 = fx * fy;
        r2 = a00 * p[0] + a01 * p[5] + a10 * p[step] + a11 * p[step + 5];
        r3 = a00 * p[1] + a01 * p[6] + a10 * p[step + 1] + a11 * p[step + 6];
        r4 = a00 * p[2] + a01 * p[7] + a10 * p[step + 2] + a11 * p[step + 7];
        r5 = a00 * p[3] + a01 * p[8] + a10 * p[step + 3] + a11 * p[step + 8];
        r6 = a00 * p[4] + a01 * p[9] + a10 * p[step + 4] + a11 * p[step + 9];
        r4 = (q[2] + r4) * 0.5f;
        r5 = (q[3] + r5) * 0.5f;
        r6 = (q[4] + r6) * 0.25f;
      } else {  // x + d outside b: a's quadratic term alone, no constraint from b
        r2 = r3 = 0.f;
        r4 = q[2];
        r5 = q[3];
        r6 = q[4] * 0.5f;
      }
      r2 = (q[0] - r2) * 0.5f;
      r3 = (q[1] - r3) * 0.5f;
      r2 += r4 * dy + r6 * dx;
      r3 += r6 * dy + r5 * dx;
      if (static_cast<unsigned>(x - kBorder) >= static_cast<unsigned>(w - 2 * kBorder) ||
          static_cast<unsigned>(y - kBorder) >= static_cast<unsigned>(h - 2 * kBorder)) {
        const float scale = (x < kBorder ? border[x] : 1.f) * (x >= w - kBorder ? border[w - x - 1] : 1.f) *
                            (y < kBorder ? border[y] : 1.f) * (y >= h - kBorder ? border[h - y - 1] : 1.f);
        r2 *= scale;
        r3 *= scale;
        r4 *= scale;
        r5 *= scale;
        r6 *= scale;
      }
      m[5 * x] = r4 * r4 + r6 * r6;
      m[5 * x + 1] = (r4 + r5) * r6;
      m[5 * x + 2] = r5 * r5 + r6 * r6;
      m[5 * x + 3] = r4 * r2 + r6 * r3;
      m[5 * x + 4] = r6 * r2 + r5 * r3;
    }
  }
}

// d = G^-1 h with G, h averaged over a winsize box (replicated borders; running sums in double,
// Farnebäck 2003 §4.1 with a box applicability), G regularised by 1e-3 on its determinant.
void update_flow(const cv::Mat& M, cv::Mat& flow, int winsize) {
  const int w = flow.cols, h = flow.rows, m = winsize / 2;
  const double scale = 1. / (winsize * winsize);
  std::vector<double> buf(static_cast<std::size_t>((w + 2 * m + 2) * 5));
  double* vsum = buf.data() + (m + 1) * 5;
  const float* s = M.ptr<float>();
  for (int x = 0; x < 5 * w; ++x) vsum[x] = s[x] * static_cast<float>(m + 2);
  for (int y = 1; y < m; ++y) {
    s = M.ptr<float>(std::min(y, h - 1));
    for (int x = 0; x < 5 * w; ++x) vsum[x] += s[x];
  }
  for (int y = 0; y < h; ++y) {
    const float* out = M.ptr<float>(std::max(y - m - 1, 0));
    const float* in = M.ptr<float>(std::min(y + m, h - 1));
    for (int x = 0; x < 5 * w; ++x) vsum[x] += in[x] - out[x];
    for (int x = 0; x < (m + 1) * 5; ++x) {
      vsum[-1 - x] = vsum[4 - x];
      vsum[5 * w + x] = vsum[5 * w + x - 5];
    }
    double acc[5];
    for (int c = 0; c < 5; ++c) {
      acc[c] = vsum[c] * (m + 2);
      for (int x = 1; x < m; ++x) acc[c] += vsum[5 * x + c];
    }
    float* f = flow.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      for (int c = 0; c < 5; ++c) acc[c] += vsum[5 * (x + m) + c] - vsum[5 * (x - m) - 5 + c];
      const double g11 = acc[0] * scale, g12 = acc[1] * scale, g22 = acc[2] * scale, h1 = acc[3] * scale,
                   h2 = acc[4] * scale;
      const double idet = 1. / (g11 * g22 - g12 * g12 + 1e-3);
      f[2 * x] = static_cast<float>((g11 * h2 - g12 * h1) * idet);
      f[2 * x + 1] = static_cast<float>((g22 * h1 - g12 * h2) * idet);
    }
  }
}

double level_scale(double pyr_scale, int k) {
  double s = 1;
  for (int i = 0; i < k; ++i) s *= pyr_scale;
  return s;
}

}  // namespace

void FarnebackPyramid::prepare(const cv::Mat& grey, const FarnebackSettings& s) {
  s.validate();
  if (grey.type() != CV_8UC1 || grey.cols < 3 || grey.rows < 3)
    throw InvalidArgument("image", fmt::format("Farneback flow needs an 8-bit grey image of at least 3x3 px (got {}x{}, "
                                               "{} channel(s), depth {})",
                                               grey.cols, grey.rows, grey.channels(), grey.depth()));
  s_ = s;
  size_ = grey.size();
  int top = 0;
  for (double scale = 1; top < s.levels; ++top) {
    scale *= s.pyr_scale;
    if (grey.cols * scale < kMinLevelPx || grey.rows * scale < kMinLevelPx) break;
  }
  image_.resize(static_cast<std::size_t>(top + 1));
  coef_.resize(image_.size());
  cv::Mat f, blurred;
  grey.convertTo(f, CV_32F);
  for (int k = 0; k <= top; ++k) {
    const double scale = level_scale(s.pyr_scale, k);
    const double sigma = (1. / scale - 1) * 0.5;
    const int ksize = std::max(cvRound(sigma * 5) | 1, 3);
    cv::GaussianBlur(f, blurred, cv::Size(ksize, ksize), sigma, sigma);
    const cv::Size sz(cvRound(grey.cols * scale), cvRound(grey.rows * scale));
    auto& im = image_[static_cast<std::size_t>(k)];
    cv::resize(blurred, im, sz, 0, 0, cv::INTER_LINEAR);
    coef_[static_cast<std::size_t>(k)].create(sz, CV_32FC(5));
  }
}

void FarnebackPyramid::expand(int part, int parts) {
  if (parts < 1 || part < 0 || part >= parts) throw InvalidArgument("part", fmt::format("{} of {}", part, parts));
  const Applicability a = make_applicability(s_.poly_n, s_.poly_sigma);
  for (std::size_t k = 0; k < image_.size(); ++k) {
    const int h = image_[k].rows;
    expand_rows(image_[k], coef_[k], a, s_.poly_n, h * part / parts, h * (part + 1) / parts);
  }
}

void FarnebackPyramid::expand_level(int level) { expand_level(level, 0, 1); }

void FarnebackPyramid::expand_level(int level, int part, int parts) {
  if (level < 0 || level >= levels()) throw InvalidArgument("level", fmt::format("{} of {} levels", level, levels()));
  if (parts < 1 || part < 0 || part >= parts) throw InvalidArgument("part", fmt::format("{} of {}", part, parts));
  const Applicability a = make_applicability(s_.poly_n, s_.poly_sigma);
  const auto k = static_cast<std::size_t>(level);
  const int h = image_[k].rows;
  expand_rows(image_[k], coef_[k], a, s_.poly_n, h * part / parts, h * (part + 1) / parts);
}

void FarnebackPyramid::build(const cv::Mat& grey, const FarnebackSettings& s) {
  prepare(grey, s);
  expand(0, 1);
}

void farneback_flow(const FarnebackPyramid& a, const FarnebackPyramid& b, cv::Mat& flow, int iterations,
                    bool use_initial_flow, const std::function<void(int)>& before_level, const BandRunner& bands) {
  constexpr int kBandRows = 12;  // rows per band of the displacement equations (shared work)
  if (a.levels() == 0 || a.size() != b.size() || a.levels() != b.levels() || a.settings().winsize != b.settings().winsize)
    throw InvalidArgument("pyramids", fmt::format("flow between pyramids of {}x{} ({} levels) and {}x{} ({} levels): "
                                                  "need the same size and settings",
                                                  a.size().width, a.size().height, a.levels(), b.size().width,
                                                  b.size().height, b.levels()));
  if (iterations < 1) throw InvalidArgument("iterations", "must be >= 1");
  if (use_initial_flow && (flow.type() != CV_32FC2 || flow.size() != a.size()))
    throw InvalidArgument("flow", fmt::format("initial flow is {}x{} type {}, expected {}x{} CV_32FC2", flow.cols, flow.rows,
                                              flow.type(), a.size().width, a.size().height));
  if (!use_initial_flow) flow.create(a.size(), CV_32FC2);
  const FarnebackSettings& s = a.settings();
  cv::Mat prev, M;
  for (int k = a.levels() - 1; k >= 0; --k) {
    if (before_level) before_level(k);
    const cv::Size sz = a.coefficients(k).size();
    cv::Mat f = k > 0 ? cv::Mat(sz, CV_32FC2) : flow;
    if (prev.empty()) {
      if (use_initial_flow) {
        cv::resize(flow, f, sz, 0, 0, cv::INTER_AREA);
        f *= level_scale(s.pyr_scale, k);
      } else {
        f.setTo(cv::Scalar::all(0));
      }
    } else {
      cv::resize(prev, f, sz, 0, 0, cv::INTER_LINEAR);
      f *= 1. / s.pyr_scale;
    }
    M.create(sz, CV_32FC(5));
    auto matrices = [&] {
      const cv::Mat &r0 = a.coefficients(k), &r1 = b.coefficients(k);
      if (!bands || sz.height < 2 * kBandRows) return update_matrices(r0, r1, f, M, 0, sz.height);
      const int n = sz.height / kBandRows;
      bands(n, [&](int i) { update_matrices(r0, r1, f, M, sz.height * i / n, sz.height * (i + 1) / n); });
    };
    matrices();
    for (int i = 0; i < iterations; ++i) {
      update_flow(M, f, s.winsize);
      if (i + 1 < iterations) matrices();
    }
    prev = f;
  }
}

}  // namespace mcscan::motion
