#pragma once
// B-mode ultrasound simulator for a linear probe over a tissue phantom defined in the tissue frame
// S (docs/ultrasound.md). The parenchyma is a field of scatterers fixed to the tissue: their complex
// reflectivities come from a hash of lattice coordinates in S, so the same anatomy always gives
// the same speckle. Tumours are ellipsoids with their own echogenicity and a bright boundary; an
// optional anechoic cyst and a vessel add contrast. Image formation for a transducer pose:
//  1. sample the image plane (thickened by the elevation beam profile) through the scatterer field;
//  2. point-spread blur (Gaussian, axial and lateral FWHM of the probe) of the complex signal;
//  3. envelope (magnitude), depth attenuation (two-way, partly compensated by TGC), electronic noise;
//  4. log compression over the probe's dynamic range to 8 bits;
//  5. columns whose part of the transducer face is not in contact with the surface stay dark.
// The work is done on a grid of about a third of the PSF and resized to the probe's image size.
#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <limits>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "mcscan/sim/scene.h"
#include "mcscan/core/progress.h"
#include "mcscan/ultrasound/probe.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::sim {

/// An ellipsoidal inclusion in S. echogenicity scales the scatterer amplitude (1 = parenchyma,
/// ~0 = anechoic fluid); boundary_echo adds a specular capsule of thickness boundary_mm.
struct Inclusion {
  Eigen::Isometry3d surface_from_inclusion = Eigen::Isometry3d::Identity();
  Eigen::Vector3d radii_mm = Eigen::Vector3d::Ones();
  double echogenicity = 1.0;
  double boundary_echo = 0.0;
  double boundary_mm = 0.4;
};

/// What the simulator needs of the tissue: its surface height in S and its inclusions.
struct Phantom {
  std::function<double(double x, double y)> height_mm;  // surface z_S; tissue is below it
  std::vector<Inclusion> inclusions;
  /// Scene tumours (boundary echo from `boundary_echo`), plus an anechoic cyst and a vessel
  /// (a long thin ellipsoid) placed away from the tumours when `extras` is set.
  static Phantom from_scene(const Scene& scene, bool extras = true, double boundary_echo = 2.5);
};

struct UltrasoundSimOptions {
  ultrasound::LinearProbe probe;
  std::uint64_t seed = 1;             // scatterer field (with the same seed, the same anatomy speckles the same)
  double scatterer_lattice_mm = 0.25; // spacing of the tissue-fixed scatterer lattice
  double tgc_fraction = 0.7;          // share of the two-way attenuation compensated by TGC
  double noise_level = 0.03;          // electronic noise, relative to the mean parenchyma envelope
  double contact_tolerance_mm = 0.3;  // face points this far above the surface still couple
  double gain_db = 0.0;
  int elevation_samples = 7;          // slices over +-1.2 sigma of the elevation beam (1 = a thin plane)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

class UltrasoundSimulator {
 public:
  UltrasoundSimulator(Phantom phantom, const UltrasoundSimOptions& options);

  /// B-mode image (CV_8UC1, probe.height_px x probe.width_px) for the transducer pose in S.
  /// `noise_seed` draws the electronic noise (use the frame index); the speckle does not depend on it.
  cv::Mat render(const Eigen::Isometry3d& surface_from_transducer, std::uint64_t noise_seed = 0) const;
  void render(const Eigen::Isometry3d& surface_from_transducer, cv::Mat& out, std::uint64_t noise_seed = 0) const;
  /// Fraction of the face (0..1) in contact with the surface at this pose.
  double contact_fraction(const Eigen::Isometry3d& surface_from_transducer) const;

  const UltrasoundSimOptions& options() const { return options_; }
  /// Reference modes for tests: 0 samples the elevation slices one at a time (scalar code), 1 as
  /// the lanes of one AVX2 vector, 2 (default) also hashes the lattice nodes with AVX-512 (each
  /// level used when the CPU has it; the same bits at every level).
  void set_simd_level(int level) { simd_level_ = level; }
  const Phantom& phantom() const { return phantom_; }

 private:
  Phantom phantom_;
  UltrasoundSimOptions options_;
  int nl_ = 0, na_ = 0;           // internal grid: lateral, axial samples
  double dl_ = 0, da_ = 0;        // their spacing (mm)
  double env_ref_ = 1.0;          // mean parenchyma envelope (calibrated at construction)
  std::vector<float> depth_gain_; // per axial sample
  int simd_level_ = 2;
  struct InclusionCache {
    Eigen::Matrix3d inv_rot_scaled;  // rows: axes / radii (maps p - c to unit-sphere coords)
    Eigen::Vector3d centre;
    double bound_r;   // bounding sphere radius incl. boundary
    double echo, boundary_echo, boundary_q;  // boundary half width in unit-sphere units
  };
  std::vector<InclusionCache> incl_;
  void field(const Eigen::Isometry3d& surface_from_transducer, cv::Mat& iq, std::vector<int>& tissue_start) const;
};

/// A transducer pose on the phantom's surface at (x, y) in S: z_D along the inward normal, x_D
/// along S's x axis projected onto the tangent plane rotated by `yaw_rad`, the face `press_mm`
/// below the surface.
Eigen::Isometry3d transducer_on_surface(const Scene& scene, double x, double y, double yaw_rad = 0.0,
                                        double press_mm = 1.0);

}  // namespace mcscan::sim

// ---- tracked sequences of a probe on the breathing tissue (mcscan simulate ultrasound) ----

namespace mcscan::sim {

/// static: the probe stays where it was placed at exhale while the tissue moves under it (no
/// compensation); compensated: the probe moves exactly with the tissue (ideal compensation).
enum class ProbeMode { Static, Compensated };
ProbeMode parse_probe_mode(const std::string& text);  // "static" / "compensated"; InvalidArgument("mode")
std::string to_string(ProbeMode mode);

struct UltrasoundRecordingOptions {
  SceneOptions scene;
  UltrasoundSimOptions us;
  ProbeMode mode = ProbeMode::Compensated;
  double seconds = 12.0;
  /// Where the probe is placed (x, y in S); default (NaN): above the first tumour.
  double target_x_mm = std::numeric_limits<double>::quiet_NaN();
  double target_y_mm = std::numeric_limits<double>::quiet_NaN();
  double yaw_rad = 0.0;
  double press_mm = 1.5;
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Renders seconds * fps frames and hands each to `sink` (in order). Each frame carries the
/// transforms TransducerToCamera, MarkerToCamera, ImageToTransducer (T_U^D) and the ground truth
/// SurfaceToCamera and TransducerToSurface, and the fields TissueOffset (Eq. (1) offset, mm;
/// 0 = exhale) and ContactFraction. Returns the sequence layout (size, spacing, header with
/// BreathingModel and the simulation settings; no frames).
ultrasound::Sequence simulate_ultrasound(
    const UltrasoundRecordingOptions& options, const std::function<void(ultrasound::SequenceFrame&&)>& sink,
    const ProgressFn& progress = {});
/// The layout simulate_ultrasound returns, without rendering (e.g. to open a SequenceWriter first).
ultrasound::Sequence ultrasound_layout(const UltrasoundRecordingOptions& options);


}  // namespace mcscan::sim
