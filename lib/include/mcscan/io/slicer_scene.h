#pragma once
// A 3D Slicer scene (.mrml, MRML XML as Slicer 5 writes it) naming files beside it: linear
// transforms, surface models (STL/OBJ/PLY in mm, placed as written: coordinateSystem RAS, no LPS
// flip), volumes (.mha/.nrrd) and tracked sweeps (PLUS sequence metafiles, read by Slicer's
// LinearTransformSequenceStorage; drag the same file in for its images). docs/formats.md.
#include <Eigen/Core>
#include <array>
#include <string>
#include <vector>

namespace mcscan::io {

struct SlicerTransform {
  std::string name;
  Eigen::Matrix4d to_parent = Eigen::Matrix4d::Identity();  // parent_from_this (mm)
  std::string parent;                                       // another transform's name, or "" (world)
};

struct SlicerModel {
  std::string name, file;  // file relative to the scene
  std::array<double, 3> color{0.9, 0.3, 0.2};
  double opacity = 1.0;
  bool visible = true;
  std::string transform;  // the transform it is placed under, or ""
};

struct SlicerVolume {
  std::string name, file, transform;
};

struct SlicerSweep {
  std::string name, file;  // a sequence metafile (.igs.mha, .igs.mhd...)
  std::size_t frames = 0;
  std::string transform;
};

struct SlicerScene {
  std::vector<SlicerTransform> transforms;
  std::vector<SlicerModel> models;
  std::vector<SlicerVolume> volumes;
  std::vector<SlicerSweep> sweeps;
};

/// The MRML text. Throws InvalidArgument naming the node when a transform, parent or file is
/// missing or a name is used twice.
std::string to_mrml(const SlicerScene& scene);
/// Writes `path` atomically; files are checked to exist relative to its folder (FileError).
void write_slicer_scene(const std::string& path, const SlicerScene& scene);

/// The scene of a session folder (docs/live.md): the camera frame under "Camera" (identity to
/// Slicer's world), the meshes it holds (tumour, CT tumour, loft/wrap, hidden), the sweeps and any
/// volume (*.mha/*.nrrd named vol*: .nrrd as RAS, .mha under "CameraLPS" = diag(-1,-1,1)). Throws FileError when the folder holds none of them.
SlicerScene session_scene(const std::string& session_dir);

}  // namespace mcscan::io
