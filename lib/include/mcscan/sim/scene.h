#pragma once
// A simulated scanning target on the paper's motorised device (§3): a tissue surface (kidney
// phantom or ex vivo liver) with embedded tumours, moved rigidly by Eq. (1) along one axis of the
// device, plus optional realism (cycle-to-cycle jitter, small non-rigid deformation).
//
// Frames: S (surface, tissue-fixed: x, y across the tissue, +z out of the tissue toward the
// camera; the tissue surface is the height field z_S = height_mm(x, y)), C (the left camera of
// the stereo endoscope, OpenCV convention: +z forward), D (the motorised device; only its
// rotation relative to C matters). Millimetres, frames (t_frames) at options().fps.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"

namespace mcscan::sim {

enum class SceneKind { Phantom, ExVivo };
enum class Axis { X, Y, Z };

/// "phantom" / "phantom1" -> (Phantom, 1), "phantom2" -> (Phantom, 2), "exvivo" / "ex-vivo" ->
/// (ExVivo, 1). Throws InvalidArgument("scene", ...) listing the valid names.
struct SceneName {
  SceneKind kind = SceneKind::Phantom;
  int variant = 1;
};
SceneName parse_scene_name(const std::string& name);
/// "phantom", "phantom2" or "exvivo" (inverse of parse_scene_name).
std::string format_scene_name(SceneKind kind, int variant);
/// "phantom" / "exvivo".
std::string to_string(SceneKind kind);
/// "x", "y", "z" (case-insensitive). Throws InvalidArgument("axis", ...).
Axis parse_axis(const std::string& name);
std::string to_string(Axis axis);

struct SceneOptions {
  SceneKind kind = SceneKind::Phantom;
  int variant = 1;               // phantom variant: 1 or 2 (Table 2 uses two phantoms); exvivo: 1
  int profile = 2;               // motion profile 1..3 (motion::paper_profile)
  Axis axis = Axis::Z;           // motion axis of the motorised device
  std::uint64_t seed = 1;        // everything random (texture, poses, phase, jitter, noise)
  double fps = 25.0;             // camera frame rate (Hz); tau is in frames at this rate
  double image_noise_sigma = 2.0;  // std of additive image noise (grey levels), 0 = none
  double period_jitter = 0.0;      // relative std of the period, drawn per breathing cycle
  double amplitude_jitter = 0.0;   // relative std of the amplitude, drawn per breathing cycle
  double deformation_mm = 0.0;     // peak non-rigid swelling at full inhale (mm), 0 = rigid

  // ---- real breathing: the motion from a recorded trace instead of Eq. (1) ----
  // A trace file (motion::read_trace formats: `t,x,y,z` CSV or the ExtMarker breathing files),
  // or samples given directly (motion_trace_t_s / motion_trace_mm, 1-D). The trace's principal
  // axis (PCA) is projected onto, resampled to the frame rate (linear interpolation), signed so
  // that its exhale plateau (where it dwells) is offset 0, and scaled so that its median breathing
  // cycle (exhale peak to inhale trough, cycles found by hysteresis on the detrended trace) is
  // motion_trace_amplitude_mm along the device's motion axis. Past its end it plays backward
  // (mirrored), so it never jumps. Period/amplitude jitter do not apply to a trace.
  std::string motion_trace;                // file, or a name under the data folder ("breathing/X.csv"); empty: Eq. (1)
  std::vector<double> motion_trace_t_s;    // samples (s), increasing; used when motion_trace is empty
  std::vector<double> motion_trace_mm;     // 1-D positions (mm), any sign and offset
  double motion_trace_start_s = 0.0;       // skip this much of the trace
  double motion_trace_amplitude_mm = 0.0;  // the median cycle is scaled to this; 0: the profile's b

  // ---- endoscope nuisances (StereoRenderer; each 0 / off by default) ----
  // Specular highlights: Blinn-Phong weight of the tissue (< 0: the material's: 0 for the matte
  // phantoms, 0.55 ex vivo). The light is at the endoscope tip, so highlights stay with the light
  // and the view, sliding over the tissue as it moves.
  double specular = -1.0;
  // Motion blur: exposure as a fraction of the frame period (0: instantaneous). The frame is the
  // mean of motion_blur_samples renders spread over the exposure, centred on the frame time.
  double motion_blur = 0.0;
  int motion_blur_samples = 5;
  // Lossy compression: each image (after the probe is drawn) goes through JPEG at this quality
  // (1-100; 0: none), the 8x8-block artefacts of an H.264-like endoscope video link.
  int jpeg_quality = 0;
  // Slow illumination change: the brightness gain is 1 + illumination_drift sin(2 pi t / period)
  // (auto-exposure hunting, the light source warming up).
  double illumination_drift = 0.0;
  double illumination_period_s = 17.0;

  /// Throws InvalidArgument naming the field.
  void validate() const;
  /// "phantom", "phantom2" or "exvivo".
  std::string scene_name() const { return format_scene_name(kind, variant); }
  bool trace_driven() const { return !motion_trace.empty() || !motion_trace_mm.empty(); }
};

/// An ellipsoidal inclusion (tumour; an olive for ex vivo). Its centre and axes are given by
/// surface_from_tumour; radii_mm are the semi-axes along the tumour frame's x, y, z.
struct Tumour {
  Eigen::Isometry3d surface_from_tumour = Eigen::Isometry3d::Identity();
  Eigen::Vector3d radii_mm = Eigen::Vector3d::Zero();
  double echogenicity = 1.0;  // relative to the surrounding tissue (1 = same; > 1 brighter)
  /// True when p_in_surface lies inside the ellipsoid.
  bool contains(const Eigen::Vector3d& p_in_surface) const;
};

/// Surface look (for the renderer).
struct Material {
  Eigen::Vector3d tint_bgr{1, 1, 1};       // tissue colour of albedo 1 (BGR, 0..1)
  Eigen::Vector3d tray_tint_bgr{0.70, 0.60, 0.50};  // the drape/tray around the organ
  double specular = 0.0;              // Blinn-Phong specular weight (0 = matte)
  double shininess = 40.0;            // Blinn-Phong exponent
  double ambient = 0.08;
};

class Scene {
 public:
  /// Validates the options; everything else follows deterministically from them.
  explicit Scene(const SceneOptions& options);

  const SceneOptions& options() const { return options_; }

  // ---- tissue surface, in S (tissue-fixed, undeformed) ----
  /// Surface height z_S (mm). Defined everywhere: the organ dome inside roughly
  /// [-30, 30] x [-25, 25] mm, sitting on a flat textured tray (z_S = tray_height_mm()) around it.
  double height_mm(double x, double y) const;
  /// d height / dx, d height / dy (analytic).
  Eigen::Vector2d height_gradient(double x, double y) const;
  /// Unit outward normal (+z_S side) of the undeformed surface.
  Eigen::Vector3d surface_normal(double x, double y) const;
  /// Point (x, y, height_mm(x, y)).
  Eigen::Vector3d surface_point(double x, double y) const;
  /// Diffuse albedo in [0, 1], procedural, deterministic from the seed (tissue and tray).
  double albedo(double x, double y) const;
  /// True where (x, y) is on the organ (not the tray).
  bool on_tissue(double x, double y) const;
  /// 1 on the organ, 0 on the tray, blended over ~1.5 mm at the rim (as albedo() blends).
  double tissue_weight(double x, double y) const;
  double tray_height_mm() const { return tray_height_mm_; }
  /// Largest |gradient| of height_mm + deformation anywhere (Lipschitz bound for ray marching).
  double max_slope() const { return max_slope_; }
  double max_height_mm() const { return max_height_mm_; }
  const Material& material() const { return material_; }

  // ---- non-rigid part: the surface swells along +z_S ----
  /// Deformation along +z_S at (x, y) and time t (mm); 0 when deformation_mm == 0.
  /// = deformation_mm * w(x, y) * s(t), w a smooth bump in [0, 1], s(t) in [0, 1] (1 at inhale).
  double deformation_mm(double x, double y, double t_frames) const;
  /// w(x, y) and its gradient (the spatial shape of the deformation).
  double deformation_weight(double x, double y, Eigen::Vector2d* gradient = nullptr) const;
  /// s(t) in [0, 1]: 0 at exhale, 1 at full inhale (follows the jittered motion).
  double inhale_fraction(double t_frames) const;

  // ---- poses and motion ----
  /// Pose of the tissue at exhale (offset 0): tissue 50-70 mm from the camera, tilted 15-25 deg.
  const Eigen::Isometry3d& cam_from_surface_ref() const { return cam_from_surface_ref_; }
  /// Rotation of the motorised device relative to the camera (part of the scene, seeded).
  const Eigen::Matrix3d& cam_from_device() const { return cam_from_device_; }
  /// The motion axis of the device in C (unit): cam_from_device() * e_axis.
  Eigen::Vector3d direction_in_cam() const;
  /// The ground-truth model of Eq. (1) (nominal: no jitter): profile tau, b, n = 3, z0 = 0,
  /// seeded phi. Offset along direction_in_cam() is z(t): 0 at exhale, -b at full inhale.
  const motion::BreathingModel& truth() const { return truth_; }
  /// The offset actually applied at t (mm along direction_in_cam()); equals truth().at_frame(t)
  /// without jitter, else Eq. (1) with a per-cycle period and amplitude.
  double offset_mm(double t_frames) const;
  /// Bound of |offset_mm(t)| over the simulated horizon (the renderer's motion extent, mm).
  double max_excursion_mm() const { return max_excursion_mm_; }
  /// Exhale times (fractional frames) in [t0, t1] of the applied (possibly jittered) motion.
  std::vector<double> exhale_frames(double t0_frames, double t1_frames) const;
  /// Rigid part of the tissue pose at t: cam_from_surface_ref translated by offset * direction.
  Eigen::Isometry3d cam_from_surface(double t_frames) const;
  /// Surface point (x, y) at time t in C, including the non-rigid deformation.
  Eigen::Vector3d point_in_cam(double x, double y, double t_frames) const;
  /// P_t - P_0 of the rigid part in C (mm): (offset(t) - offset(0)) * direction_in_cam().
  Eigen::Vector3d displacement_in_cam(double t_frames) const;

  // ---- inclusions ----
  const std::vector<Tumour>& tumours() const { return tumours_; }

 private:
  struct Cycle {
    double start_frames;  // exhale time at which the cycle starts
    double tau_frames;
    double b_mm;
  };
  const Cycle& cycle_at(double t_frames) const;
  double cycle_cos2n(double t_frames, const Cycle** cycle) const;

  SceneOptions options_;
  Material material_;
  motion::BreathingModel truth_;
  Eigen::Isometry3d cam_from_surface_ref_ = Eigen::Isometry3d::Identity();
  Eigen::Matrix3d cam_from_device_ = Eigen::Matrix3d::Identity();
  std::vector<Cycle> cycles_;
  // Trace-driven motion: offset per frame (frame k at t = k frames), mirrored past the end.
  std::vector<double> trace_offset_;
  std::vector<double> trace_exhales_;  // detected exhale frames of the trace
  double trace_scale_mm_ = 1.0;        // mm of offset per unit of inhale fraction
  double max_excursion_mm_ = 0.0;
  void setup_trace();
  double trace_at(double t_frames) const;
  std::vector<Tumour> tumours_;

  // shape parameters
  struct Bump {
    double x, y, sx, sy, amp;
  };
  double dome_height_mm_ = 0, dome_ax_mm_ = 0, dome_ay_mm_ = 0, dome_rot_rad_ = 0;
  double indent_x_ = 0, indent_y_ = 0, indent_s_ = 1, indent_depth_ = 0;
  std::vector<Bump> bumps_;
  double tray_height_mm_ = -8.0;
  double max_slope_ = 1.0, max_height_mm_ = 0.0;
  // texture parameters
  std::vector<std::uint8_t> perm_;  // 512-entry permutation table for gradient noise
  double tex_contrast_ = 0.3, tex_base_ = 0.6;
  void eval_height(double x, double y, double* h, double* gx, double* gy) const;
  double noise(double x, double y, int octave_seed) const;
  double fbm(double x, double y, double base_wavelength_mm, int octaves, double gain) const;
};

}  // namespace mcscan::sim
