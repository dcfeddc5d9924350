#pragma once
// Freehand volume reconstruction as PLUS's VolumeReconstructor does it (Gobbi & Peters' pixel
// paste): every pixel of every tracked frame goes to its nearest voxel of an axis-aligned grid in
// the output frame (Reference), overlapping pixels are compounded (mean, max or latest) and the
// holes between frames are filled with PLUS's "stick" kernel. docs/ultrasound.md.
#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/core/progress.h"
#include "mcscan/ultrasound/chain.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::ultrasound {

enum class Compounding { mean, max, latest };

struct VolumeOptions {
  double spacing_mm = 0.5;                      // isotropic voxel size (PLUS OutputSpacing)
  Compounding compounding = Compounding::mean;  // PLUS CompoundingMode MEAN / MAXIMUM / LATEST
  cv::Rect clip;                                // pixels used (PLUS ClipRectangle); empty: whole frame
  bool fill_holes = true;                       // PLUS FillHoles
  int stick_length_vox = 9;                     // STICK kernel: StickLengthLimit
  int sticks_to_use = 1;                        // STICK kernel: NumberOfSticksToUse
  std::uint64_t max_voxels = std::uint64_t{1} << 28;  // refuse larger grids (10 bytes each while pasting)
  void validate() const;
};

/// Reads OutputSpacing, ClipRectangleOrigin/Size, CompoundingMode, FillHoles and the first STICK
/// HoleFillingElement from a PLUS <VolumeReconstruction> element's attributes (PlusConfig).
/// Unknown interpolation (only NEAREST_NEIGHBOR is implemented) is refused naming the attribute.
VolumeOptions volume_options_from_plus(const std::map<std::string, std::string>& attributes, const std::string& path);

struct Volume {
  int nx = 0, ny = 0, nz = 0;
  Eigen::Vector3d origin_mm = Eigen::Vector3d::Zero();  // centre of voxel (0,0,0) in the output frame
  double spacing_mm = 1.0;
  std::vector<std::uint8_t> voxels;  // x fastest; 0 where nothing was pasted or filled
  std::vector<std::uint8_t> filled;  // 1 where a pixel was pasted, 2 where hole filling set it
  std::uint8_t at(int x, int y, int z) const { return voxels[(std::size_t(z) * ny + y) * nx + x]; }
  Eigen::Vector3d centre_of(int x, int y, int z) const { return origin_mm + spacing_mm * Eigen::Vector3d(x, y, z); }
};

struct VolumeReport {
  Volume volume;
  std::size_t frames_used = 0, frames_skipped = 0;
  std::size_t pasted_voxels = 0, hole_filled_voxels = 0;
  std::vector<std::string> warnings;  // skipped frames and why (first few)
};

/// `reference_from_image[i]` maps frame i's pixel (u, v) -> output frame mm (PLUS ImageToReference;
/// pixel indices, not ElementSpacing); nullopt skips the frame. Throws InvalidArgument if no frame
/// is usable, images are not 8-bit single channel, or the grid exceeds max_voxels. `progress`:
/// (frames pasted, usable frames + 1), the last step being the hole filling.
VolumeReport reconstruct_volume(const Sequence& seq, const std::vector<std::optional<Eigen::Matrix4d>>& reference_from_image,
                                const VolumeOptions& opt = {}, const ProgressFn& progress = {});

/// Per-frame ImageTo<to> through each frame's transforms and `fixed` (e.g. ImageToProbe from a
/// PLUS device set): nullopt for frames where the chain is missing or INVALID.
std::vector<std::optional<Eigen::Matrix4d>> image_to_frame(const Sequence& seq, const std::string& to,
                                                           const std::vector<NamedTransform>& fixed = {});

/// .mha/.mhd (MetaIO, as PLUS writes its volumes: Offset = origin in the output frame, identity
/// TransformMatrix, zlib) or .nrrd (space right-anterior-superior, gzip: opens in place in Slicer
/// next to the sweep). Written to a temporary name and renamed.
void write_volume(const std::string& path, const Volume& volume);
/// Reads what write_volume writes (and PLUS's uncompressed or zlib MET_UCHAR .mha volumes). Files
/// keep no mask: `filled` is 1 where a voxel is non-zero (0 is the empty voxel, as in PLUS).
Volume read_volume(const std::string& path);

}  // namespace mcscan::ultrasound
