#pragma once
// `mcscan simulate recording`: renders a Scene through the simulated endoscope and writes a
// recording folder with exact ground truth (docs/formats.md):
//   recording.yaml, calibration.yaml, left/right streams, ground_truth.yaml, ground_truth.csv.
// Deterministic: the same options give byte-identical files.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "mcscan/core/progress.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan/motion/breathing_model.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"

namespace mcscan::sim {

struct SimulatedRecordingOptions {
  SceneOptions scene;
  EndoscopeOptions endoscope;          // endoscope.seed is set from scene.seed when left at 0
  RenderOptions render;
  double seconds = 12.0;               // duration; frames = round(seconds * fps)
  io::StreamFormat format = io::StreamFormat::Video;
  std::string out_dir;
  std::string source;                  // recorded in the manifest (e.g. the command line)
  void validate() const;
};

struct SimulatedRecordingResult {
  std::string dir;
  std::size_t frames = 0;
  double render_s = 0.0;               // time spent rendering (one thread)
  double total_s = 0.0;                // wall time including encoding and writing
  RenderStats stats;
};

SimulatedRecordingResult simulate_recording(const SimulatedRecordingOptions& options,
                                            const ProgressFn& progress = {});

/// The ground truth of a simulated recording, as written to ground_truth.yaml/.csv.
struct GroundTruth {
  motion::BreathingModel model;        // Eq. (1): tau_frames, b_mm, z0_mm, phi_rad, n, fps
  std::string scene;                   // "phantom", "phantom2", "exvivo"
  int profile = 0;
  Axis axis = Axis::Z;
  Eigen::Vector3d direction_in_cam = Eigen::Vector3d::Zero();
  std::vector<double> exhale_frames;   // of the applied (possibly jittered) motion
  Eigen::Isometry3d cam_from_surface_ref = Eigen::Isometry3d::Identity();
  Eigen::Matrix3d cam_from_device = Eigen::Matrix3d::Identity();
  std::vector<Tumour> tumours;
  double period_jitter = 0, amplitude_jitter = 0, deformation_mm = 0, image_noise_sigma = 0;
  std::uint64_t seed = 0;
  // Per frame (ground_truth.csv): time and P_t - P_0 in C (mm).
  std::vector<double> t_s;
  std::vector<Eigen::Vector3d> displacement_in_cam;
};

/// Writes ground_truth.yaml (and, when frames > 0, ground_truth.csv) for `frames` frames.
void write_ground_truth(const std::string& dir, const Scene& scene, std::size_t frames);
/// Reads ground_truth.yaml and the ground_truth.csv beside it (when present). Throws FileError
/// naming the file and the key.
GroundTruth read_ground_truth(const std::string& yaml_path);

}  // namespace mcscan::sim
