#pragma once
// The tumour segmented in a reconstructed volume (ultrasound::reconstruct_volume), the alternative
// to slice contours + loft (paper §2.3: "any segmentation method can be integrated"): speckle
// reduction in 3D, a seeded region grown at an Otsu threshold of a window about the seed (bright
// or dark inclusion, as segment's AutoSegmenter), leak checks, and the region's boundary as a
// closed triangle mesh (CGAL Mesh_3 iso-surface) in the volume's frame, mm. docs/reconstruction.md.
#include <Eigen/Core>
#include <cstddef>
#include <string>

#include "mcscan/core/progress.h"
#include "mcscan/reconstruction/mesh.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/volume.h"

namespace mcscan::reconstruction {

struct VolumeSegmentOptions {
  using Polarity = AutoSegmentOptions::Polarity;
  Polarity polarity = Polarity::automatic;  // automatic: the seed's side of the threshold
  int median_vox = 1;              // 3D median radius, voxels (0: none), over imaged voxels
  double smooth_sigma_mm = 0.5;    // Gaussian after the median, normalised over imaged voxels (0: none)
  double min_coverage = 0.5;       // a voxel is imaged where the smoothed imaged fraction reaches this
  double threshold_offset = 0.0;   // added to the Otsu threshold (grey levels, toward the background)
  double max_extra_threshold = 24; // a leaking region is retried up to this much stricter (grey levels; 0: never)
  double threshold_step = 2;       // in steps of this
  double window_mm = 16.0;         // first threshold window (cube edge about the seed), grown x1.5
  double max_diameter_mm = 40.0;   // size bound: a region wider than this has leaked
  double min_volume_mm3 = 5.0;     // smaller regions: speckle, not an inclusion
  double open_mm = 0.5;            // opening radius: detaches thin bridges (0: none)
  double seed_search_mm = 1.5;     // a seed voxel on the wrong side of the threshold moves to the nearest right one
  double min_cnr = 1.0;            // |mean inside - mean of a 1 mm shell| / pooled std: below, not an inclusion
  double facet_size_mm = 0.0;      // mesh facets (0: 1.5 x spacing)
  double facet_distance_mm = 0.0;  // mesh approximation (0: spacing / 4)
  void validate() const;
};

struct VolumeSegmentation {
  bool found = false;
  std::string message;  // the failure's reason (leak, no contrast, too small...), or notes
  enum class Failure { none, volume_border, imaged_border, size_bound, no_contrast, too_small, seed_off_region };
  Failure failure = Failure::none;
  Eigen::Vector3i seed_voxel = Eigen::Vector3i::Zero();  // the region's seed (after seed_search_mm)
  bool bright = false;                 // polarity used
  double threshold = 0.0;              // grey level (smoothed volume)
  double window_mm = 0.0;              // the threshold window in which the region closed
  std::size_t voxels = 0;              // region voxels (cavities filled)
  std::size_t unfilled_voxels = 0;     // of those, voxels the volume left empty (interpolated by the smoothing)
  double voxel_volume_mm3 = 0.0;       // voxels x spacing^3
  Eigen::Vector3d voxel_centroid_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d extent_mm = Eigen::Vector3d::Zero();  // axis-aligned bounding box of the region
  double contrast = 0.0, cnr = 0.0;    // region vs its 1 mm shell (smoothed grey levels)
  Mesh mesh;                           // found only: the boundary, mm, the volume's frame
  MeshProperties properties;           // found only: analyse(mesh)
};

/// The voxel holding `seed_mm` (the volume's frame, mm). Throws InvalidArgument("seed") naming the
/// value and the volume's extent when it lies outside the grid.
Eigen::Vector3i seed_voxel_of(const ultrasound::Volume& volume, const Eigen::Vector3d& seed_mm);

/// Segments the inclusion containing `seed_voxel`. Voxels the volume left empty (`filled` = 0) are
/// not data: the smoothing interpolates small holes from their imaged neighbours, and what stays
/// uncovered (min_coverage) is outside the imaged region. The threshold is Otsu's over the imaged
/// voxels of a window about the seed; the region (6-connected, opened, cavities filled) must close
/// inside the window, else the window grows x1.5 up to max_diameter_mm; a region that leaks is
/// retried at thresholds stricter by threshold_step up to max_extra_threshold. Failures are returned
/// (found = false, failure, message), not thrown: the region touches the volume's border, reaches
/// the edge of the imaged region (the sweep does not cover the inclusion, or the region leaks out
/// of it), exceeds max_diameter_mm, is smaller than min_volume_mm3 or has no contrast with its
/// surroundings. Throws InvalidArgument for a seed outside the grid or on an empty voxel far from data.
/// `progress`: (step, 5) over smoothing, region growing, checks, meshing.
VolumeSegmentation segment_volume(const ultrasound::Volume& volume, const Eigen::Vector3i& seed_voxel,
                                  const VolumeSegmentOptions& opt = {}, const ProgressFn& progress = {});

/// JSON summary (found, failure, message, seed, threshold, polarity, voxels, volumes, centroid,
/// extents and the mesh's properties).
std::string to_json(const VolumeSegmentation& r);

}  // namespace mcscan::reconstruction
