#include "mcscan/sim/stereo_renderer.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <atomic>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>  // flags only; codecs via mcscan/io/media.h
#include <opencv2/imgproc.hpp>
#include <vector>

#if defined(__x86_64__) && defined(__GNUC__)
#define MCSCAN_SIM_AVX2 1
#include <immintrin.h>
#endif

#include "mcscan/core/error.h"
#include "mcscan/io/media.h"
#include "rng.h"
#include "row_pool.h"

namespace mcscan::sim {

using detail::mix_seed;
using detail::Rng;
using detail::splitmix64;

// ---------------------------------------------------------------- endoscope

void EndoscopeOptions::validate() const {
  if (width < 64 || width > 8192) throw InvalidArgument("width", "must be in [64, 8192] px");
  if (height < 64 || height > 8192) throw InvalidArgument("height", "must be in [64, 8192] px");
  if (!std::isfinite(focal_px) || focal_px < 50 || focal_px > 20000)
    throw InvalidArgument("focal_px", "must be in [50, 20000] px");
  if (!std::isfinite(baseline_mm) || baseline_mm <= 0.5 || baseline_mm > 100)
    throw InvalidArgument("baseline_mm", "must be in (0.5, 100] mm");
  if (!std::isfinite(k1) || std::abs(k1) > 0.5) throw InvalidArgument("k1", "must be in [-0.5, 0.5]");
  if (!std::isfinite(k2) || std::abs(k2) > 0.5) throw InvalidArgument("k2", "must be in [-0.5, 0.5]");
}

io::StereoCalibration make_endoscope_calibration(const EndoscopeOptions& o) {
  o.validate();
  Rng rng(mix_seed(o.seed, 101));
  io::StereoCalibration c;
  c.image_size = cv::Size(o.width, o.height);
  auto intrinsics = [&]() {
    const double f = o.focal_px * (1.0 + rng.uniform(-0.01, 0.01));
    const double fy = f * (1.0 + rng.uniform(-0.003, 0.003));
    const double cx = 0.5 * (o.width - 1) + rng.uniform(-0.01, 0.01) * o.width;
    const double cy = 0.5 * (o.height - 1) + rng.uniform(-0.01, 0.01) * o.height;
    return cv::Mat((cv::Mat_<double>(3, 3) << f, 0, cx, 0, fy, cy, 0, 0, 1));
  };
  auto distortion = [&]() {
    return cv::Mat((cv::Mat_<double>(1, 5) << o.k1 + rng.uniform(-0.01, 0.01), o.k2 + rng.uniform(-0.01, 0.01),
                    rng.uniform(-3e-4, 3e-4), rng.uniform(-3e-4, 3e-4), 0.0));
  };
  c.M1 = intrinsics();
  c.D1 = distortion();
  c.M2 = intrinsics();
  c.D2 = distortion();
  // Right camera: slightly converged and rolled; centre about baseline_mm to the right.
  const double deg = M_PI / 180.0;
  cv::Mat rvec = (cv::Mat_<double>(3, 1) << rng.uniform(-0.3, 0.3) * deg, rng.uniform(-0.8, -0.2) * deg,
                  rng.uniform(-0.3, 0.3) * deg);
  cv::Rodrigues(rvec, c.R);
  cv::Mat centre = (cv::Mat_<double>(3, 1) << o.baseline_mm, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05));
  centre *= o.baseline_mm / cv::norm(centre);
  c.T = -c.R * centre;  // p_right = R p_left + T, right centre at `centre` in the left frame
  c.compute_rectification(0.0);
  c.validate();
  return c;
}

void RenderOptions::validate() const {
  if (!std::isfinite(noise_sigma) || noise_sigma > 64) throw InvalidArgument("noise_sigma", "must be <= 64");
  if (!std::isfinite(texel_mm) || texel_mm < 0.02 || texel_mm > 0.5)
    throw InvalidArgument("texel_mm", "must be in [0.02, 0.5] mm");
  if (!std::isfinite(exposure) || exposure <= 0 || exposure > 10)
    throw InvalidArgument("exposure", "must be in (0, 10]");
  if (threads < 1 || threads > 64) throw InvalidArgument("threads", "must be in [1, 64]");
}

// ---------------------------------------------------------------- renderer

namespace {

struct GeoTexel {
  float h, hx, hy;  // height and gradient
  float w, wx, wy;  // deformation weight and gradient
};

// Approximately standard normal from 64 random bits (Irwin-Hall sum of four 16-bit uniforms).
inline float fast_normal(std::uint64_t r) {
  const std::uint32_t a = static_cast<std::uint32_t>(r & 0xFFFF) + static_cast<std::uint32_t>((r >> 16) & 0xFFFF) +
                          static_cast<std::uint32_t>((r >> 32) & 0xFFFF) + static_cast<std::uint32_t>(r >> 48);
  return (static_cast<float>(a) - 131070.0f) * (1.0f / 37837.2f);
}

// Approximately standard normal from 21 random bits (Irwin-Hall sum of three 7-bit uniforms):
// three per 64-bit draw, for the three colour channels.
inline float fast_normal21(std::uint32_t r) {
  const std::uint32_t a = (r & 127u) + ((r >> 7) & 127u) + ((r >> 14) & 127u);
  return (static_cast<float>(a) - 190.5f) * (1.0f / 63.9980f);
}

// x^n for a positive integer n by repeated squaring (Blinn-Phong exponent).
inline float int_pow(float x, int n) {
  float r = 1.0f;
  while (n > 0) {
    if (n & 1) r *= x;
    x *= x;
    n >>= 1;
  }
  return r;
}

}  // namespace

struct StereoRenderer::Impl {
  const Scene& scene;
  io::StereoCalibration calib;
  RenderOptions options;
  float noise_sigma = 0;
  bool always_march = false;
  bool use_avx2 = false;  // the 8-pixel kernel (same bytes as the scalar path), if the CPU has it
  OverlayFn overlay;
  ClippedOverlayFn clipped_overlay;  // the overlay that can draw a part of the image (complete())
  RenderStats stats;
  std::unique_ptr<detail::RowPool> pool;

  // Baked surface in S: geometry on a grid of geo_texel (smooth: bilinear error ~1e-3 mm) and
  // reflectance on a finer grid of texel (the texture), both from (x0, y0).
  double x0 = 0, y0 = 0, texel = 0.1, geo_texel = 0.25;
  int nx = 0, ny = 0, gnx = 0, gny = 0;
  std::vector<GeoTexel> geo;
  std::vector<float> geo4;  // h, hx, hy, 0 per texel (the kernel's texels without deformation)
  std::vector<std::uint8_t> colour;  // 3 per texel, BGR reflectance (albedo * tint) * 255

  struct Grid {
    const GeoTexel* geo = nullptr;
    const std::uint8_t* colour = nullptr;
    int nx = 0, gnx = 0;
    float x0f = 0, y0f = 0, inv_texel = 10.0f, inv_geo = 4.0f, fx_max = 0, fy_max = 0, gx_max = 0, gy_max = 0;
  // H, dH/dx, dH/dy of the (deformed) surface at (x, y) by bilinear interpolation.
  __attribute__((always_inline)) inline void sample(float x, float y, float defo, float* H, float* Hx, float* Hy) const {
    float fx = (x - x0f) * inv_geo, fy = (y - y0f) * inv_geo;
    fx = std::clamp(fx, 0.0f, gx_max);
    fy = std::clamp(fy, 0.0f, gy_max);
    const int ix = static_cast<int>(fx), iy = static_cast<int>(fy);
    const float ax = fx - ix, ay = fy - iy;
    const GeoTexel* t00 = &geo[static_cast<std::size_t>(iy) * gnx + ix];
    const GeoTexel* t10 = t00 + 1;
    const GeoTexel* t01 = t00 + gnx;
    const GeoTexel* t11 = t01 + 1;
    const float w00 = (1 - ax) * (1 - ay), w10 = ax * (1 - ay), w01 = (1 - ax) * ay, w11 = ax * ay;
    *H = w00 * t00->h + w10 * t10->h + w01 * t01->h + w11 * t11->h;
    *Hx = w00 * t00->hx + w10 * t10->hx + w01 * t01->hx + w11 * t11->hx;
    *Hy = w00 * t00->hy + w10 * t10->hy + w01 * t01->hy + w11 * t11->hy;
    if (defo != 0.0f) {
      *H += defo * (w00 * t00->w + w10 * t10->w + w01 * t01->w + w11 * t11->w);
      *Hx += defo * (w00 * t00->wx + w10 * t10->wx + w01 * t01->wx + w11 * t11->wx);
      *Hy += defo * (w00 * t00->wy + w10 * t10->wy + w01 * t01->wy + w11 * t11->wy);
    }
    if (ind_on) indent(x, y, H, Hx, Hy);
  }

  // The pressed probe face (indentation.h, indented_height in float): min(H, plane + wall).
  bool ind_on = false;
  float ind_o[3] = {0, 0, 0}, ind_gp[2] = {0, 0}, ind_r0[3] = {1, 0, 0}, ind_r1[3] = {0, 1, 0};
  float ind_hw = 1, ind_hl = 1, ind_rr = 1, ind_k = 1;
  __attribute__((always_inline)) inline void indent(float x, float y, float* H, float* Hx, float* Hy) const {
    const float rx = x - ind_o[0], ry = y - ind_o[1];
    const float rz = ind_gp[0] * rx + ind_gp[1] * ry;  // zp - o.z
    const float zp = ind_o[2] + rz;
    if (zp >= *H) return;
    const float qx = ind_r0[0] * rx + ind_r0[1] * ry + ind_r0[2] * rz;
    const float qy = ind_r1[0] * rx + ind_r1[1] * ry + ind_r1[2] * rz;
    const float ex = std::max(0.0f, std::abs(qx) - ind_hw), ey = std::max(0.0f, std::abs(qy) - ind_hl);
    const float d = std::sqrt(ex * ex + ey * ey);
    const float wall = ind_k * (d < ind_rr ? 0.5f * d * d / ind_rr : d - 0.5f * ind_rr);
    if (zp + wall >= *H) return;
    *H = zp + wall;
    float gx = ind_gp[0], gy = ind_gp[1];
    if (d > 0) {
      const float slope = ind_k * (d < ind_rr ? d / ind_rr : 1.0f);
      const float sx = qx < 0 ? -ex : ex, sy = qy < 0 ? -ey : ey;
      gx += slope * (sx * (ind_r0[0] + ind_r0[2] * ind_gp[0]) + sy * (ind_r1[0] + ind_r1[2] * ind_gp[0])) / d;
      gy += slope * (sx * (ind_r0[1] + ind_r0[2] * ind_gp[1]) + sy * (ind_r1[1] + ind_r1[2] * ind_gp[1])) / d;
    }
    *Hx = gx;
    *Hy = gy;
  }

  __attribute__((always_inline)) inline void sample_colour(float x, float y, float* bgr) const {
    float fx = (x - x0f) * inv_texel, fy = (y - y0f) * inv_texel;
    fx = std::clamp(fx, 0.0f, fx_max);
    fy = std::clamp(fy, 0.0f, fy_max);
    const int ix = static_cast<int>(fx), iy = static_cast<int>(fy);
    const float ax = fx - ix, ay = fy - iy;
    const std::uint8_t* c00 = &colour[3 * (static_cast<std::size_t>(iy) * nx + ix)];
    const std::uint8_t* c10 = c00 + 3;
    const std::uint8_t* c01 = c00 + 3 * nx;
    const std::uint8_t* c11 = c01 + 3;
    // Fixed-point bilinear weights (8 fractional bits each).
    const int wx = static_cast<int>(ax * 256.0f), wy = static_cast<int>(ay * 256.0f);
    const int vx = 256 - wx, vy = 256 - wy;
    const float k = 1.0f / (255.0f * 65536.0f);
    for (int c = 0; c < 3; ++c)
      bgr[c] = static_cast<float>((c00[c] * vx + c10[c] * wx) * vy + (c01[c] * vx + c11[c] * wx) * wy) * k;
  }

  } grid;

  Eigen::Matrix3d surface_from_cam_rot;  // constant: the motion is a pure translation
  Eigen::Vector3d t_ref;                 // cam_from_surface_ref translation
  Eigen::Vector3d dir_cam;               // motion direction in C
  Eigen::Vector3f motion_s;              // the eyes' motion in S per mm of breathing offset (-dir in S)
  Eigen::Vector3d light_cam;             // light at the endoscope tip (between the eyes)
  double lipschitz = 1.0;                // bound of |grad H| (rigorous step for marching)
  double base_lipschitz = 1.0;           // of the free surface (lipschitz without an indenter)
  IndenterFn indenter;                   // the pressed probe (none: the free surface)
  int ind_v0[2] = {0, 0}, ind_v1[2] = {0, 0};  // per eye: rows the indentation can reach
  double risk_margin_mm = 1.0;           // f clearance below which a ray is marched every frame
  double max_height = 0.0;

  struct Eye {
    Eigen::Vector3d centre_cam;
    std::vector<float> dx, dy, dz;  // unit ray directions in S
    std::vector<float> zfac;        // z component of the unit ray in the eye's camera
    std::vector<float> hint;        // previous ray parameter (mm along the ray)
    std::vector<float> sens;        // d(ray parameter)/d(offset) at the previous hit (motion prediction)
    float last_offset = 0;          // the breathing offset of the previous render (mm)
    std::vector<std::uint8_t> risky;
    bool hints_valid = false;
    cv::Mat depth;
    cv::Rect region;    // what set_region asked (16-px aligned; empty: the whole image)
    cv::Rect rendered;  // the pixels of the last render (their hints are current)
    // set_shade_rects: the pixels to shade (16-px aligned); shade_all: every pixel.
    bool shade_all = true;
    std::vector<cv::Rect> shade;
    // The last render: whether it shaded every pixel, and else its shaded rects and its constants
    // (complete() shades the rest as the render would have).
    bool shaded_all = true;
    std::vector<cv::Rect> shaded;
    std::vector<float> s_shade;  // per pixel traced only: the ray parameter its normal was sampled at
    Eigen::Vector3f last_o = Eigen::Vector3f::Zero(), last_light = Eigen::Vector3f::Zero();
    float last_defo = 0;
    std::uint64_t last_noise_key = 0;
    double last_t_frames = 0;
    bool completable = false;  // the last render's image can still be completed
  } eyes[2];
  // The pixels this eye renders: its region, or the whole image.
  cv::Rect region_of(int e) const {
    return eyes[e].region.empty() ? cv::Rect(cv::Point(0, 0), calib.image_size) : eyes[e].region;
  }

  Impl(const Scene& s, const io::StereoCalibration& c, const RenderOptions& o) : scene(s), calib(c), options(o) {}

  // Sampling through a local copy of `grid` (see render_eye): lets the compiler keep it in
  // registers across the byte stores of the image.
  void sample(float x, float y, float defo, float* H, float* Hx, float* Hy) const { grid.sample(x, y, defo, H, Hx, Hy); }

  void setup();
  void bake(double xa, double xb, double ya, double yb);
  // Full ray march from above the surface; returns the ray parameter (NaN: no hit) and whether
  // the ray is risky (passes close over the surface before the hit, or hits at a grazing angle).
  float march(const Eigen::Vector3f& o, float dx, float dy, float dz, float defo, bool* risky) const;
  // One eye's per-frame constants (render_eye) and a band of its rows [v0, v1) (render_rows).
  struct EyeFrame {
    int e = 0;
    Eigen::Vector3f o, light;
    float defo = 0;
    float offset = 0, doff = 0;  // the breathing offset and its change since this eye's last render (mm)
    bool full = false;
    cv::Rect region;  // the pixels rendered (the rest: black, depth NaN)
    const std::vector<cv::Rect>* shade = nullptr;  // the blocks shaded (nullptr: all; the rest traced only)
    std::uint64_t noise_key = 0;
    cv::Mat* out = nullptr;
    std::atomic<std::size_t> marched{0}, newton{0}, simd{0}, samples{0};
  };
  void begin_eye(EyeFrame& f, int e, double t_frames, float offset, float defo, cv::Mat& out);
  void render_rows(EyeFrame& f, int v0, int v1);
  // Row v in blocks of 8 pixels with AVX2 (no FMA: the same IEEE operations in the same order
  // as the scalar path, hence the same bytes); returns the pixels done (the rest: scalar).
  // Pixels [u_begin, u_end) of the row, u_begin a multiple of 8.
  // complete: shade the blocks a render outside f.shade traced only (from the stored hits).
  int row_avx2(EyeFrame& f, int v, int u_begin, int u_end, std::uint8_t* row, float* drow, std::size_t* n_newton,
               std::size_t* n_marched, std::size_t* n_samples, bool complete = false);
  static bool shaded_block(const std::vector<cv::Rect>* shade, int v, int u0) {
    if (!shade) return true;
    for (const cv::Rect& r : *shade)
      if (v >= r.y && v < r.y + r.height && u0 >= r.x && u0 < r.x + r.width) return true;
    return false;
  }
  // Whether a render may leave pixels traced only (else it shades all): the 8-pixel kernel, no
  // whole-image nuisance after the render, an overlay that can draw parts.
  bool partial_shading_ok() const {
    const SceneOptions& so = scene.options();
    return use_avx2 && !always_march && so.motion_blur == 0 && so.jpeg_quality == 0 && so.illumination_drift == 0 &&
           (!overlay || clipped_overlay);
  }
  void complete_eye(int e, cv::Mat& image);
  void end_eye(EyeFrame& f);
  // Renders the given eyes (0, 1 or both) at t, the rows of all in bands over the pool.
  void render_eyes(std::initializer_list<int> which, double t_frames, cv::Mat* outs[2]);
  // The indenter at t into `grid` and the rows it can reach per eye (none: off).
  void setup_indent(double t_frames);
  // A frame with the scene's nuisances: motion blur (mean of sub-frames), then the overlay,
  // illumination drift and JPEG compression.
  void render_frame(std::initializer_list<int> which, double t_frames, cv::Mat* outs[2]);
};

StereoRenderer::StereoRenderer(const Scene& scene, const io::StereoCalibration& calibration,
                               const RenderOptions& options)
    : impl_(std::make_unique<Impl>(scene, calibration, options)) {
  options.validate();
  calibration.validate();
  impl_->setup();
  impl_->pool = std::make_unique<detail::RowPool>(options.threads);
#ifdef MCSCAN_SIM_AVX2
  impl_->use_avx2 = __builtin_cpu_supports("avx2");
#endif
}

StereoRenderer::~StereoRenderer() = default;

void StereoRenderer::Impl::setup() {
  noise_sigma = static_cast<float>(options.noise_sigma >= 0 ? options.noise_sigma : scene.options().image_noise_sigma);
  texel = options.texel_mm;
  const Eigen::Isometry3d& ref = scene.cam_from_surface_ref();
  surface_from_cam_rot = ref.linear().transpose();
  t_ref = ref.translation();
  dir_cam = scene.direction_in_cam();
  motion_s = (-(surface_from_cam_rot * dir_cam)).cast<float>();

  cv::Mat Rm = calib.R, Tm = calib.T;
  Eigen::Matrix3d R;
  Eigen::Vector3d T;
  for (int i = 0; i < 3; ++i) {
    T(i) = Tm.at<double>(i, 0);
    for (int j = 0; j < 3; ++j) R(i, j) = Rm.at<double>(i, j);
  }
  eyes[0].centre_cam = Eigen::Vector3d::Zero();
  eyes[1].centre_cam = -R.transpose() * T;
  light_cam = 0.5 * (eyes[0].centre_cam + eyes[1].centre_cam);

  // Per-pixel rays: undistort each (distorted) pixel centre to its normalised ray.
  const int w = calib.image_size.width, h = calib.image_size.height;
  std::vector<cv::Point2f> pix;
  pix.reserve(static_cast<std::size_t>(w) * h);
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) pix.emplace_back(static_cast<float>(u), static_cast<float>(v));
  const bool traced = scene.options().trace_driven();
  const double motion_extent = traced ? scene.max_excursion_mm()
                                      : scene.truth().b_mm * (scene.options().amplitude_jitter > 0 ? 2.0 : 1.0);
  double bx0 = 1e9, bx1 = -1e9, by0 = 1e9, by1 = -1e9;
  for (int e = 0; e < 2; ++e) {
    Eye& eye = eyes[e];
    const cv::Mat& M = e == 0 ? calib.M1 : calib.M2;
    const cv::Mat& D = e == 0 ? calib.D1 : calib.D2;
    std::vector<cv::Point2f> und;
    cv::undistortPoints(pix, und, M, D, cv::noArray(), cv::noArray(),
                        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-12));
    const Eigen::Matrix3d cam_from_eye = e == 0 ? Eigen::Matrix3d::Identity() : Eigen::Matrix3d(R.transpose());
    const std::size_t n = und.size();
    eye.dx.resize(n);
    eye.dy.resize(n);
    eye.dz.resize(n);
    eye.zfac.resize(n);
    eye.hint.assign(n, std::numeric_limits<float>::quiet_NaN());
    eye.sens.assign(n, 0.0f);
    eye.risky.assign(n, 0);
    eye.s_shade.assign(n, 0.0f);
    eye.depth.create(h, w, CV_32F);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d d_eye = Eigen::Vector3d(und[i].x, und[i].y, 1.0).normalized();
      const Eigen::Vector3d d_s = surface_from_cam_rot * (cam_from_eye * d_eye);
      eye.dx[i] = static_cast<float>(d_s.x());
      eye.dy[i] = static_cast<float>(d_s.y());
      eye.dz[i] = static_cast<float>(d_s.z());
      eye.zfac[i] = static_cast<float>(d_eye.z());
      // Extent of the baked grid: where rays meet the tray plane, at both ends of the motion.
      if (d_s.z() < -1e-3) {
        for (double off : {traced ? motion_extent : 0.0, -motion_extent}) {
          const Eigen::Vector3d o = surface_from_cam_rot * (eye.centre_cam - t_ref - off * dir_cam);
          const double s = (scene.tray_height_mm() - 1.0 - o.z()) / d_s.z();
          const Eigen::Vector3d p = o + s * d_s;
          bx0 = std::min(bx0, p.x());
          bx1 = std::max(bx1, p.x());
          by0 = std::min(by0, p.y());
          by1 = std::max(by1, p.y());
        }
      }
    }
  }
  const double limit = 200.0;  // rays close to horizontal: cap the grid (clamped beyond)
  bake(std::max(bx0 - 2.0, -limit), std::min(bx1 + 2.0, limit), std::max(by0 - 2.0, -limit),
       std::min(by1 + 2.0, limit));

  lipschitz = base_lipschitz = scene.max_slope() * 1.05 + 0.02;
  max_height = scene.max_height_mm() + 0.5;
  // The surface moves by at most motion_extent (+ deformation) between any two frames; the ray's
  // f = z_ray - H changes by at most (1 + L) per mm of motion. Twice that plus 0.5 mm.
  risk_margin_mm = 2.0 * (1.0 + lipschitz) * (motion_extent + 2.0 * scene.options().deformation_mm) + 0.5;
}

void StereoRenderer::Impl::bake(double xa, double xb, double ya, double yb) {
  x0 = xa;
  y0 = ya;
  geo_texel = std::max(texel, 0.25);
  nx = static_cast<int>(std::ceil((xb - xa) / texel)) + 2;
  ny = static_cast<int>(std::ceil((yb - ya) / texel)) + 2;
  gnx = static_cast<int>(std::ceil((xb - xa) / geo_texel)) + 2;
  gny = static_cast<int>(std::ceil((yb - ya) / geo_texel)) + 2;
  grid.nx = nx;
  grid.gnx = gnx;
  grid.x0f = static_cast<float>(x0);
  grid.y0f = static_cast<float>(y0);
  grid.inv_texel = static_cast<float>(1.0 / texel);
  grid.inv_geo = static_cast<float>(1.0 / geo_texel);
  grid.fx_max = static_cast<float>(nx - 1) - 1e-3f;
  grid.fy_max = static_cast<float>(ny - 1) - 1e-3f;
  grid.gx_max = static_cast<float>(gnx - 1) - 1e-3f;
  grid.gy_max = static_cast<float>(gny - 1) - 1e-3f;
  geo.resize(static_cast<std::size_t>(gnx) * gny);
  const bool defo = scene.options().deformation_mm > 0;
  for (int j = 0; j < gny; ++j)
    for (int i = 0; i < gnx; ++i) {
      const double x = x0 + i * geo_texel, y = y0 + j * geo_texel;
      GeoTexel& g = geo[static_cast<std::size_t>(j) * gnx + i];
      const Eigen::Vector2d grad = scene.height_gradient(x, y);
      g.h = static_cast<float>(scene.height_mm(x, y));
      g.hx = static_cast<float>(grad.x());
      g.hy = static_cast<float>(grad.y());
      if (defo) {
        Eigen::Vector2d wg;
        g.w = static_cast<float>(scene.deformation_weight(x, y, &wg));
        g.wx = static_cast<float>(wg.x());
        g.wy = static_cast<float>(wg.y());
      } else {
        g.w = g.wx = g.wy = 0.0f;
      }
    }
  colour.resize(3 * static_cast<std::size_t>(nx) * ny + 4);  // + 4: 32-bit loads of the last texel
  const Material& mat = scene.material();
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const double x = x0 + i * texel, y = y0 + j * texel;
      const double a = scene.albedo(x, y), wt = scene.tissue_weight(x, y);
      const Eigen::Vector3d tint = wt * mat.tint_bgr + (1.0 - wt) * mat.tray_tint_bgr;
      std::uint8_t* c = &colour[3 * (static_cast<std::size_t>(j) * nx + i)];
      for (int k = 0; k < 3; ++k) c[k] = cv::saturate_cast<std::uint8_t>(255.0 * a * tint(k));
    }
  geo4.resize(4 * geo.size());
  for (std::size_t k = 0; k < geo.size(); ++k) {
    geo4[4 * k] = geo[k].h;
    geo4[4 * k + 1] = geo[k].hx;
    geo4[4 * k + 2] = geo[k].hy;
    geo4[4 * k + 3] = 0.0f;
  }
  grid.geo = geo.data();
  grid.colour = colour.data();
}

float StereoRenderer::Impl::march(const Eigen::Vector3f& o, float dx, float dy, float dz, float defo,
                                  bool* risky) const {
  *risky = false;
  if (dz > -1e-4f) return std::numeric_limits<float>::quiet_NaN();  // never comes down to the surface
  float s = std::max(0.0f, static_cast<float>((max_height - o.z()) / dz));
  const float lip = -dz + static_cast<float>(lipschitz) * std::sqrt(dx * dx + dy * dy);
  float H, Hx, Hy, f = 0, prev_f = std::numeric_limits<float>::infinity();
  float min_dip = std::numeric_limits<float>::infinity();
  bool converged = false;
  for (int it = 0; it < 2000; ++it) {
    sample(o.x() + s * dx, o.y() + s * dy, defo, &H, &Hx, &Hy);
    f = o.z() + s * dz - H;
    if (f < 2e-3f) {
      converged = true;
      break;
    }
    if (f > prev_f) min_dip = std::min(min_dip, prev_f);  // passed over a local minimum of clearance
    prev_f = f;
    s += f / lip;  // conservative: cannot step past the first intersection
  }
  if (!converged) *risky = true;
  // Newton polish (the conservative steps stop just above the surface).
  for (int k = 0; k < 3; ++k) {
    sample(o.x() + s * dx, o.y() + s * dy, defo, &H, &Hx, &Hy);
    f = o.z() + s * dz - H;
    const float fp = dz - (Hx * dx + Hy * dy);
    if (fp > -1e-3f) break;
    s -= f / fp;
  }
  const float fp = dz - (Hx * dx + Hy * dy);
  if (min_dip < risk_margin_mm || fp > -0.15f) *risky = true;
  return s;
}

void StereoRenderer::Impl::begin_eye(EyeFrame& f, int e, double t_frames, float offset, float defo, cv::Mat& out) {
  const Eye& eye = eyes[e];
  const Eigen::Vector3d shift = t_ref + static_cast<double>(offset) * dir_cam;
  f.e = e;
  f.o = (surface_from_cam_rot * (eye.centre_cam - shift)).cast<float>();
  f.light = (surface_from_cam_rot * (light_cam - shift)).cast<float>();
  f.defo = defo;
  f.region = region_of(e);
  // A region reaching past the last render's pixels has stale starts there: march it all.
  f.full = always_march || !eye.hints_valid || (f.region & eye.rendered) != f.region;
  f.offset = offset;
  f.doff = f.full ? 0.0f : offset - eye.last_offset;
  // Marching frames (the scalar path) and the nuisances shade every pixel.
  f.shade = eye.shade_all || f.full || !partial_shading_ok() ? nullptr : &eye.shade;
  out.create(calib.image_size.height, calib.image_size.width, options.color == ColorMode::Grey ? CV_8UC1 : CV_8UC3);
  f.out = &out;
  if (f.region.size() != calib.image_size || f.shade) out.setTo(cv::Scalar::all(0));  // outside / traced only: black
  if (f.region.size() != calib.image_size) eyes[e].depth.setTo(std::numeric_limits<float>::quiet_NaN());  // no depth
  // Noise stream: scene seed, eye and the exact time.
  std::uint64_t tbits;
  static_assert(sizeof(tbits) == sizeof(t_frames));
  std::memcpy(&tbits, &t_frames, sizeof tbits);
  f.noise_key = mix_seed(scene.options().seed ^ 0xA5A5A5A5ull, tbits * 2 + static_cast<std::uint64_t>(e));
  f.marched = 0;
  f.newton = 0;
  f.simd = 0;
  f.samples = 0;
}

void StereoRenderer::Impl::end_eye(EyeFrame& f) {
  Eye& eye = eyes[f.e];
  eye.shaded_all = f.shade == nullptr;
  eye.shaded = f.shade ? *f.shade : std::vector<cv::Rect>();
  eye.last_o = f.o;
  eye.last_light = f.light;
  eye.last_defo = f.defo;
  eye.last_noise_key = f.noise_key;
  eye.completable = true;
  eyes[f.e].hints_valid = true;
  eyes[f.e].rendered = f.region;
  eyes[f.e].last_offset = f.offset;
  stats.pixels += static_cast<std::size_t>(f.region.area());
  stats.full_marches += f.marched;
  stats.newton_rays += f.newton;
  stats.simd_pixels += f.simd;
  stats.newton_samples += f.samples;
}

void StereoRenderer::Impl::render_eyes(std::initializer_list<int> which, double t_frames, cv::Mat* outs[2]) {
  const float offset = static_cast<float>(scene.offset_mm(t_frames));
  const float defo = scene.options().deformation_mm > 0
                         ? static_cast<float>(scene.options().deformation_mm * scene.inhale_fraction(t_frames))
                         : 0.0f;
  setup_indent(t_frames);
  for (Eye& eye : eyes) eye.completable = false;  // the indenter state is this frame's now
  EyeFrame frames[2];
  int n = 0;
  for (const int e : which) begin_eye(frames[n++], e, t_frames, offset, defo, *outs[e]);
  // The eyes' rows in bands: the output of a pixel depends only on that pixel's state, so any
  // split and any thread count give the same bytes.
  const int bands_per_eye = pool->threads() == 1 ? 1 : 4 * pool->threads();
  pool->run(n * bands_per_eye, [&](int i) {
    const int k = i / bands_per_eye, b = i % bands_per_eye;
    const int y = frames[k].region.y, h = frames[k].region.height;
    render_rows(frames[k], y + h * b / bands_per_eye, y + h * (b + 1) / bands_per_eye);
  });
  for (int k = 0; k < n; ++k) end_eye(frames[k]);
}

void StereoRenderer::Impl::render_rows(EyeFrame& f, int v0, int v1) {
  Eye& eye = eyes[f.e];
  const int w = calib.image_size.width;
  const Eigen::Vector3f o = f.o;
  const Eigen::Vector3f light = f.light;
  const float defo = f.defo;
  const bool full = f.full;
  const std::uint64_t noise_key = f.noise_key;
  cv::Mat& out = *f.out;
  const Material& mat = scene.material();
  const float ambient = static_cast<float>(mat.ambient);
  const float ks = static_cast<float>(mat.specular);
  const int shin = std::max(1, static_cast<int>(std::lround(mat.shininess)));
  const float gain = static_cast<float>(255.0 * options.exposure * 1.15);
  const float r_ref2 = 60.0f * 60.0f;
  const bool grey = options.color == ColorMode::Grey;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float sigma = noise_sigma;
  std::size_t n_marched = 0, n_newton = 0, n_simd = 0, n_samples = 0;
  const Grid g = grid;
  const float doff = f.doff, mx = motion_s.x(), my = motion_s.y(), mz = motion_s.z();
  const float* const dxs = eye.dx.data();
  const float* const dys = eye.dy.data();
  const float* const dzs = eye.dz.data();
  const float* const zfac = eye.zfac.data();
  // Per-pixel state: each pixel is written by exactly one band.
  float* const hint = eye.hint.data();
  float* const sens = eye.sens.data();
  std::uint8_t* const risky_px = eye.risky.data();
  cv::Mat& depth_out = eye.depth;

  for (int v = v0; v < v1; ++v) {
    std::uint8_t* row = out.ptr<std::uint8_t>(v);
    float* drow = depth_out.ptr<float>(v);
    const int u_begin = f.region.x, u_end = f.region.br().x;  // u_begin: a multiple of 16
    int u0 = u_begin;
#ifdef MCSCAN_SIM_AVX2
    // The 8-pixel kernel (with the pressed probe's indentation, as Grid::sample); the tail scalar.
    if (use_avx2 && !full) u0 = row_avx2(f, v, u_begin, u_end, row, drow, &n_newton, &n_marched, &n_samples);
#endif
    n_simd += static_cast<std::size_t>(u0 - u_begin);
    for (int u = u0; u < u_end; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      const float dx = dxs[i], dy = dys[i], dz = dzs[i];
      float s = nan;
      float H = 0, Hx = 0, Hy = 0;  // surface sample near the hit (for the normal)
      bool have_sample = false;
      if (full || risky_px[i]) {
        bool risky = false;
        s = march(o, dx, dy, dz, defo, &risky);
        ++n_marched;
        if (full) risky_px[i] = risky ? 1 : 0;
      } else {
        // Newton from the previous frame's hit moved by the breathing offset's change (the motion
        // is a translation: s changes by sens * doff to first order, so the start is within
        // ~curvature * doff^2 of the hit and one step settles); the pressed probe and the
        // deformation are left to the steps. Larger errors get more iterations.
        s = hint[i] + sens[i] * doff;
        bool ok = std::isfinite(s);
        for (int k = 0; k < 6 && ok; ++k) {
          g.sample(o.x() + s * dx, o.y() + s * dy, defo, &H, &Hx, &Hy);
          ++n_samples;
          const float f = o.z() + s * dz - H;
          const float fp = dz - (Hx * dx + Hy * dy);
          if (fp > -0.05f) {
            ok = false;
            break;
          }
          const float ds = f / fp;
          s -= ds;
          if (std::abs(ds) < 0.05f) {
            have_sample = true;  // the sample is within 0.05 mm of the hit: its normal is exact enough
            break;
          }
        }
        if (ok && !have_sample) ok = false;  // did not settle: march
        if (!ok) {
          bool risky = false;
          s = march(o, dx, dy, dz, defo, &risky);
          risky_px[i] = 1;  // march this pixel from now on
          ++n_marched;
        } else {
          ++n_newton;
        }
      }
      hint[i] = s;
      float bgr[3] = {0, 0, 0};
      if (std::isfinite(s)) {
        drow[u] = s * zfac[i];
        const float px = o.x() + s * dx, py = o.y() + s * dy;
        // The last Newton sample is within 0.05 mm of the hit: reuse its normal.
        if (!have_sample) g.sample(px, py, defo, &H, &Hx, &Hy);
        // ds / d(offset) = -(df/d offset) / (df/ds) at this hit, for the next frame's start.
        const float gs = dz - (Hx * dx + Hy * dy), go = mz - (Hx * mx + Hy * my);
        sens[i] = gs < -0.05f ? -(go / gs) : 0.0f;
        const float pz = o.z() + s * dz;
        const float inv_n = 1.0f / std::sqrt(Hx * Hx + Hy * Hy + 1.0f);
        const float nx_ = -Hx * inv_n, ny_ = -Hy * inv_n, nz_ = inv_n;
        float lx = light.x() - px, ly = light.y() - py, lz = light.z() - pz;
        const float r2 = lx * lx + ly * ly + lz * lz;
        const float inv_r = 1.0f / std::sqrt(r2);
        lx *= inv_r;
        ly *= inv_r;
        lz *= inv_r;
        const float ndl = std::max(0.0f, nx_ * lx + ny_ * ly + nz_ * lz);
        const float fall = r_ref2 / r2;  // inverse-square falloff of the endoscope light
        float refl[3];
        g.sample_colour(px, py, refl);
        const float diff = (ambient + (1.0f - ambient) * ndl) * fall * gain;
        float spec = 0.0f;
        if (ks > 0.0f && ndl > 0.0f) {
          // Blinn-Phong: half vector between the light and the view (-ray) directions.
          float hx = lx - dx, hy = ly - dy, hz = lz - dz;
          const float inv_h = 1.0f / std::sqrt(hx * hx + hy * hy + hz * hz);
          const float ndh = std::max(0.0f, (nx_ * hx + ny_ * hy + nz_ * hz) * inv_h);
          spec = ks * int_pow(ndh, shin) * fall * gain;
        }
        for (int k = 0; k < 3; ++k) bgr[k] = refl[k] * diff + spec;
      } else {
        drow[u] = nan;
        sens[i] = 0.0f;
      }
      if (grey) {
        float g = 0.114f * bgr[0] + 0.587f * bgr[1] + 0.299f * bgr[2];
        if (sigma > 0) g += sigma * fast_normal(splitmix64(noise_key + i));
        row[u] = cv::saturate_cast<std::uint8_t>(g);
      } else {
        std::uint8_t* px = row + 3 * u;
        if (sigma > 0) {
          const std::uint64_t r = splitmix64(noise_key + i);
          bgr[0] += sigma * fast_normal21(static_cast<std::uint32_t>(r));
          bgr[1] += sigma * fast_normal21(static_cast<std::uint32_t>(r >> 21));
          bgr[2] += sigma * fast_normal21(static_cast<std::uint32_t>(r >> 42));
        }
        for (int k = 0; k < 3; ++k) px[k] = cv::saturate_cast<std::uint8_t>(bgr[k]);
      }
    }
  }
  f.marched += n_marched;
  f.newton += n_newton;
  f.simd += n_simd;
  f.samples += n_samples;
}

#ifdef MCSCAN_SIM_AVX2
namespace {

__attribute__((target("avx2"))) inline bool any(__m256 m) { return _mm256_movemask_ps(m) != 0; }
// Eight scalar loads instead of vgatherdps/vpgatherdd (slow on CPUs with the gather microcode
// mitigation); the same values.
__attribute__((target("avx2"))) inline __m256 gather_ps(const float* base, __m256i idx) {
  alignas(32) int i[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(i), idx);
  return _mm256_setr_ps(base[i[0]], base[i[1]], base[i[2]], base[i[3]], base[i[4]], base[i[5]], base[i[6]], base[i[7]]);
}
// Low 64 bits of a * b per 64-bit lane.
__attribute__((target("avx2"))) inline __m256i mul64(__m256i a, __m256i b) {
  const __m256i lo = _mm256_mul_epu32(a, b);
  const __m256i cross = _mm256_add_epi64(_mm256_mul_epu32(_mm256_srli_epi64(a, 32), b), _mm256_mul_epu32(a, _mm256_srli_epi64(b, 32)));
  return _mm256_add_epi64(lo, _mm256_slli_epi64(cross, 32));
}
// detail::splitmix64 on four 64-bit lanes.
__attribute__((target("avx2"))) inline __m256i splitmix64_4(__m256i x) {
  x = _mm256_add_epi64(x, _mm256_set1_epi64x(static_cast<long long>(0x9E3779B97F4A7C15ull)));
  x = mul64(_mm256_xor_si256(x, _mm256_srli_epi64(x, 30)), _mm256_set1_epi64x(static_cast<long long>(0xBF58476D1CE4E5B9ull)));
  x = mul64(_mm256_xor_si256(x, _mm256_srli_epi64(x, 27)), _mm256_set1_epi64x(static_cast<long long>(0x94D049BB133111EBull)));
  return _mm256_xor_si256(x, _mm256_srli_epi64(x, 31));
}
// (sum of the bit fields of r at shifts a, b, c (and d >= 0), each masked, - offset) * scale
// for the 8 values of r0 (lanes 0-3) and r1 (lanes 4-7): fast_normal / fast_normal21.
__attribute__((target("avx2"))) inline __m256 normal_from_fields(__m256i r0, __m256i r1, int a, int b, int c, int d, int mask,
                                                                float offset, float scale) {
  const __m256i m = _mm256_set1_epi64x(mask);
  auto sum = [&](__m256i r) __attribute__((target("avx2"))) {
    __m256i t = _mm256_add_epi64(_mm256_and_si256(_mm256_srli_epi64(r, a), m), _mm256_and_si256(_mm256_srli_epi64(r, b), m));
    t = _mm256_add_epi64(t, _mm256_and_si256(_mm256_srli_epi64(r, c), m));
    if (d >= 0) t = _mm256_add_epi64(t, _mm256_and_si256(_mm256_srli_epi64(r, d), m));
    return t;
  };
  // The low 32 bits of the 64-bit sums, in pixel order.
  const __m256 packed = _mm256_shuffle_ps(_mm256_castsi256_ps(sum(r0)), _mm256_castsi256_ps(sum(r1)), _MM_SHUFFLE(2, 0, 2, 0));
  const __m256i ordered = _mm256_permute4x64_epi64(_mm256_castps_si256(packed), _MM_SHUFFLE(3, 1, 2, 0));
  return _mm256_mul_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(ordered), _mm256_set1_ps(offset)), _mm256_set1_ps(scale));
}
// Fields off..off+3 of the eight texels starting at float offsets i[0..7]: f0..f3, one lane per
// texel (16-byte loads and a transpose).
__attribute__((target("avx2"))) inline void load_fields(const float* base, const int* i, int off, __m256& f0, __m256& f1,
                                                        __m256& f2, __m256& f3) {
  __m128 a0 = _mm_loadu_ps(base + i[0] + off), a1 = _mm_loadu_ps(base + i[1] + off), a2 = _mm_loadu_ps(base + i[2] + off),
         a3 = _mm_loadu_ps(base + i[3] + off);
  __m128 b0 = _mm_loadu_ps(base + i[4] + off), b1 = _mm_loadu_ps(base + i[5] + off), b2 = _mm_loadu_ps(base + i[6] + off),
         b3 = _mm_loadu_ps(base + i[7] + off);
  _MM_TRANSPOSE4_PS(a0, a1, a2, a3);
  _MM_TRANSPOSE4_PS(b0, b1, b2, b3);
  f0 = _mm256_set_m128(b0, a0);
  f1 = _mm256_set_m128(b1, a1);
  f2 = _mm256_set_m128(b2, a2);
  f3 = _mm256_set_m128(b3, a3);
}
__attribute__((target("avx2"))) inline __m256i gather_u32(const std::uint8_t* base, __m256i idx) {
  alignas(32) int i[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(i), idx);
  std::uint32_t x[8];
  for (int k = 0; k < 8; ++k) std::memcpy(&x[k], base + i[k], 4);
  return _mm256_setr_epi32(static_cast<int>(x[0]), static_cast<int>(x[1]), static_cast<int>(x[2]), static_cast<int>(x[3]),
                           static_cast<int>(x[4]), static_cast<int>(x[5]), static_cast<int>(x[6]), static_cast<int>(x[7]));
}
// Eight int32 clamped to [0, 255] (saturate_cast<uchar>) as eight uint16.
__attribute__((target("avx2"))) inline __m128i pack_u16(__m256i v) {
  v = _mm256_min_epi32(_mm256_max_epi32(v, _mm256_setzero_si256()), _mm256_set1_epi32(255));
  return _mm_packus_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
}
__attribute__((target("avx2"))) inline __m256 clamp_ps(__m256 v, __m256 lo, __m256 hi) {
  return _mm256_min_ps(_mm256_max_ps(v, lo), hi);  // std::clamp for finite v; NaN -> lo
}

}  // namespace

__attribute__((target("avx2"))) int StereoRenderer::Impl::row_avx2(EyeFrame& f, int v, int u_begin, int u_end, std::uint8_t* row, float* drow,
                                                                   std::size_t* n_newton, std::size_t* n_marched,
                                                                   std::size_t* n_samples, bool complete) {
  Eye& eye = eyes[f.e];
  const int w = calib.image_size.width;
  const int b_begin = u_begin / 8, n_blocks = u_end / 8;
  const Grid& g = grid;
  const Material& mat = scene.material();
  const float ambient = static_cast<float>(mat.ambient);
  const float ks = static_cast<float>(mat.specular);
  const int shin = std::max(1, static_cast<int>(std::lround(mat.shininess)));
  const float gain = static_cast<float>(255.0 * options.exposure * 1.15);
  const float r_ref2 = 60.0f * 60.0f;
  const bool grey = options.color == ColorMode::Grey;
  const float sigma = noise_sigma;
  const bool defo_on = f.defo != 0.0f;
  // The pressed probe: applied on the rows it can reach (elsewhere it leaves the surface as is).
  const bool ind8 = g.ind_on && v >= ind_v0[f.e] && v < ind_v1[f.e];

  const __m256 ox = _mm256_set1_ps(f.o.x()), oy = _mm256_set1_ps(f.o.y()), oz = _mm256_set1_ps(f.o.z());
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
  const __m256 sign = _mm256_set1_ps(-0.0f);
  const __m256 inf = _mm256_set1_ps(std::numeric_limits<float>::infinity());
  const __m256 defo = _mm256_set1_ps(f.defo);
  const __m256 doff = _mm256_set1_ps(f.doff);
  const __m256 mx = _mm256_set1_ps(motion_s.x()), my = _mm256_set1_ps(motion_s.y()), mz = _mm256_set1_ps(motion_s.z());
  const __m256 x0f = _mm256_set1_ps(g.x0f), y0f = _mm256_set1_ps(g.y0f);
  const __m256 inv_geo = _mm256_set1_ps(g.inv_geo), inv_texel = _mm256_set1_ps(g.inv_texel);
  const __m256 gx_max = _mm256_set1_ps(g.gx_max), gy_max = _mm256_set1_ps(g.gy_max);
  const __m256 fx_max = _mm256_set1_ps(g.fx_max), fy_max = _mm256_set1_ps(g.fy_max);
  // Without deformation the kernel reads h, hx, hy of the packed 16-byte texels (the same
  // values as the 24-byte ones: a third less memory to stream).
  const int geo_stride = defo_on ? 6 : 4;
  const __m256i gnx6 = _mm256_set1_epi32(geo_stride * g.gnx), nx3 = _mm256_set1_epi32(3 * g.nx);
  const __m256i geo_stride8 = _mm256_set1_epi32(geo_stride);
  const float* const geo_f = defo_on ? reinterpret_cast<const float*>(g.geo) : geo4.data();
  static_assert(sizeof(GeoTexel) == 6 * sizeof(float));

  // Grid::indent for 8 points: the same IEEE operations in the same order (no FMA), so the
  // pressed surface has the bytes of the scalar path; lanes where the face loses keep H.
  const __m256 i_ox = _mm256_set1_ps(g.ind_o[0]), i_oy = _mm256_set1_ps(g.ind_o[1]), i_oz = _mm256_set1_ps(g.ind_o[2]);
  const __m256 i_gp0 = _mm256_set1_ps(g.ind_gp[0]), i_gp1 = _mm256_set1_ps(g.ind_gp[1]);
  const __m256 i_r00 = _mm256_set1_ps(g.ind_r0[0]), i_r01 = _mm256_set1_ps(g.ind_r0[1]), i_r02 = _mm256_set1_ps(g.ind_r0[2]);
  const __m256 i_r10 = _mm256_set1_ps(g.ind_r1[0]), i_r11 = _mm256_set1_ps(g.ind_r1[1]), i_r12 = _mm256_set1_ps(g.ind_r1[2]);
  const __m256 i_hw = _mm256_set1_ps(g.ind_hw), i_hl = _mm256_set1_ps(g.ind_hl), i_rr = _mm256_set1_ps(g.ind_rr);
  const __m256 i_k = _mm256_set1_ps(g.ind_k), i_half = _mm256_set1_ps(0.5f), i_far = _mm256_set1_ps(0.5f * g.ind_rr);
  const __m256 i_cx0 = _mm256_set1_ps(g.ind_r0[0] + g.ind_r0[2] * g.ind_gp[0]);
  const __m256 i_cx1 = _mm256_set1_ps(g.ind_r1[0] + g.ind_r1[2] * g.ind_gp[0]);
  const __m256 i_cy0 = _mm256_set1_ps(g.ind_r0[1] + g.ind_r0[2] * g.ind_gp[1]);
  const __m256 i_cy1 = _mm256_set1_ps(g.ind_r1[1] + g.ind_r1[2] * g.ind_gp[1]);
  auto indent8 = [&](__m256 x, __m256 y, __m256& H, __m256& Hx, __m256& Hy) __attribute__((target("avx2"))) {
    const __m256 rx = _mm256_sub_ps(x, i_ox), ry = _mm256_sub_ps(y, i_oy);
    const __m256 rz = _mm256_add_ps(_mm256_mul_ps(i_gp0, rx), _mm256_mul_ps(i_gp1, ry));
    const __m256 zp = _mm256_add_ps(i_oz, rz);
    __m256 win = _mm256_cmp_ps(zp, H, _CMP_LT_OQ);  // not (zp >= H)
    if (!any(win)) return;
    const __m256 qx = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(i_r00, rx), _mm256_mul_ps(i_r01, ry)), _mm256_mul_ps(i_r02, rz));
    const __m256 qy = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(i_r10, rx), _mm256_mul_ps(i_r11, ry)), _mm256_mul_ps(i_r12, rz));
    const __m256 ex = _mm256_max_ps(_mm256_sub_ps(_mm256_andnot_ps(sign, qx), i_hw), zero);  // std::max(0, .)
    const __m256 ey = _mm256_max_ps(_mm256_sub_ps(_mm256_andnot_ps(sign, qy), i_hl), zero);
    const __m256 d = _mm256_sqrt_ps(_mm256_add_ps(_mm256_mul_ps(ex, ex), _mm256_mul_ps(ey, ey)));
    const __m256 near = _mm256_cmp_ps(d, i_rr, _CMP_LT_OQ);
    const __m256 wall = _mm256_mul_ps(
        i_k, _mm256_blendv_ps(_mm256_sub_ps(d, i_far), _mm256_div_ps(_mm256_mul_ps(_mm256_mul_ps(i_half, d), d), i_rr), near));
    const __m256 zw = _mm256_add_ps(zp, wall);
    win = _mm256_and_ps(win, _mm256_cmp_ps(zw, H, _CMP_LT_OQ));  // not (zp + wall >= H)
    if (!any(win)) return;
    const __m256 slope = _mm256_mul_ps(i_k, _mm256_blendv_ps(one, _mm256_div_ps(d, i_rr), near));
    const __m256 sx = _mm256_blendv_ps(ex, _mm256_xor_ps(ex, sign), _mm256_cmp_ps(qx, zero, _CMP_LT_OQ));
    const __m256 sy = _mm256_blendv_ps(ey, _mm256_xor_ps(ey, sign), _mm256_cmp_ps(qy, zero, _CMP_LT_OQ));
    const __m256 tx = _mm256_add_ps(_mm256_mul_ps(sx, i_cx0), _mm256_mul_ps(sy, i_cx1));
    const __m256 ty = _mm256_add_ps(_mm256_mul_ps(sx, i_cy0), _mm256_mul_ps(sy, i_cy1));
    const __m256 dpos = _mm256_cmp_ps(d, zero, _CMP_GT_OQ);
    const __m256 gx = _mm256_blendv_ps(i_gp0, _mm256_add_ps(i_gp0, _mm256_div_ps(_mm256_mul_ps(slope, tx), d)), dpos);
    const __m256 gy = _mm256_blendv_ps(i_gp1, _mm256_add_ps(i_gp1, _mm256_div_ps(_mm256_mul_ps(slope, ty), d)), dpos);
    H = _mm256_blendv_ps(H, zw, win);
    Hx = _mm256_blendv_ps(Hx, gx, win);
    Hy = _mm256_blendv_ps(Hy, gy, win);
  };

  // Grid::sample for 8 points.
  auto sample8 = [&](__m256 x, __m256 y, __m256& H, __m256& Hx, __m256& Hy) __attribute__((target("avx2"))) {
    __m256 fx = _mm256_mul_ps(_mm256_sub_ps(x, x0f), inv_geo), fy = _mm256_mul_ps(_mm256_sub_ps(y, y0f), inv_geo);
    fx = clamp_ps(fx, zero, gx_max);
    fy = clamp_ps(fy, zero, gy_max);
    const __m256i ix = _mm256_cvttps_epi32(fx), iy = _mm256_cvttps_epi32(fy);
    const __m256 ax = _mm256_sub_ps(fx, _mm256_cvtepi32_ps(ix)), ay = _mm256_sub_ps(fy, _mm256_cvtepi32_ps(iy));
    const __m256i i00 = _mm256_add_epi32(_mm256_mullo_epi32(iy, gnx6), _mm256_mullo_epi32(ix, geo_stride8));
    const __m256i i10 = _mm256_add_epi32(i00, geo_stride8);
    const __m256i i01 = _mm256_add_epi32(i00, gnx6);
    const __m256i i11 = _mm256_add_epi32(i01, geo_stride8);
    const __m256 bx = _mm256_sub_ps(one, ax), by = _mm256_sub_ps(one, ay);
    const __m256 w00 = _mm256_mul_ps(bx, by), w10 = _mm256_mul_ps(ax, by), w01 = _mm256_mul_ps(bx, ay),
                 w11 = _mm256_mul_ps(ax, ay);
    // The four corners' texels: fields 0-3 (h, hx, hy, w) and, when deforming, 2-5 (hy, w,
    // wx, wy) of each lane's texel by one 16-byte load each, transposed to one vector per field.
    alignas(32) int c00[8], c10[8], c01[8], c11[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(c00), i00);
    _mm256_store_si256(reinterpret_cast<__m256i*>(c10), i10);
    _mm256_store_si256(reinterpret_cast<__m256i*>(c01), i01);
    _mm256_store_si256(reinterpret_cast<__m256i*>(c11), i11);
    __m256 t[4][6];  // corner, field
    const int* const corners[4] = {c00, c10, c01, c11};
    for (int c = 0; c < 4; ++c) {
      load_fields(geo_f, corners[c], 0, t[c][0], t[c][1], t[c][2], t[c][3]);
      if (defo_on) {
        __m256 dummy0, dummy1;
        load_fields(geo_f, corners[c], 2, dummy0, dummy1, t[c][4], t[c][5]);
      }
    }
    auto field = [&](int k) __attribute__((target("avx2"))) {
      __m256 r = _mm256_mul_ps(w00, t[0][k]);
      r = _mm256_add_ps(r, _mm256_mul_ps(w10, t[1][k]));
      r = _mm256_add_ps(r, _mm256_mul_ps(w01, t[2][k]));
      return _mm256_add_ps(r, _mm256_mul_ps(w11, t[3][k]));
    };
    H = field(0);
    Hx = field(1);
    Hy = field(2);
    if (defo_on) {
      H = _mm256_add_ps(H, _mm256_mul_ps(defo, field(3)));
      Hx = _mm256_add_ps(Hx, _mm256_mul_ps(defo, field(4)));
      Hy = _mm256_add_ps(Hy, _mm256_mul_ps(defo, field(5)));
    }
    if (ind8) indent8(x, y, H, Hx, Hy);
  };

  alignas(32) float s_arr[8], noise[3][8] = {};
  for (int b = b_begin; b < n_blocks; ++b) {
    const int u0 = 8 * b;
    const std::size_t i0 = static_cast<std::size_t>(v) * w + u0;
    const bool shade_blk = shaded_block(f.shade, v, u0);
    if (complete && shade_blk) continue;  // shaded by the render already
    const __m256 dx = _mm256_loadu_ps(&eye.dx[i0]), dy = _mm256_loadu_ps(&eye.dy[i0]), dz = _mm256_loadu_ps(&eye.dz[i0]);
    __m256 s, fin, H = zero, Hx = zero, Hy = zero;
    if (complete) {
      // The last render's hit and the ray parameter its shading normal was sampled at: the
      // same sample, hence the same bytes as if the render had shaded the block.
      s = _mm256_loadu_ps(&eye.hint[i0]);
      fin = _mm256_cmp_ps(_mm256_andnot_ps(sign, s), inf, _CMP_LT_OQ);
      const __m256 ss = _mm256_loadu_ps(&eye.s_shade[i0]);
      if (any(fin)) sample8(_mm256_add_ps(ox, _mm256_mul_ps(ss, dx)), _mm256_add_ps(oy, _mm256_mul_ps(ss, dy)), H, Hx, Hy);
    } else {
    // The previous hit moved by the offset's change (render_rows).
    s = _mm256_add_ps(_mm256_loadu_ps(&eye.hint[i0]), _mm256_mul_ps(_mm256_loadu_ps(&eye.sens[i0]), doff));
    std::uint64_t risky8;
    std::memcpy(&risky8, &eye.risky[i0], 8);
    // Newton candidates: not risky (byte 0) and a finite previous hit.
    const __m128i rb = _mm_cvtsi64_si128(static_cast<long long>(risky8));
    const __m256 not_risky = _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_cvtepu8_epi32(rb), _mm256_setzero_si256()));
    const __m256 finite0 = _mm256_cmp_ps(_mm256_andnot_ps(sign, s), inf, _CMP_LT_OQ);
    __m256 active = _mm256_and_ps(not_risky, finite0);
    __m256 have = zero;
    __m256 s_at = zero;  // where each lane's last Newton sample was taken
    for (int k = 0; k < 6 && any(active); ++k) {
      __m256 h, hx, hy;
      *n_samples += static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(_mm256_movemask_ps(active))));
      sample8(_mm256_add_ps(ox, _mm256_mul_ps(s, dx)), _mm256_add_ps(oy, _mm256_mul_ps(s, dy)), h, hx, hy);
      H = _mm256_blendv_ps(H, h, active);
      Hx = _mm256_blendv_ps(Hx, hx, active);
      Hy = _mm256_blendv_ps(Hy, hy, active);
      s_at = _mm256_blendv_ps(s_at, s, active);
      const __m256 fv = _mm256_sub_ps(_mm256_add_ps(oz, _mm256_mul_ps(s, dz)), h);
      const __m256 fp = _mm256_sub_ps(dz, _mm256_add_ps(_mm256_mul_ps(hx, dx), _mm256_mul_ps(hy, dy)));
      const __m256 bad = _mm256_cmp_ps(fp, _mm256_set1_ps(-0.05f), _CMP_GT_OQ);
      active = _mm256_andnot_ps(bad, active);  // fails: marched below
      const __m256 ds = _mm256_div_ps(fv, fp);
      s = _mm256_blendv_ps(s, _mm256_sub_ps(s, ds), active);
      const __m256 conv = _mm256_and_ps(active, _mm256_cmp_ps(_mm256_andnot_ps(sign, ds), _mm256_set1_ps(0.05f), _CMP_LT_OQ));
      have = _mm256_or_ps(have, conv);
      active = _mm256_andnot_ps(conv, active);
    }
    // Lanes that did not settle, failed, were risky or had no hit: full march (scalar).
    const int have_mask = _mm256_movemask_ps(have);
    _mm256_store_ps(s_arr, s);
    *n_newton += static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(have_mask)));
    if (have_mask != 0xFF) {
      for (int j = 0; j < 8; ++j) {
        if (have_mask & (1 << j)) continue;
        bool risky = false;
        s_arr[j] = march(f.o, eye.dx[i0 + j], eye.dy[i0 + j], eye.dz[i0 + j], f.defo, &risky);
        eye.risky[i0 + j] = 1;  // march this pixel from now on (already 1 for the risky ones)
        ++*n_marched;
      }
      s = _mm256_load_ps(s_arr);
    }
    _mm256_storeu_ps(&eye.hint[i0], s);
    fin = _mm256_cmp_ps(_mm256_andnot_ps(sign, s), inf, _CMP_LT_OQ);
    _mm256_storeu_ps(drow + u0, _mm256_blendv_ps(_mm256_set1_ps(std::numeric_limits<float>::quiet_NaN()),
                                                  _mm256_mul_ps(s, _mm256_loadu_ps(&eye.zfac[i0])), fin));
    const __m256 need = _mm256_andnot_ps(have, fin);
    if (any(need)) {
      __m256 h, hx, hy;
      sample8(_mm256_add_ps(ox, _mm256_mul_ps(s, dx)), _mm256_add_ps(oy, _mm256_mul_ps(s, dy)), h, hx, hy);
      H = _mm256_blendv_ps(H, h, need);
      Hx = _mm256_blendv_ps(Hx, hx, need);
      Hy = _mm256_blendv_ps(Hy, hy, need);
    }
    {  // sens for the next frame's start (render_rows)
      const __m256 gs = _mm256_sub_ps(dz, _mm256_add_ps(_mm256_mul_ps(Hx, dx), _mm256_mul_ps(Hy, dy)));
      const __m256 go = _mm256_sub_ps(mz, _mm256_add_ps(_mm256_mul_ps(Hx, mx), _mm256_mul_ps(Hy, my)));
      const __m256 ok = _mm256_and_ps(fin, _mm256_cmp_ps(gs, _mm256_set1_ps(-0.05f), _CMP_LT_OQ));
      _mm256_storeu_ps(&eye.sens[i0], _mm256_and_ps(_mm256_xor_ps(_mm256_div_ps(go, gs), sign), ok));
    }
    if (!shade_blk) {  // traced only: where its normal was sampled, for complete()
      _mm256_storeu_ps(&eye.s_shade[i0], _mm256_blendv_ps(s, s_at, have));
      continue;
    }
    }
    const __m256 px = _mm256_add_ps(ox, _mm256_mul_ps(s, dx)), py = _mm256_add_ps(oy, _mm256_mul_ps(s, dy));
    const __m256 pz = _mm256_add_ps(oz, _mm256_mul_ps(s, dz));
    const __m256 inv_n = _mm256_div_ps(
        one, _mm256_sqrt_ps(_mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(Hx, Hx), _mm256_mul_ps(Hy, Hy)), one)));
    const __m256 nx_ = _mm256_mul_ps(_mm256_xor_ps(Hx, sign), inv_n), ny_ = _mm256_mul_ps(_mm256_xor_ps(Hy, sign), inv_n),
                 nz_ = inv_n;
    __m256 lx = _mm256_sub_ps(_mm256_set1_ps(f.light.x()), px), ly = _mm256_sub_ps(_mm256_set1_ps(f.light.y()), py),
           lz = _mm256_sub_ps(_mm256_set1_ps(f.light.z()), pz);
    const __m256 r2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(lx, lx), _mm256_mul_ps(ly, ly)), _mm256_mul_ps(lz, lz));
    const __m256 inv_r = _mm256_div_ps(one, _mm256_sqrt_ps(r2));
    lx = _mm256_mul_ps(lx, inv_r);
    ly = _mm256_mul_ps(ly, inv_r);
    lz = _mm256_mul_ps(lz, inv_r);
    const __m256 ndl = _mm256_max_ps(
        _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(nx_, lx), _mm256_mul_ps(ny_, ly)), _mm256_mul_ps(nz_, lz)), zero);
    const __m256 fall = _mm256_div_ps(_mm256_set1_ps(r_ref2), r2);
    const __m256 diff = _mm256_mul_ps(
        _mm256_mul_ps(_mm256_add_ps(_mm256_set1_ps(ambient), _mm256_mul_ps(_mm256_set1_ps(1.0f - ambient), ndl)), fall),
        _mm256_set1_ps(gain));
    __m256 spec = zero;
    if (ks > 0.0f) {
      const __m256 hx = _mm256_sub_ps(lx, dx), hy = _mm256_sub_ps(ly, dy), hz = _mm256_sub_ps(lz, dz);
      const __m256 inv_h = _mm256_div_ps(
          one, _mm256_sqrt_ps(_mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(hx, hx), _mm256_mul_ps(hy, hy)), _mm256_mul_ps(hz, hz))));
      __m256 x = _mm256_max_ps(
          _mm256_mul_ps(_mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(nx_, hx), _mm256_mul_ps(ny_, hy)), _mm256_mul_ps(nz_, hz)), inv_h),
          zero);
      __m256 p = one;  // int_pow
      for (int n = shin; n > 0; n >>= 1) {
        if (n & 1) p = _mm256_mul_ps(p, x);
        x = _mm256_mul_ps(x, x);
      }
      spec = _mm256_mul_ps(_mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(ks), p), fall), _mm256_set1_ps(gain));
      spec = _mm256_and_ps(spec, _mm256_cmp_ps(ndl, zero, _CMP_GT_OQ));
    }
    // Grid::sample_colour for 8 points (32-bit loads at each texel's first byte).
    __m256 refl[3];
    {
      __m256 fx = _mm256_mul_ps(_mm256_sub_ps(px, x0f), inv_texel), fy = _mm256_mul_ps(_mm256_sub_ps(py, y0f), inv_texel);
      fx = clamp_ps(fx, zero, fx_max);
      fy = clamp_ps(fy, zero, fy_max);
      const __m256i ix = _mm256_cvttps_epi32(fx), iy = _mm256_cvttps_epi32(fy);
      const __m256 ax = _mm256_sub_ps(fx, _mm256_cvtepi32_ps(ix)), ay = _mm256_sub_ps(fy, _mm256_cvtepi32_ps(iy));
      const __m256i wx = _mm256_cvttps_epi32(_mm256_mul_ps(ax, _mm256_set1_ps(256.0f)));
      const __m256i wy = _mm256_cvttps_epi32(_mm256_mul_ps(ay, _mm256_set1_ps(256.0f)));
      const __m256i c256 = _mm256_set1_epi32(256);
      const __m256i vx = _mm256_sub_epi32(c256, wx), vy = _mm256_sub_epi32(c256, wy);
      const __m256i i00 = _mm256_add_epi32(_mm256_mullo_epi32(iy, nx3), _mm256_mullo_epi32(ix, _mm256_set1_epi32(3)));
      const __m256i i10 = _mm256_add_epi32(i00, _mm256_set1_epi32(3));
      const __m256i i01 = _mm256_add_epi32(i00, nx3);
      const __m256i i11 = _mm256_add_epi32(i01, _mm256_set1_epi32(3));
      const __m256i c00 = gather_u32(g.colour, i00), c10 = gather_u32(g.colour, i10);
      const __m256i c01 = gather_u32(g.colour, i01), c11 = gather_u32(g.colour, i11);
      const __m256i m8 = _mm256_set1_epi32(0xFF);
      const __m256 k = _mm256_set1_ps(1.0f / (255.0f * 65536.0f));
      for (int c = 0; c < 3; ++c) {
        const __m128i cnt = _mm_cvtsi32_si128(8 * c);
        const __m256i a00 = _mm256_and_si256(_mm256_srl_epi32(c00, cnt), m8), a10 = _mm256_and_si256(_mm256_srl_epi32(c10, cnt), m8);
        const __m256i a01 = _mm256_and_si256(_mm256_srl_epi32(c01, cnt), m8), a11 = _mm256_and_si256(_mm256_srl_epi32(c11, cnt), m8);
        const __m256i top = _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(a00, vx), _mm256_mullo_epi32(a10, wx)), vy);
        const __m256i bot = _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(a01, vx), _mm256_mullo_epi32(a11, wx)), wy);
        refl[c] = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_add_epi32(top, bot)), k);
      }
    }
    __m256 bgr[3];
    for (int c = 0; c < 3; ++c) bgr[c] = _mm256_and_ps(_mm256_add_ps(_mm256_mul_ps(refl[c], diff), spec), fin);
    if (sigma > 0) {
      // splitmix64(noise_key + i) for the 8 pixels, 4 per vector, and the noise's bit fields.
      const std::uint64_t key = f.noise_key + i0;
      const __m256i r0 = splitmix64_4(_mm256_add_epi64(_mm256_set1_epi64x(static_cast<long long>(key)), _mm256_setr_epi64x(0, 1, 2, 3)));
      const __m256i r1 = splitmix64_4(_mm256_add_epi64(_mm256_set1_epi64x(static_cast<long long>(key)), _mm256_setr_epi64x(4, 5, 6, 7)));
      if (grey) {
        _mm256_store_ps(noise[0], normal_from_fields(r0, r1, 0, 16, 32, 48, 0xFFFF, 131070.0f, 1.0f / 37837.2f));
      } else {
        _mm256_store_ps(noise[0], normal_from_fields(r0, r1, 0, 7, 14, -1, 127, 190.5f, 1.0f / 63.9980f));
        _mm256_store_ps(noise[1], normal_from_fields(r0, r1, 21, 28, 35, -1, 127, 190.5f, 1.0f / 63.9980f));
        _mm256_store_ps(noise[2], normal_from_fields(r0, r1, 42, 49, 56, -1, 127, 190.5f, 1.0f / 63.9980f));
      }
    }
    const __m256 sig = _mm256_set1_ps(sigma);
    if (grey) {
      __m256 gv = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_set1_ps(0.114f), bgr[0]), _mm256_mul_ps(_mm256_set1_ps(0.587f), bgr[1])),
                                _mm256_mul_ps(_mm256_set1_ps(0.299f), bgr[2]));
      if (sigma > 0) gv = _mm256_add_ps(gv, _mm256_mul_ps(sig, _mm256_load_ps(noise[0])));
      // cvRound, then saturate_cast<uchar> (clamp to [0, 255]) by unsigned saturating packs.
      const __m128i g16 = pack_u16(_mm256_cvtps_epi32(gv));
      _mm_storel_epi64(reinterpret_cast<__m128i*>(row + u0), _mm_packus_epi16(g16, g16));
    } else {
      __m128i c16[3];
      for (int c = 0; c < 3; ++c) {
        __m256 x = bgr[c];
        if (sigma > 0) x = _mm256_add_ps(x, _mm256_mul_ps(sig, _mm256_load_ps(noise[c])));
        c16[c] = pack_u16(_mm256_cvtps_epi32(x));  // cvRound, saturated as saturate_cast<uchar>
      }
      // B0-7 G0-7 and R0-7 interleaved to B0 G0 R0 B1 ... R7 (24 bytes).
      const __m128i bg = _mm_packus_epi16(c16[0], c16[1]), r = _mm_packus_epi16(c16[2], c16[2]);
      const __m128i lo = _mm_or_si128(_mm_shuffle_epi8(bg, _mm_setr_epi8(0, 8, -1, 1, 9, -1, 2, 10, -1, 3, 11, -1, 4, 12, -1, 5)),
                                      _mm_shuffle_epi8(r, _mm_setr_epi8(-1, -1, 0, -1, -1, 1, -1, -1, 2, -1, -1, 3, -1, -1, 4, -1)));
      const __m128i hi = _mm_or_si128(_mm_shuffle_epi8(bg, _mm_setr_epi8(13, -1, 6, 14, -1, 7, 15, -1, -1, -1, -1, -1, -1, -1, -1, -1)),
                                      _mm_shuffle_epi8(r, _mm_setr_epi8(-1, 5, -1, -1, 6, -1, -1, 7, -1, -1, -1, -1, -1, -1, -1, -1)));
      std::uint8_t* out = row + 3 * u0;
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out), lo);
      _mm_storel_epi64(reinterpret_cast<__m128i*>(out + 16), hi);
    }
  }
  return 8 * n_blocks;
}
#endif

void StereoRenderer::Impl::complete_eye(int e, cv::Mat& image) {
  Eye& eye = eyes[e];
  if (eye.shaded_all) return;
  if (!eye.completable || image.size() != calib.image_size || image.type() != (options.color == ColorMode::Grey ? CV_8UC1 : CV_8UC3))
    throw InvalidArgument("image", "is not the last render of this eye (complete() follows the render it completes)");
#ifdef MCSCAN_SIM_AVX2
  EyeFrame f;
  f.e = e;
  f.o = eye.last_o;
  f.light = eye.last_light;
  f.defo = eye.last_defo;
  f.region = eye.rendered;
  f.shade = &eye.shaded;
  f.noise_key = eye.last_noise_key;
  f.out = &image;
  const int bands = pool->threads() == 1 ? 1 : 4 * pool->threads();
  const int y = f.region.y, h = f.region.height;
  pool->run(bands, [&](int b) {
    std::size_t n0 = 0, n1 = 0, n2 = 0;
    for (int v = y + h * b / bands; v < y + h * (b + 1) / bands; ++v)
      row_avx2(f, v, f.region.x, f.region.br().x, image.ptr<std::uint8_t>(v), eye.depth.ptr<float>(v), &n0, &n1, &n2, true);
  });
  // The overlay on the pixels just shaded (it drew the shaded ones with the render).
  if (clipped_overlay) clipped_overlay(e, eye.last_t_frames, image, eye.depth, &eye.shaded, false);
#endif
  eye.shaded_all = true;
  eye.shaded.clear();
}

void StereoRenderer::Impl::setup_indent(double t_frames) {
  grid.ind_on = false;
  lipschitz = base_lipschitz;
  for (int e = 0; e < 2; ++e) ind_v0[e] = ind_v1[e] = 0;
  if (!indenter) return;
  const Indenter ind = indenter(t_frames);
  if (!ind.active) return;
  ind.validate();
  const Eigen::Matrix3d& r = ind.surface_from_transducer.linear();
  const Eigen::Vector3d o = ind.surface_from_transducer.translation();
  const Eigen::Vector3d n = r.col(2);
  if (indenter_max_slope(ind) == 0.0) return;  // not facing down into the tissue
  const double gpx = -n.x() / n.z(), gpy = -n.y() / n.z(), k = 1.0 + std::hypot(gpx, gpy);
  grid.ind_on = true;
  for (int i = 0; i < 3; ++i) {
    grid.ind_o[i] = static_cast<float>(o(i));
    grid.ind_r0[i] = static_cast<float>(r(i, 0));
    grid.ind_r1[i] = static_cast<float>(r(i, 1));
  }
  grid.ind_gp[0] = static_cast<float>(gpx);
  grid.ind_gp[1] = static_cast<float>(gpy);
  grid.ind_hw = static_cast<float>(ind.half_width_mm);
  grid.ind_hl = static_cast<float>(ind.half_length_mm);
  grid.ind_rr = static_cast<float>(ind.falloff_mm);
  grid.ind_k = static_cast<float>(k);
  lipschitz = std::max(base_lipschitz, 1.05 * indenter_max_slope(ind) + 0.02);
  // Where the surface can be pressed: within `grow` of the face, the wall having climbed from
  // the lowest face corner to the highest tissue by then; heights from the face plane up.
  double zmin = 1e9;
  for (double sx : {-1.0, 1.0})
    for (double sy : {-1.0, 1.0})
      zmin = std::min(zmin, (o + r.col(0) * (sx * ind.half_width_mm) + r.col(1) * (sy * ind.half_length_mm)).z());
  const double grow = std::min(60.0, std::max(0.0, max_height - zmin) + k * ind.falloff_mm + 1.0);
  std::vector<cv::Point3f> corners;
  const Eigen::Isometry3d cam_from_surface = scene.cam_from_surface(t_frames);
  for (double sx : {-1.0, 1.0})
    for (double sy : {-1.0, 1.0}) {
      const Eigen::Vector3d p =
          o + r.col(0) * (sx * (ind.half_width_mm + grow)) + r.col(1) * (sy * (ind.half_length_mm + grow));
      for (double z : {p.z() - 1.0, max_height}) {
        const Eigen::Vector3d c = cam_from_surface * Eigen::Vector3d(p.x(), p.y(), z);
        corners.emplace_back(static_cast<float>(c.x()), static_cast<float>(c.y()), static_cast<float>(c.z()));
      }
    }
  const int h = calib.image_size.height;
  for (int e = 0; e < 2; ++e) {
    cv::Mat rvec, tvec;
    if (e == 0) {
      rvec = cv::Mat::zeros(3, 1, CV_64F);
      tvec = cv::Mat::zeros(3, 1, CV_64F);
    } else {
      cv::Rodrigues(calib.R, rvec);
      tvec = calib.T.clone();
    }
    bool behind = false;
    for (const auto& c : corners)
      if (c.z < 1.0f) behind = true;  // both eyes look along +z_C, 5 mm apart
    if (behind) {
      ind_v0[e] = 0;
      ind_v1[e] = h;
      continue;
    }
    std::vector<cv::Point2f> px;
    cv::projectPoints(corners, rvec, tvec, e == 0 ? calib.M1 : calib.M2, e == 0 ? calib.D1 : calib.D2, px);
    float v0 = 1e9f, v1 = -1e9f;
    for (const auto& p : px) {
      v0 = std::min(v0, p.y);
      v1 = std::max(v1, p.y);
    }
    ind_v0[e] = std::clamp(static_cast<int>(std::floor(v0)) - 8, 0, h);
    ind_v1[e] = std::clamp(static_cast<int>(std::ceil(v1)) + 9, 0, h);
  }
}

void StereoRenderer::Impl::render_frame(std::initializer_list<int> which, double t_frames, cv::Mat* outs[2]) {
  const SceneOptions& so = scene.options();
  if (so.motion_blur > 0) {
    // Sub-frames over the exposure, centred on t; the centre one last (its depth and hints are
    // the frame's). Noise scaled by sqrt(K) so the mean keeps the sensor's sigma.
    const int k_n = so.motion_blur_samples;
    const float sigma0 = noise_sigma;
    noise_sigma = sigma0 * std::sqrt(static_cast<float>(k_n));
    std::vector<int> order;
    for (int k = 0; k < k_n; ++k)
      if (k != k_n / 2) order.push_back(k);
    order.push_back(k_n / 2);
    cv::Mat acc[2], sub[2];
    cv::Mat* sub_outs[2] = {&sub[0], &sub[1]};
    for (int k : order) {
      const double tk = t_frames + so.motion_blur * (static_cast<double>(k) / (k_n - 1) - 0.5);
      render_eyes(which, tk, sub_outs);
      for (int e : which) {
        if (acc[e].empty()) acc[e] = cv::Mat::zeros(sub[e].size(), CV_32FC(sub[e].channels()));
        cv::accumulate(sub[e], acc[e]);
      }
    }
    noise_sigma = sigma0;
    for (int e : which) acc[e].convertTo(*outs[e], sub[e].type(), 1.0 / k_n);
    setup_indent(t_frames);
  } else {
    render_eyes(which, t_frames, outs);
  }
  for (int e : which) {
    cv::Mat& img = *outs[e];
    eyes[e].last_t_frames = t_frames;
    if (clipped_overlay) clipped_overlay(e, t_frames, img, eyes[e].depth, eyes[e].shaded_all ? nullptr : &eyes[e].shaded, true);
    else if (overlay) overlay(e, t_frames, img, eyes[e].depth);
    if (so.illumination_drift > 0) {
      const double t_s = t_frames / so.fps;
      const double gain = 1.0 + so.illumination_drift * std::sin(2.0 * M_PI * t_s / so.illumination_period_s);
      img.convertTo(img, -1, gain);
    }
    if (so.jpeg_quality > 0) {
      std::vector<std::uint8_t> buf;
      io::encode_image(".jpg", img, buf, {cv::IMWRITE_JPEG_QUALITY, so.jpeg_quality});
      img = io::decode_image(buf, img.channels() == 1 ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR);
    }
  }
}

void StereoRenderer::render(double t_frames, cv::Mat& left, cv::Mat& right) {
  if (!std::isfinite(t_frames)) throw InvalidArgument("t_frames", "must be finite");
  cv::Mat* outs[2] = {&left, &right};
  impl_->render_frame({0, 1}, t_frames, outs);
  ++impl_->stats.frames;
  std::size_t risky = 0;
  for (const auto& eye : impl_->eyes) risky += static_cast<std::size_t>(std::count(eye.risky.begin(), eye.risky.end(), 1));
  impl_->stats.risky_pixels = risky;
}

void StereoRenderer::render_left(double t_frames, cv::Mat& left) {
  if (!std::isfinite(t_frames)) throw InvalidArgument("t_frames", "must be finite");
  cv::Mat* outs[2] = {&left, nullptr};
  impl_->render_frame({0}, t_frames, outs);
  // The right eye's depths are now stale as starting points: its next render marches fully.
  impl_->eyes[1].hints_valid = false;
  ++impl_->stats.frames;
}

const cv::Mat& StereoRenderer::depth(int eye) const {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  return impl_->eyes[eye].depth;
}

void StereoRenderer::set_overlay(OverlayFn overlay) {
  impl_->overlay = std::move(overlay);
  impl_->clipped_overlay = nullptr;
}
void StereoRenderer::set_clipped_overlay(ClippedOverlayFn overlay) {
  impl_->clipped_overlay = std::move(overlay);
  impl_->overlay = nullptr;
  if (impl_->clipped_overlay)  // also the plain hook (partial_shading_ok: an overlay that can draw parts)
    impl_->overlay = [](int, double, cv::Mat&, const cv::Mat&) {};
}
void StereoRenderer::set_shade_rects(int eye, const std::optional<std::vector<cv::Rect>>& rects) {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  Impl::Eye& e = impl_->eyes[eye];
  e.shade_all = !rects.has_value();
  e.shade.clear();
  if (!rects) return;
  const cv::Rect image(cv::Point(0, 0), impl_->calib.image_size);
  for (const cv::Rect& r0 : *rects) {
    const cv::Rect r = r0 & image;
    if (r.empty()) continue;
    // Grown to 16-pixel columns and rows (whole kernel blocks).
    const int x0 = r.x / 16 * 16, y0 = r.y / 16 * 16;
    const int x1 = std::min(image.width, (r.br().x + 15) / 16 * 16), y1 = std::min(image.height, (r.br().y + 15) / 16 * 16);
    e.shade.emplace_back(x0, y0, x1 - x0, y1 - y0);
  }
}
bool StereoRenderer::shaded_all(int eye) const {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  return impl_->eyes[eye].shaded_all;
}
bool StereoRenderer::shaded(int eye, const cv::Rect& rect) const {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  const Impl::Eye& e = impl_->eyes[eye];
  if (e.shaded_all) return true;
  // Every pixel of rect in one of the shaded rects (a rect in the union of several: by rows).
  const cv::Rect r = rect & e.rendered;
  if (r != rect) return false;
  for (int v = r.y; v < r.br().y; ++v) {
    int u = r.x;
    bool progress = true;
    while (u < r.br().x && progress) {
      progress = false;
      for (const cv::Rect& s : e.shaded)
        if (v >= s.y && v < s.br().y && u >= s.x && u < s.br().x) {
          u = s.br().x;
          progress = true;
        }
    }
    if (u < r.br().x) return false;
  }
  return true;
}
void StereoRenderer::complete(int eye, cv::Mat& image) {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  impl_->complete_eye(eye, image);
}
void StereoRenderer::set_indenter(IndenterFn indenter) { impl_->indenter = std::move(indenter); }
void StereoRenderer::set_always_march(bool on) { impl_->always_march = on; }
void StereoRenderer::set_region(int eye, const cv::Rect& region) {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  const cv::Rect image(cv::Point(0, 0), impl_->calib.image_size);
  const cv::Rect r = region & image;
  if (r.empty()) {
    impl_->eyes[eye].region = cv::Rect();
    return;
  }
  // Grown to 16-pixel columns and rows (whole 8-pixel kernel blocks, whole JPEG macroblocks).
  const int x0 = r.x / 16 * 16, y0 = r.y / 16 * 16;
  const int x1 = std::min(image.width, (r.br().x + 15) / 16 * 16), y1 = std::min(image.height, (r.br().y + 15) / 16 * 16);
  const cv::Rect a(x0, y0, x1 - x0, y1 - y0);
  impl_->eyes[eye].region = a == image ? cv::Rect() : a;
}
cv::Rect StereoRenderer::region(int eye) const {
  if (eye != 0 && eye != 1) throw InvalidArgument("eye", "must be 0 (left) or 1 (right)");
  return impl_->region_of(eye);
}
void StereoRenderer::set_simd(bool on) {
#ifdef MCSCAN_SIM_AVX2
  impl_->use_avx2 = on && __builtin_cpu_supports("avx2");
#else
  (void)on;
#endif
}
const RenderStats& StereoRenderer::stats() const { return impl_->stats; }
const io::StereoCalibration& StereoRenderer::calibration() const { return impl_->calib; }

}  // namespace mcscan::sim
