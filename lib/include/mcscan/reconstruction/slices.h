#pragma once
// Segmented contours to 3D slices in the camera frame (paper §2.3):
//   p_in_cam = cam_from_marker * marker_from_transducer * transducer_from_us_image * p_in_us
// The per-frame pose (cam_from_marker) comes from a tracked sequence, the transform name being an
// option ("MarkerToCamera", or PLUS's "ProbeToTracker"); the constant parts from the probe file.
// Then the mesh: loft (the paper's) or CGAL alpha wrap.
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/geometry/us_image.h"
#include "mcscan/reconstruction/loft.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::reconstruction {

/// The probe's constant transforms.
struct ProbeGeometry {
  Eigen::Isometry3d marker_from_transducer = Eigen::Isometry3d::Identity();  // T_D^M
  geometry::TransducerFromUsImage transducer_from_us_image;                   // T_U^D (scaled)
};

/// Reads the probe YAML (docs/reconstruction.md): `marker_from_transducer` (16 numbers,
/// row-major; default identity) and either `transducer_from_us_image` (16 numbers, a scaled
/// rigid 4x4 as PLUS's ImageToProbe) or `spacing_mm: [su, sv]` with an optional
/// `transducer_from_us_plane` (16 numbers, rigid), or a linear probe file of the ultrasound
/// module (ultrasound::read_probe, datasets/probes/linear_intraop.yaml). Throws FileError naming
/// the file and key.
ProbeGeometry read_probe_yaml(const std::string& path);

struct PoseOptions {
  std::string pose_transform = "MarkerToCamera";  // per-frame cam_from_marker, e.g. "ProbeToTracker"
  enum class Match { index, timestamp };
  Match match = Match::index;     // image frame i <-> pose frame i, or the nearest timestamp
  double max_time_gap_s = 0.02;   // timestamp matching: farther poses count as missing
  /// Motion compensation by a tracked reference (e.g. PLUS "ReferenceToTracker", the simulator's
  /// "SurfaceToCamera"): each slice is carried along with it back to its pose at the first posed
  /// frame, p' = R_ref * R_t^-1 * p. Empty: none.
  std::string reference_transform;
  /// Motion compensation by a learned breathing model (as mcscan live does, model.json): each
  /// slice is moved by -offset(t) back to the reference tissue position, t the frame's
  /// `FrameTime` field (frames on the model's clock). Empty: none.
  std::function<Eigen::Vector3d(double t_frames)> motion_offset_in_cam;
  /// Only the frames of one zig-zag line (per-frame field `ScanLine`): a line number, kAllLines,
  /// or kMostSlicesLine (the line with the most segmented, posed frames: the one crossing the tumour).
  static constexpr int kAllLines = -1, kMostSlicesLine = -2;
  int scan_line = kAllLines;
  /// Plausibility: a slice whose transducer position jumps faster than this from both its
  /// neighbours (a tracking outlier: a pose 100 mm off in one frame) is dropped and counted.
  /// Times from the pose timestamps, else 25 frames a second. 0: no check.
  double max_speed_mm_s = 500.0;
  void validate() const;
};

struct SweepSlices {
  std::vector<Contour3d> slices;     // camera frame, mm, in sweep order
  std::vector<std::size_t> frames;   // the image frame of each slice
  std::vector<std::string> warnings; // skipped frames and why
  int line = -1;                     // the zig-zag line meshed (PoseOptions::scan_line), -1: all
  std::size_t pose_outliers = 0;     // slices dropped by PoseOptions::max_speed_mm_s
};

/// Contours (found ones) to the camera frame. `images` supplies image timestamps for timestamp
/// matching (may be the same sequence as `poses`). Frames without a valid pose (absent or status
/// INVALID) are skipped with a warning; throws InvalidArgument if no frame is left (naming the
/// transform and the ones available) or a contour's frame is outside the sequence.
SweepSlices contours_to_camera(const Contours& contours, const ultrasound::Sequence& images,
                               const ultrasound::Sequence& poses, const ProbeGeometry& probe,
                               const PoseOptions& opt = {});

enum class MeshMethod { loft, wrap };

struct MeshReport {
  Mesh mesh;
  MeshProperties properties;
  MeshMethod method = MeshMethod::loft;
  SliceSpacing spacing;
  double alpha_mm = 0.0, offset_mm = 0.0;  // wrap only
  std::vector<std::string> warnings;
};

/// Loft or wrap, then measure; warns when a loft folds over itself (crossing slices: use wrap)
/// and when the size is implausible for a tumour (units).
MeshReport reconstruct_mesh(const SweepSlices& sweep, MeshMethod method, const LoftOptions& loft_opt = {},
                            const WrapOptions& wrap_opt = {});

/// JSON summary of a MeshReport (volume, diameter, centroid, extents, closed, warnings...).
std::string to_json(const MeshReport& r, const SweepSlices& sweep);

}  // namespace mcscan::reconstruction
