#pragma once
// A simulated hand-eye dataset (`mcscan simulate hand-eye`): the SimWorld's PSM holds the probe
// and moves it to N varied poses with its dot marker facing the endoscope; at each pose, once the
// arm has settled, the left image and measured_cp are recorded. Written as the dataset folder of
// mcscan/calibration/hand_eye_dataset.h, with the exact base_from_cam and ee_from_marker.
#include <cstdint>
#include <string>

#include "mcscan/core/progress.h"
#include "mcscan/live/sim_backends.h"

namespace mcscan::live {

struct SimHandEyeOptions {
  SimWorldOptions world;          // scene, probe, marker, dVRK files (world.psm noise is set below)
  int poses = 10;                 // pairs to record (1..500)
  double noise_px = 0.0;          // dot-centre noise (px, 1 sigma per axis, per dot and image): the
                                  // marker is redrawn with each dot displaced; 0 = the probe overlay as rendered
  double pose_noise_mm = 0.0;     // measured_cp noise (mm, 1 sigma per axis)
  double pose_noise_deg = 0.0;    // measured_cp noise (deg, 1 sigma per axis)
  double max_tilt_deg = 35.0;     // marker tilt away from the nominal (scan) orientation (deg)
  double max_roll_deg = 60.0;     // rotation about the marker normal (deg)
  double lift_min_mm = 6.0;       // probe lifted off the tissue towards the camera (mm)
  double lift_max_mm = 22.0;
  double lateral_mm = 8.0;        // offset across the image (mm, uniform in +-)
  double border_px = 12.0;        // every dot this far inside the image
  std::uint64_t seed = 1;         // poses and noise (the scene's seed is world.scene.seed)
  std::string out_dir;            // created; must be empty or absent
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

struct SimHandEyeResult {
  std::string dir;
  int poses = 0;
  int attempts = 0;         // sampled poses (rejected: unreachable, marker out of view or not detected)
  double render_s = 0.0;
};

/// Throws InvalidArgument on bad options, FileError on an unusable output folder, InvariantError
/// when fewer than `poses` usable poses are found in 40 * poses attempts.
SimHandEyeResult simulate_hand_eye_dataset(const SimHandEyeOptions& options, const ProgressFn& progress = {});

}  // namespace mcscan::live
