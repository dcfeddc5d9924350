#pragma once
// The per-frame transform chain of a tracked sequence, as PLUS and 3D Slicer use it
// (docs/ultrasound.md, "Slicer/PLUS chain"). A transform named "<From>To<To>" maps points in From
// to To; chains are found through the frame's valid transforms and any fixed ones (e.g. the
// probe calibration ImageToProbe of a PLUS device set).
#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/ultrasound/sequence.h"

namespace mcscan::ultrasound {

struct NamedTransform {
  std::string from, to;
  Eigen::Matrix4d matrix = Eigen::Matrix4d::Identity();  // maps From to To
};

/// "ProbeToTracker" -> {"Probe", "Tracker"} (split at the first "To" followed by a capital);
/// nullopt if the name has no such split.
std::optional<std::pair<std::string, std::string>> split_transform_name(const std::string& name);

/// From `from` to `to` through frame i's valid transforms (INVALID ones are skipped) and `fixed`,
/// inverting where needed; nullopt when not connected.
std::optional<Eigen::Matrix4d> find_transform(const SequenceFrame& frame, const std::string& from, const std::string& to,
                                              const std::vector<NamedTransform>& fixed = {});

/// Adds the chain PLUS and Slicer's sequence import use: ImageToProbe (image pixels -> probe mm,
/// the calibration), ProbeToReference (the tracked probe pose) and their product ImageToReference
/// (what PLUS's VolumeReconstructor and a Slicer image node's parent transform take). The Image
/// frame is PLUS's: pixel indices (u, v, 0), the pixel size inside ImageToProbe.
void add_slicer_chain(SequenceFrame& frame, const Eigen::Matrix4d& image_to_probe, const Eigen::Matrix4d& probe_to_reference,
                      bool pose_valid = true);

}  // namespace mcscan::ultrasound
