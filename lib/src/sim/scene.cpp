#include "mcscan/sim/scene.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>

#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/motion/pca.h"
#include "mcscan/motion/trace.h"
#include "rng.h"

namespace mcscan::sim {

using detail::mix_seed;
using detail::Rng;

// ---------------------------------------------------------------- names

namespace {
std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}
}  // namespace

SceneName parse_scene_name(const std::string& name) {
  const std::string n = lower(name);
  if (n == "phantom" || n == "phantom1") return {SceneKind::Phantom, 1};
  if (n == "phantom2") return {SceneKind::Phantom, 2};
  if (n == "exvivo" || n == "ex-vivo" || n == "ex_vivo") return {SceneKind::ExVivo, 1};
  throw InvalidArgument("scene", "unknown scene '" + name + "' (valid: phantom, phantom2, exvivo)");
}

std::string format_scene_name(SceneKind kind, int variant) {
  if (kind == SceneKind::ExVivo) return "exvivo";
  return variant == 2 ? "phantom2" : "phantom";
}

std::string to_string(SceneKind kind) { return kind == SceneKind::ExVivo ? "exvivo" : "phantom"; }

Axis parse_axis(const std::string& name) {
  const std::string n = lower(name);
  if (n == "x") return Axis::X;
  if (n == "y") return Axis::Y;
  if (n == "z") return Axis::Z;
  throw InvalidArgument("axis", "unknown axis '" + name + "' (valid: x, y, z)");
}

std::string to_string(Axis axis) {
  switch (axis) {
    case Axis::X: return "x";
    case Axis::Y: return "y";
    case Axis::Z: return "z";
  }
  return "?";
}

void SceneOptions::validate() const {
  auto finite = [](double v) { return std::isfinite(v); };
  if (kind == SceneKind::Phantom && variant != 1 && variant != 2)
    throw InvalidArgument("variant", "phantom variant must be 1 or 2 (got " + std::to_string(variant) + ")");
  if (kind == SceneKind::ExVivo && variant != 1)
    throw InvalidArgument("variant", "exvivo has one variant (got " + std::to_string(variant) + ")");
  if (profile < 1 || profile > 3)
    throw InvalidArgument("profile", "must be 1, 2 or 3 (got " + std::to_string(profile) + ")");
  if (!finite(fps) || fps <= 0 || fps > 1000) throw InvalidArgument("fps", "must be in (0, 1000]");
  if (!finite(image_noise_sigma) || image_noise_sigma < 0 || image_noise_sigma > 64)
    throw InvalidArgument("image_noise_sigma", "must be in [0, 64] grey levels");
  if (!finite(period_jitter) || period_jitter < 0 || period_jitter > 0.3)
    throw InvalidArgument("period_jitter", "must be in [0, 0.3] (relative std per cycle)");
  if (!finite(amplitude_jitter) || amplitude_jitter < 0 || amplitude_jitter > 0.5)
    throw InvalidArgument("amplitude_jitter", "must be in [0, 0.5] (relative std per cycle)");
  if (!finite(deformation_mm) || deformation_mm < 0 || deformation_mm > 3)
    throw InvalidArgument("deformation_mm", "must be in [0, 3] mm");
  if (!motion_trace.empty() && !motion_trace_mm.empty())
    throw InvalidArgument("motion_trace", "give a trace file or samples, not both");
  if (motion_trace_t_s.size() != motion_trace_mm.size())
    throw InvalidArgument("motion_trace_t_s", "needs one time per sample of motion_trace_mm (" +
                                                  std::to_string(motion_trace_t_s.size()) + " vs " +
                                                  std::to_string(motion_trace_mm.size()) + ")");
  if (!motion_trace_mm.empty()) {
    if (motion_trace_mm.size() < 8) throw InvalidArgument("motion_trace_mm", "needs at least 8 samples");
    for (std::size_t i = 0; i < motion_trace_mm.size(); ++i) {
      if (!finite(motion_trace_mm[i]) || !finite(motion_trace_t_s[i]))
        throw InvalidArgument("motion_trace_mm", "sample " + std::to_string(i) + " is not finite");
      if (i > 0 && !(motion_trace_t_s[i] > motion_trace_t_s[i - 1]))
        throw InvalidArgument("motion_trace_t_s", "must increase (sample " + std::to_string(i) + ")");
    }
  }
  if (!finite(motion_trace_start_s) || motion_trace_start_s < 0)
    throw InvalidArgument("motion_trace_start_s", "must be >= 0 s");
  if (!finite(motion_trace_amplitude_mm) || motion_trace_amplitude_mm < 0 || motion_trace_amplitude_mm > 30)
    throw InvalidArgument("motion_trace_amplitude_mm", "must be in [0, 30] mm (0: the profile's b)");
  if (!finite(specular) || specular > 2) throw InvalidArgument("specular", "must be <= 2 (< 0: the material's)");
  if (!finite(motion_blur) || motion_blur < 0 || motion_blur > 1)
    throw InvalidArgument("motion_blur", "must be in [0, 1] (exposure / frame period)");
  if (motion_blur_samples < 2 || motion_blur_samples > 16)
    throw InvalidArgument("motion_blur_samples", "must be in [2, 16]");
  if (jpeg_quality < 0 || jpeg_quality > 100)
    throw InvalidArgument("jpeg_quality", "must be in [0, 100] (0: no compression)");
  if (!finite(illumination_drift) || illumination_drift < 0 || illumination_drift > 0.5)
    throw InvalidArgument("illumination_drift", "must be in [0, 0.5] (relative gain change)");
  if (!finite(illumination_period_s) || illumination_period_s < 1 || illumination_period_s > 3600)
    throw InvalidArgument("illumination_period_s", "must be in [1, 3600] s");
}

bool Tumour::contains(const Eigen::Vector3d& p_in_surface) const {
  const Eigen::Vector3d q = surface_from_tumour.inverse() * p_in_surface;
  return (q.array() / radii_mm.array()).matrix().squaredNorm() <= 1.0;
}

// ---------------------------------------------------------------- construction

namespace {

Eigen::Matrix3d axis_angle(const Eigen::Vector3d& axis, double angle) {
  return Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
}

// S (or D) looking back at the camera: x_S -> x_C, y_S -> -y_C, z_S -> -z_C, then tilted by
// `tilt` about an axis in the image plane at angle `azimuth`, and spun by `spin` about z_S.
Eigen::Matrix3d facing_camera(double tilt, double azimuth, double spin) {
  const Eigen::Matrix3d r0 = axis_angle(Eigen::Vector3d::UnitX(), M_PI);
  const Eigen::Vector3d tilt_axis(std::cos(azimuth), std::sin(azimuth), 0.0);
  return axis_angle(tilt_axis, tilt) * r0 * axis_angle(Eigen::Vector3d::UnitZ(), spin);
}

}  // namespace

Scene::Scene(const SceneOptions& options) : options_(options) {
  options_.validate();
  const bool exvivo = options_.kind == SceneKind::ExVivo;
  const int variant = options_.variant;

  // Shape: fixed per scene kind/variant (these are physical objects), small seeded lumps.
  Rng shape_rng(mix_seed(options_.seed, 1));
  if (exvivo) {  // a liver lobe: broad, flatter, slightly skewed
    dome_height_mm_ = 11.0; dome_ax_mm_ = 32.0; dome_ay_mm_ = 26.0; dome_rot_rad_ = 0.12;
    indent_x_ = -18; indent_y_ = 14; indent_s_ = 9; indent_depth_ = 2.0;
    material_.tint_bgr = {0.20, 0.24, 0.62};
    material_.specular = 0.55;
    material_.shininess = 60.0;
    material_.ambient = 0.06;
    tex_base_ = 0.50; tex_contrast_ = 0.28;
  } else if (variant == 1) {  // kidney phantom 1: elongated, hilum indent on one long side
    dome_height_mm_ = 12.0; dome_ax_mm_ = 30.0; dome_ay_mm_ = 22.0; dome_rot_rad_ = 0.0;
    indent_x_ = 2; indent_y_ = 21; indent_s_ = 7; indent_depth_ = 4.0;
    material_.tint_bgr = {0.66, 0.70, 0.96};
    material_.specular = 0.0;  // matte PVA
    material_.shininess = 12.0;
    tex_base_ = 0.64; tex_contrast_ = 0.42;
  } else {  // kidney phantom 2: shorter and rounder, taller, indent on the other side
    dome_height_mm_ = 14.0; dome_ax_mm_ = 27.0; dome_ay_mm_ = 24.0; dome_rot_rad_ = -0.2;
    indent_x_ = -4; indent_y_ = -22; indent_s_ = 8; indent_depth_ = 3.0;
    material_.tint_bgr = {0.60, 0.72, 0.93};
    material_.specular = 0.0;  // matte PVA
    material_.shininess = 12.0;
    tex_base_ = 0.60; tex_contrast_ = 0.45;
  }
  if (options_.specular >= 0) material_.specular = options_.specular;
  tray_height_mm_ = -dome_height_mm_;
  for (int i = 0; i < 4; ++i) {
    Bump b;
    b.x = shape_rng.uniform(-0.5, 0.5) * dome_ax_mm_;
    b.y = shape_rng.uniform(-0.5, 0.5) * dome_ay_mm_;
    b.sx = shape_rng.uniform(5.0, 10.0);
    b.sy = shape_rng.uniform(5.0, 10.0);
    b.amp = shape_rng.uniform(-1.2, 1.2);
    bumps_.push_back(b);
  }

  // Texture: seeded permutation table for gradient noise.
  Rng tex_rng(mix_seed(options_.seed, 2));
  perm_.resize(512);
  for (int i = 0; i < 256; ++i) perm_[i] = static_cast<std::uint8_t>(i);
  for (int i = 255; i > 0; --i) std::swap(perm_[i], perm_[tex_rng.next() % static_cast<std::uint64_t>(i + 1)]);
  for (int i = 0; i < 256; ++i) perm_[256 + i] = perm_[i];

  // Poses (seeded): tissue 55-62 mm in front of the camera, tilted 15-25 deg.
  Rng pose_rng(mix_seed(options_.seed, 3));
  {
    const double tilt = pose_rng.uniform(15.0, 25.0) * M_PI / 180.0;
    const double azimuth = pose_rng.uniform(0.0, 2.0 * M_PI);
    const double spin = pose_rng.uniform(-15.0, 15.0) * M_PI / 180.0;
    cam_from_surface_ref_.linear() = facing_camera(tilt, azimuth, spin);
    cam_from_surface_ref_.translation() =
        Eigen::Vector3d(pose_rng.uniform(-2.0, 2.0), pose_rng.uniform(-2.0, 2.0), pose_rng.uniform(55.0, 62.0));
  }
  {
    // The device stands on the table under the tissue: roughly facing the camera as well, but
    // at its own tilt and with an arbitrary rotation about its vertical.
    const double tilt = pose_rng.uniform(10.0, 35.0) * M_PI / 180.0;
    const double azimuth = pose_rng.uniform(0.0, 2.0 * M_PI);
    const double spin = pose_rng.uniform(0.0, 2.0 * M_PI);
    cam_from_device_ = facing_camera(tilt, azimuth, spin);
  }

  // Motion: Eq. (1) with the profile's tau and b, n = 3, z0 = 0 and a seeded phase.
  Rng motion_rng(mix_seed(options_.seed, 4));
  truth_ = motion::paper_profile(options_.profile, options_.fps);
  truth_.z0_mm = 0.0;
  truth_.phi_rad = motion_rng.uniform(0.0, M_PI);
  truth_.validate();
  {
    // Cycles run from exhale to exhale; the first starts at the nominal exhale in (-tau, 0].
    const double tau = truth_.tau_frames;
    const double base = tau * (truth_.phi_rad / M_PI + 0.5);
    double start = base - tau * std::ceil(base / tau);
    const double horizon = 3600.0 * options_.fps;  // one hour of jittered cycles
    while (start <= horizon) {
      Cycle c;
      c.start_frames = start;
      c.tau_frames = tau * std::clamp(1.0 + options_.period_jitter * motion_rng.normal(), 0.5, 1.5);
      c.b_mm = truth_.b_mm * std::clamp(1.0 + options_.amplitude_jitter * motion_rng.normal(), 0.0, 2.0);
      if (options_.period_jitter == 0.0) c.tau_frames = tau;
      if (options_.amplitude_jitter == 0.0) c.b_mm = truth_.b_mm;
      cycles_.push_back(c);
      start += c.tau_frames;
    }
    max_excursion_mm_ = 0.0;
    for (const Cycle& c : cycles_) max_excursion_mm_ = std::max(max_excursion_mm_, c.b_mm);
  }
  if (options_.trace_driven()) setup_trace();

  // Tumours: sizes fixed per variant (8-15 mm across), positions and orientations seeded a little.
  Rng tumour_rng(mix_seed(options_.seed, 5));
  auto add_tumour = [&](double x, double y, double depth, Eigen::Vector3d radii, double echo) {
    x += tumour_rng.uniform(-2.0, 2.0);
    y += tumour_rng.uniform(-2.0, 2.0);
    Tumour t;
    t.surface_from_tumour.linear() =
        axis_angle(Eigen::Vector3d::UnitZ(), tumour_rng.uniform(0.0, M_PI)) *
        axis_angle(Eigen::Vector3d::UnitX(), tumour_rng.uniform(-0.2, 0.2));
    t.surface_from_tumour.translation() = Eigen::Vector3d(x, y, height_mm(x, y) - depth);
    t.radii_mm = radii;
    t.echogenicity = echo;
    tumours_.push_back(t);
  };
  if (exvivo) {
    add_tumour(3.0, -2.0, 13.0, {7.5, 5.5, 5.5}, 0.45);  // an olive, ~15 x 11 mm
  } else if (variant == 1) {
    add_tumour(-9.0, 2.0, 12.0, {6.0, 5.0, 5.0}, 1.9);
    add_tumour(10.0, -4.0, 16.0, {4.5, 4.0, 4.0}, 1.6);
  } else {
    add_tumour(6.0, 4.0, 11.0, {7.0, 5.5, 5.0}, 0.4);
    add_tumour(-10.0, -6.0, 17.0, {4.0, 4.0, 4.0}, 2.0);
  }

  // Bounds used by the renderer's ray marching.
  double max_slope = 0.0, max_h = tray_height_mm_;
  for (double y = -45; y <= 45; y += 0.25)
    for (double x = -50; x <= 50; x += 0.25) {
      max_slope = std::max(max_slope, height_gradient(x, y).norm());
      max_h = std::max(max_h, height_mm(x, y));
    }
  Eigen::Vector2d wg;
  double max_wslope = 0.0;
  for (double y = -45; y <= 45; y += 0.5)
    for (double x = -50; x <= 50; x += 0.5) {
      deformation_weight(x, y, &wg);
      max_wslope = std::max(max_wslope, wg.norm());
    }
  const double max_s = options_.trace_driven() ? max_excursion_mm_ / trace_scale_mm_
                       : options_.amplitude_jitter > 0 ? 2.0 : 1.0;
  max_slope_ = 1.05 * max_slope + options_.deformation_mm * max_s * max_wslope + 0.02;
  max_height_mm_ = max_h + options_.deformation_mm * max_s + 0.1;
}

// ---------------------------------------------------------------- surface

namespace {
// Dome profile (1 - r2)^2 for r2 < 1 (C1 at the rim), its derivative d/d r2.
inline void dome_profile(double r2, double* f, double* df) {
  if (r2 >= 1.0) {
    *f = 0.0;
    *df = 0.0;
    return;
  }
  const double a = 1.0 - r2;
  *f = a * a;
  *df = -2.0 * a;
}
}  // namespace

// Height and gradient together (one implementation for both public functions).
void Scene::eval_height(double x, double y, double* h, double* gx, double* gy) const {
  const double c = std::cos(dome_rot_rad_), s = std::sin(dome_rot_rad_);
  const double ax = dome_ax_mm_, ay = dome_ay_mm_;
  const double u = (c * x + s * y) / ax, v = (-s * x + c * y) / ay;
  const double r2 = u * u + v * v;
  double f, df;
  dome_profile(r2, &f, &df);
  const double r2x = 2.0 * u * c / ax - 2.0 * v * s / ay;
  const double r2y = 2.0 * u * s / ax + 2.0 * v * c / ay;
  // Shape modulation inside the dome: seeded lumps and the indent, faded by the same profile.
  double m = 0.0, mx = 0.0, my = 0.0;
  auto add_gauss = [&](double bx, double by, double sx, double sy, double amp) {
    const double dx = (x - bx) / sx, dy = (y - by) / sy;
    const double g = amp * std::exp(-0.5 * (dx * dx + dy * dy));
    m += g;
    mx += -g * dx / sx;
    my += -g * dy / sy;
  };
  for (const auto& b : bumps_) add_gauss(b.x, b.y, b.sx, b.sy, b.amp);
  add_gauss(indent_x_, indent_y_, indent_s_, indent_s_, -indent_depth_);
  const double amp = dome_height_mm_ + m;
  *h = tray_height_mm_ + amp * f;
  if (gx) *gx = mx * f + amp * df * r2x;
  if (gy) *gy = my * f + amp * df * r2y;
}

double Scene::height_mm(double x, double y) const {
  double h;
  eval_height(x, y, &h, nullptr, nullptr);
  return h;
}

Eigen::Vector2d Scene::height_gradient(double x, double y) const {
  double h, gx, gy;
  eval_height(x, y, &h, &gx, &gy);
  return {gx, gy};
}

Eigen::Vector3d Scene::surface_normal(double x, double y) const {
  const Eigen::Vector2d g = height_gradient(x, y);
  return Eigen::Vector3d(-g.x(), -g.y(), 1.0).normalized();
}

Eigen::Vector3d Scene::surface_point(double x, double y) const { return {x, y, height_mm(x, y)}; }

bool Scene::on_tissue(double x, double y) const {
  const double c = std::cos(dome_rot_rad_), s = std::sin(dome_rot_rad_);
  const double u = (c * x + s * y) / dome_ax_mm_, v = (-s * x + c * y) / dome_ay_mm_;
  return u * u + v * v < 1.0;
}

// ---------------------------------------------------------------- texture

namespace {
inline double fade(double t) { return t * t * t * (t * (t * 6.0 - 15.0) + 10.0); }
inline double grad2(int hash, double x, double y) {
  // 8 gradient directions
  switch (hash & 7) {
    case 0: return x + y;
    case 1: return x - y;
    case 2: return -x + y;
    case 3: return -x - y;
    case 4: return x;
    case 5: return -x;
    case 6: return y;
    default: return -y;
  }
}
inline double smoothstep(double e0, double e1, double x) {
  const double t = std::clamp((x - e0) / (e1 - e0), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}
}  // namespace

// 2D gradient (Perlin) noise in about [-1, 1], lattice spacing 1.
double Scene::noise(double x, double y, int octave_seed) const {
  x += 37.1 * octave_seed;
  y += 91.7 * octave_seed;
  const double fx = std::floor(x), fy = std::floor(y);
  const int xi = static_cast<int>(static_cast<long long>(fx) & 255);
  const int yi = static_cast<int>(static_cast<long long>(fy) & 255);
  const double xf = x - fx, yf = y - fy;
  const double u = fade(xf), v = fade(yf);
  const int aa = perm_[perm_[xi] + yi], ab = perm_[perm_[xi] + yi + 1];
  const int ba = perm_[perm_[xi + 1] + yi], bb = perm_[perm_[xi + 1] + yi + 1];
  const double x1 = grad2(aa, xf, yf) + u * (grad2(ba, xf - 1, yf) - grad2(aa, xf, yf));
  const double x2 = grad2(ab, xf, yf - 1) + u * (grad2(bb, xf - 1, yf - 1) - grad2(ab, xf, yf - 1));
  return 0.7 * (x1 + v * (x2 - x1));
}

double Scene::fbm(double x, double y, double wavelength, int octaves, double gain) const {
  double sum = 0.0, amp = 1.0, norm = 0.0;
  for (int o = 0; o < octaves; ++o) {
    sum += amp * noise(x / wavelength, y / wavelength, o + 1);
    norm += amp;
    amp *= gain;
    wavelength *= 0.5;
  }
  return sum / norm;
}

double Scene::tissue_weight(double x, double y) const {
  const double c = std::cos(dome_rot_rad_), s = std::sin(dome_rot_rad_);
  const double u = (c * x + s * y) / dome_ax_mm_, v = (-s * x + c * y) / dome_ay_mm_;
  const double r = std::sqrt(u * u + v * v);
  return 1.0 - smoothstep(0.97, 1.02, r);
}

double Scene::albedo(double x, double y) const {
  // Tissue and tray blend over ~1.5 mm at the rim of the dome.
  const double w_tissue = tissue_weight(x, y);

  double tissue = 0.0;
  if (w_tissue > 0.0) {
    if (options_.kind == SceneKind::ExVivo) {
      // Liver: dark, lower-contrast mottling plus lobules (~1.5 mm cells) and fine grain.
      const double mott = fbm(x, y, 10.0, 3, 0.55);
      const double lob = noise(x / 1.6, y / 1.6, 11);
      const double fine = fbm(x, y, 1.2, 2, 0.5);
      tissue = tex_base_ + tex_contrast_ * (0.8 * mott + 0.9 * (std::abs(lob) - 0.2) + 0.6 * fine);
    } else {
      // PVA phantom: blotchy texture at several scales with small dark speckles.
      const double blotch = fbm(x, y, 12.0, 3, 0.6);
      const double mid = fbm(x, y, 3.0, 2, 0.6);
      const double fine = fbm(x, y, 1.0, 2, 0.6);
      const double speck = noise(x / 0.8, y / 0.8, 21);
      tissue = tex_base_ + tex_contrast_ * (0.9 * blotch + 0.8 * mid + 0.6 * fine) - 0.15 * smoothstep(0.3, 0.55, speck);
    }
  }
  double tray = 0.0;
  if (w_tissue < 1.0) {
    // Surgical drape / tray: woven-looking, bluish-grey in the renderer (same tint here).
    const double weave = std::sin(x * 2.0 * M_PI / 1.3) * std::sin(y * 2.0 * M_PI / 1.3);
    tray = 0.32 + 0.12 * fbm(x, y, 6.0, 4, 0.6) + 0.05 * weave;
  }
  return std::clamp(w_tissue * tissue + (1.0 - w_tissue) * tray, 0.0, 1.0);
}

// ---------------------------------------------------------------- deformation

double Scene::deformation_weight(double x, double y, Eigen::Vector2d* gradient) const {
  // A smooth Gaussian swelling centred on the dome, faded to zero at its rim.
  const double sx = 0.45 * dome_ax_mm_, sy = 0.45 * dome_ay_mm_;
  const double dx = x / sx, dy = y / sy;
  const double g = std::exp(-0.5 * (dx * dx + dy * dy));
  const double c = std::cos(dome_rot_rad_), s = std::sin(dome_rot_rad_);
  const double u = (c * x + s * y) / dome_ax_mm_, v = (-s * x + c * y) / dome_ay_mm_;
  double f, df;
  dome_profile(u * u + v * v, &f, &df);
  if (gradient) {
    const double r2x = 2.0 * u * c / dome_ax_mm_ - 2.0 * v * s / dome_ay_mm_;
    const double r2y = 2.0 * u * s / dome_ax_mm_ + 2.0 * v * c / dome_ay_mm_;
    gradient->x() = -g * dx / sx * f + g * df * r2x;
    gradient->y() = -g * dy / sy * f + g * df * r2y;
  }
  return g * f;
}

double Scene::inhale_fraction(double t_frames) const {
  if (!trace_offset_.empty()) return std::max(0.0, -trace_at(t_frames) / trace_scale_mm_);
  const Cycle* cyc = nullptr;
  const double c2n = cycle_cos2n(t_frames, &cyc);
  return c2n * (truth_.b_mm > 0 ? cyc->b_mm / truth_.b_mm : 1.0);
}

double Scene::deformation_mm(double x, double y, double t_frames) const {
  if (options_.deformation_mm == 0.0) return 0.0;
  return options_.deformation_mm * deformation_weight(x, y) * inhale_fraction(t_frames);
}

// ---------------------------------------------------------------- motion

namespace {

double percentile(std::vector<double> v, double q) {
  const auto k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

// Centred moving average over `half` samples each side (shrinking at the ends).
std::vector<double> moving_average(const std::vector<double>& x, int half) {
  std::vector<double> c(x.size() + 1, 0.0), out(x.size());
  for (std::size_t i = 0; i < x.size(); ++i) c[i + 1] = c[i] + x[i];
  const int n = static_cast<int>(x.size());
  for (int i = 0; i < n; ++i) {
    const int a = std::max(0, i - half), b = std::min(n, i + half + 1);
    out[i] = (c[b] - c[a]) / (b - a);
  }
  return out;
}

}  // namespace

// A recorded trace as the scene's motion: 1-D (principal axis), resampled to the frame rate,
// exhale up (the plateau where breathing dwells), cycles detected by hysteresis on the detrended
// signal, scaled so the median cycle (exhale peak to inhale trough) is the requested amplitude.
void Scene::setup_trace() {
  std::vector<double> t_s, x;
  std::string what = "motion_trace_mm";
  if (!options_.motion_trace.empty()) {
    // A file, or a name under mcscan's data folder ("breathing/<file>.csv").
    std::string path = options_.motion_trace;
    if (!std::filesystem::exists(path) && std::filesystem::path(path).is_relative()) {
      try {
        path = data_path(path);
      } catch (const FileError&) {
      }
    }
    const motion::DisplacementTrace tr = motion::read_trace(path);
    t_s = tr.t_s;
    x = motion::principal_motion(tr.d_mm).projection_mm;
    what = options_.motion_trace;
  } else {
    t_s = options_.motion_trace_t_s;
    x = options_.motion_trace_mm;
  }
  const double fps = options_.fps;
  const double t_first = t_s.front() + options_.motion_trace_start_s;
  std::vector<double> u;
  for (std::size_t j = 0;; ++j) {
    const double t = t_first + static_cast<double>(j) / fps;
    if (t > t_s.back()) break;
    const auto it = std::upper_bound(t_s.begin(), t_s.end(), t);
    const std::size_t i1 = std::min<std::size_t>(static_cast<std::size_t>(it - t_s.begin()), t_s.size() - 1);
    const std::size_t i0 = i1 == 0 ? 0 : i1 - 1;
    const double a = t_s[i1] > t_s[i0] ? std::clamp((t - t_s[i0]) / (t_s[i1] - t_s[i0]), 0.0, 1.0) : 0.0;
    u.push_back(x[i0] + a * (x[i1] - x[i0]));
  }
  if (u.size() < static_cast<std::size_t>(std::ceil(3.0 * fps)))
    throw InvalidArgument("motion_trace_start_s", what + ": less than 3 s of trace left after skipping " +
                                                      std::to_string(options_.motion_trace_start_s) + " s");
  // Sign: exhale is the end breathing dwells at (more time in the top quarter of the range).
  {
    const std::vector<double> d = moving_average(u, static_cast<int>(std::lround(5.0 * fps)));
    std::vector<double> r(u.size());
    for (std::size_t i = 0; i < u.size(); ++i) r[i] = u[i] - d[i];
    const double lo = percentile(r, 0.05), hi = percentile(r, 0.95);
    std::size_t top = 0, bottom = 0;
    for (double v : r) {
      if (v > hi - 0.25 * (hi - lo)) ++top;
      if (v < lo + 0.25 * (hi - lo)) ++bottom;
    }
    if (bottom > top)
      for (double& v : u) v = -v;
  }
  // Cycles: hysteresis at 30 / 70 % of the detrended signal's 5-95 % range.
  const std::vector<double> sm = moving_average(u, static_cast<int>(std::lround(0.15 * fps)));
  const std::vector<double> trend = moving_average(sm, static_cast<int>(std::lround(5.0 * fps)));
  std::vector<double> r(u.size());
  for (std::size_t i = 0; i < u.size(); ++i) r[i] = sm[i] - trend[i];
  const double lo = percentile(r, 0.05), hi = percentile(r, 0.95);
  const double th_lo = lo + 0.3 * (hi - lo), th_hi = lo + 0.7 * (hi - lo);
  std::vector<double> peak_level, trough_level;
  trace_exhales_.clear();
  {
    // Exhale time: the smoothed signal's peak; levels: the raw extremes of each phase.
    int state = 0;  // 0 unknown, 1 above th_hi (exhale phase), -1 below th_lo (inhale phase)
    std::size_t best = 0;
    double peak = 0.0, trough = 0.0;
    for (std::size_t i = 0; i < r.size(); ++i) {
      if (state != 1 && r[i] > th_hi) {
        if (state == -1) trough_level.push_back(trough);
        state = 1;
        best = i;
        peak = u[i];
      } else if (state == 1 && r[i] < th_lo) {
        trace_exhales_.push_back(static_cast<double>(best));
        peak_level.push_back(peak);
        state = -1;
        trough = u[i];
      }
      if (state == 1 && sm[i] > sm[best]) best = i;
      if (state == 1) peak = std::max(peak, u[i]);
      if (state == -1) trough = std::min(trough, u[i]);
    }
  }
  double amp = percentile(u, 0.95) - percentile(u, 0.05), exhale_level = percentile(u, 0.95);
  if (trough_level.size() >= 2) {
    std::vector<double> amps;
    for (std::size_t k = 0; k < trough_level.size() && k + 1 < peak_level.size() + 1; ++k)
      amps.push_back(peak_level[k] - trough_level[k]);
    amp = percentile(amps, 0.5);
    exhale_level = percentile(peak_level, 0.5);
  }
  if (!(amp > 1e-9))
    throw InvalidArgument("motion_trace", what + ": the trace does not move (no breathing cycles)");
  const double target = options_.motion_trace_amplitude_mm > 0 ? options_.motion_trace_amplitude_mm : truth_.b_mm;
  trace_scale_mm_ = target;
  trace_offset_.resize(u.size());
  max_excursion_mm_ = 0.0;
  for (std::size_t i = 0; i < u.size(); ++i) {
    trace_offset_[i] = target * (u[i] - exhale_level) / amp;
    max_excursion_mm_ = std::max(max_excursion_mm_, std::abs(trace_offset_[i]));
  }
  // The nominal model: the median cycle period, the amplitude, the first exhale's phase.
  truth_.b_mm = target;
  if (trace_exhales_.size() >= 2) {
    std::vector<double> periods;
    for (std::size_t k = 1; k < trace_exhales_.size(); ++k) periods.push_back(trace_exhales_[k] - trace_exhales_[k - 1]);
    truth_.tau_frames = percentile(periods, 0.5);
  }
  if (!trace_exhales_.empty()) {
    const double phi = M_PI * trace_exhales_.front() / truth_.tau_frames - 0.5 * M_PI;
    truth_.phi_rad = phi - M_PI * std::floor(phi / M_PI);
  }
  truth_.validate();
}

double Scene::trace_at(double t_frames) const {
  // Mirrored continuation: forward over [0, n], backward over [n, 2n], and so on.
  const double n = static_cast<double>(trace_offset_.size() - 1);
  double t = std::fmod(std::abs(t_frames), 2.0 * n);
  if (t > n) t = 2.0 * n - t;
  const auto i0 = static_cast<std::size_t>(std::floor(t));
  const std::size_t i1 = std::min(i0 + 1, trace_offset_.size() - 1);
  const double a = t - static_cast<double>(i0);
  return trace_offset_[i0] + a * (trace_offset_[i1] - trace_offset_[i0]);
}

const Scene::Cycle& Scene::cycle_at(double t_frames) const {
  // Before the first or after the last stored cycle the motion continues with the last known
  // cycle's shape (only reached beyond an hour of simulated time).
  if (t_frames < cycles_.front().start_frames) return cycles_.front();
  auto it = std::upper_bound(cycles_.begin(), cycles_.end(), t_frames,
                             [](double t, const Cycle& c) { return t < c.start_frames; });
  return *(it - 1);
}

double Scene::cycle_cos2n(double t_frames, const Cycle** cycle) const {
  const Cycle& c = cycle_at(t_frames);
  *cycle = &c;
  // Within a cycle: pi t / tau - phi = pi/2 + pi (t - start) / tau_k (Eq. (1) per cycle).
  const double arg = 0.5 * M_PI + M_PI * (t_frames - c.start_frames) / c.tau_frames;
  const double co = std::cos(arg);
  double c2 = co * co, p = 1.0;
  for (int i = 0; i < truth_.n; ++i) p *= c2;
  return p;
}

double Scene::offset_mm(double t_frames) const {
  if (!trace_offset_.empty()) return trace_at(t_frames);
  const Cycle* cyc = nullptr;
  const double c2n = cycle_cos2n(t_frames, &cyc);
  return truth_.z0_mm - cyc->b_mm * c2n;  // Eq. (1)
}

std::vector<double> Scene::exhale_frames(double t0, double t1) const {
  std::vector<double> out;
  if (!trace_offset_.empty()) {
    // Detected once over the stored horizon; beyond it the mirrored trace repeats them.
    const double n = static_cast<double>(trace_offset_.size() - 1);
    for (double base = 0.0; base <= t1 + 2 * n; base += 2 * n) {
      for (double e : trace_exhales_) {
        for (double t : {base + e, base + 2 * n - e})
          if (t >= t0 && t <= t1) out.push_back(t);
      }
    }
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end(), [](double a, double b) { return std::abs(a - b) < 1.0; }), out.end());
    return out;
  }
  if (cycles_.empty()) return out;
  for (const auto& c : cycles_)
    if (c.start_frames >= t0 && c.start_frames <= t1) out.push_back(c.start_frames);
  // Beyond the stored horizon continue with the last period.
  const Cycle& last = cycles_.back();
  for (double t = last.start_frames + last.tau_frames; t <= t1; t += last.tau_frames)
    if (t >= t0) out.push_back(t);
  return out;
}

Eigen::Vector3d Scene::direction_in_cam() const {
  const int i = options_.axis == Axis::X ? 0 : options_.axis == Axis::Y ? 1 : 2;
  return cam_from_device_.col(i);
}

Eigen::Isometry3d Scene::cam_from_surface(double t_frames) const {
  Eigen::Isometry3d t = cam_from_surface_ref_;
  t.translation() += offset_mm(t_frames) * direction_in_cam();
  return t;
}

Eigen::Vector3d Scene::point_in_cam(double x, double y, double t_frames) const {
  const Eigen::Vector3d p(x, y, height_mm(x, y) + deformation_mm(x, y, t_frames));
  return cam_from_surface(t_frames) * p;
}

Eigen::Vector3d Scene::displacement_in_cam(double t_frames) const {
  return (offset_mm(t_frames) - offset_mm(0.0)) * direction_in_cam();
}

}  // namespace mcscan::sim
