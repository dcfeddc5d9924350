#include "mcscan/sim/scene.h"

#include <algorithm>
#include <cctype>
#include <cmath>

#include "mcscan/core/error.h"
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
  }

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
  const double max_s = options_.amplitude_jitter > 0 ? 2.0 : 1.0;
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
  const Cycle* cyc = nullptr;
  const double c2n = cycle_cos2n(t_frames, &cyc);
  return c2n * (truth_.b_mm > 0 ? cyc->b_mm / truth_.b_mm : 1.0);
}

double Scene::deformation_mm(double x, double y, double t_frames) const {
  if (options_.deformation_mm == 0.0) return 0.0;
  return options_.deformation_mm * deformation_weight(x, y) * inhale_fraction(t_frames);
}

// ---------------------------------------------------------------- motion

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
  const Cycle* cyc = nullptr;
  const double c2n = cycle_cos2n(t_frames, &cyc);
  return truth_.z0_mm - cyc->b_mm * c2n;  // Eq. (1)
}

std::vector<double> Scene::exhale_frames(double t0, double t1) const {
  std::vector<double> out;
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
