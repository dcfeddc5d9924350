#pragma once
// Tumour segmentation of ultrasound frames (paper §2.3: "any segmentation method can be
// integrated"). A Segmenter turns one frame into one closed boundary polygon in pixels, with a
// per-frame `found` flag. Provided: manual contours (JSON, docs/reconstruction.md), label masks
// (PNG folder, as exported by 3D Slicer or ITK-SNAP), an automatic frame-by-frame baseline for hypo-
// or hyperechoic inclusions, and segment_sweep: a whole sweep from a seeded frame (the session's).
#include <Eigen/Core>
#include <cstddef>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/core/progress.h"

namespace mcscan::reconstruction {

/// One frame's boundary: a closed polygon of pixel positions (u = column, v = row).
struct FrameContour {
  std::size_t frame = 0;  // index into the sequence's frames
  bool found = false;
  std::vector<Eigen::Vector2d> points_px;
  std::string message;  // why not found, or notes
};

struct Contours {
  std::string method;    // "manual", "masks", "auto", ...
  std::string sequence;  // source sequence file (informational)
  int width = 0, height = 0;
  std::vector<FrameContour> frames;
  std::size_t found_count() const;
};

/// Throws InvalidArgument (naming `what`) unless >= 3 finite points, non-zero area, not
/// self-intersecting.
void validate_contour_px(const std::vector<Eigen::Vector2d>& points, const std::string& what);

/// The documented JSON (docs/reconstruction.md). Reading validates every contour with found=true
/// and throws FileError naming the file and the frame.
Contours read_contours_json(const std::string& path);
void write_contours_json(const std::string& path, const Contours& contours);

class Segmenter {
 public:
  virtual ~Segmenter() = default;
  virtual std::string name() const = 0;
  /// Frames are given in sweep order; implementations may carry state between frames.
  virtual FrameContour segment(const cv::Mat& image, std::size_t frame) = 0;
};

/// Runs a segmenter over frames (in order). Pixel sizes and types are the caller's.
Contours segment_frames(const std::vector<cv::Mat>& images, Segmenter& segmenter, const ProgressFn& progress = {});

struct AutoSegmentOptions {
  enum class Polarity { automatic, bright, dark };
  std::optional<Eigen::Vector2d> seed_px;  // first frame's seed; default: the image centre
  Polarity polarity = Polarity::automatic;  // automatic: compare the seed with the threshold
  int median_px = 0;                // speckle-reducing median aperture (odd); 0: ~2.5 speckle grains (autocorrelation)
  double smooth_sigma_px = 2.0;     // Gaussian after the median (0: none)
  double threshold_offset = 0.0;    // added to the Otsu threshold (grey levels, sign by polarity)
  int open_px = 2;                  // opening radius (detaches thin bridges)
  int close_px = 6;                 // closing radius (bridges thin dark gaps inside the inclusion)
  double min_area_px = 150.0;       // smaller regions: not found
  double max_area_fraction = 0.5;   // larger regions: leaked into the background, not found
  double max_seed_distance_px = 40; // a component this close to the seed is accepted
  bool track = true;                // next frame's seed: the deepest point of this frame's region
  double max_growth = 1.3;          // tracking: area above this x the previous one raises the threshold
  int track_margin_px = 12;         // tracking: the region stays within the previous one grown by this (0: off)
  double simplify_px = 0.75;        // Douglas-Peucker tolerance of the output polygon
  double min_contrast = 12.0;       // |mean inside - mean of an 8 px ring| (filtered grey levels)
  double min_cnr = 0.8;             // and contrast / pooled std: below either, not found
  // segment_sweep (an active ellipse tracked from the seed frame toward both ends):
  double sweep_scale = 0.5;         // working resolution (fraction of the frame size)
  double sweep_max_shift_px = 24;   // the region moves at most this far between neighbouring frames
  double sweep_max_area_change = 1.5;  // and its area changes by at most this factor
  double sweep_min_area_px = 300;   // smaller regions: not found (the inclusion leaves the plane)
  double sweep_min_cnr = 1.0;       // edge contrast: |mean inner band - mean outer band| / pooled std
  double sweep_min_evidence = 35;   // and CNR x sqrt(pixels in the smaller band at sweep_scale)
  int sweep_max_lost_frames = 3;    // after this many consecutive misses a direction stops (inclusion gone)
  int sweep_seed_search_frames = 5; // nothing at the seed: the nearest frame this close that has it starts
  bool sweep_free_boundary = true;  // a polar active contour about the ellipse where the section is not one
  double sweep_free_boundary_gain = 1.15;  // kept when its edge evidence exceeds the ellipse outline's by this x
  bool sweep_region_contour = true;  // free-form sections: a region-based (Chan-Vese) polar contour
  double sweep_region_gain = 0.5;   // chosen on the seed frame when it beats the ellipse by this per boundary px
  void validate() const;
};

/// Speckle-reducing filter (median + Gaussian), Otsu threshold over the imaged (non-zero) part of
/// the smallest window around the seed (128 px, growing x1.5) in which the region closes,
/// opening/closing, the connected component at (or nearest) the seed or the previous frame's
/// region, holes filled, outer contour. When tracking, a region that grows by more than
/// max_growth over the previous frame's gets a raised threshold (a leak through a bridge).
class AutoSegmenter : public Segmenter {
 public:
  explicit AutoSegmenter(AutoSegmentOptions opt = {});
  std::string name() const override { return "auto"; }
  FrameContour segment(const cv::Mat& image, std::size_t frame) override;
  /// The binary region of the last call (for overlays and tests).
  const cv::Mat& last_region() const { return region_; }

 private:
  AutoSegmentOptions opt_;
  std::optional<Eigen::Vector2d> seed_;
  double prev_area_ = 0.0;
  cv::Mat prev_region_;
  cv::Mat window_;  // the analysis window of the current frame
  std::optional<bool> prev_bright_;
  std::optional<int> auto_median_;  // the automatic median aperture, measured on the first frame  // polarity of the last region found (kept while tracking)
  cv::Mat region_;
};

/// Sweep-level automatic segmentation (paper §2.3), as the session runs it: `seed_px` is the
/// tumour centre (from pre-operative imaging) projected into frame `seed_frame`; the sweep is
/// segmented from there backward to frame 0 and forward to the last frame, each frame starting
/// from the previous frame's result. The model: a plane cuts an ellipsoidal inclusion in an
/// ellipse. Per frame, at `sweep_scale`: speckle reduction (median `median_px` (0: 5 working px) +
/// Gaussian `smooth_sigma_px`), then an active ellipse — centre, axes, angle maximising the edge
/// contrast (mean of a band just inside against a band just outside, in pooled standard
/// deviations, imaged pixels only), by downhill simplex from the previous frame's ellipse, with
/// penalties for moving more than `sweep_max_shift_px` or changing the area by more than
/// `sweep_max_area_change` between frames. A hyperechoic rim moves the boundary onto its crest.
/// The seed frame searches sizes and orientations around the seed (and both polarities when
/// `polarity` is automatic, keeping the one with more evidence; the next-ranked when the first runs
/// out of the imaged area); if it has no inclusion, the nearest frame within
/// `sweep_seed_search_frames` that has one starts the tracking. A section that is not an ellipse
/// (a gland: lobes, a cleft, a dim margin): the seed frame compares a region-based (Chan-Vese)
/// polar contour about the outline with the ellipse; if it fits better by `sweep_region_gain` per
/// boundary px, every frame's outline is refined that way (`sweep_region_contour`; a rimmed
/// section keeps the ellipse on its crest); docs/reconstruction.md.
/// Found when: the frame has echo (not uncoupled), at most half the ellipse lies outside the
/// imaged area, CNR >= `sweep_min_cnr`, evidence (CNR x sqrt(band pixels)) >= `sweep_min_evidence`,
/// area >= `sweep_min_area_px`. After `sweep_max_lost_frames` misses in a row the inclusion has
/// left the plane and the rest of that direction is not found. Every not-found frame has a message.
/// Ignores opt.seed_px and the options of AutoSegmenter's threshold (threshold_offset, open/close,
/// tracking). Returns one FrameContour per frame, in frame order (polygon in full-resolution px,
/// clipped to the image). Throws InvalidArgument for an empty sweep, frames of different sizes, a
/// seed_frame out of range or a seed outside the image.
std::vector<FrameContour> segment_sweep(const std::vector<cv::Mat>& frames, std::size_t seed_frame,
                                        const Eigen::Vector2d& seed_px, const AutoSegmentOptions& opt = {},
                                        const ProgressFn& progress = {});

/// Agreement of automatic contours with reference (expert) contours of the same sweep.
struct SegmentationScore {
  std::size_t frames = 0;            // frames compared (the reference's)
  std::size_t reference_frames = 0;  // reference found with >= min_reference_area_px
  std::size_t found = 0;             // found by the method
  std::size_t hits = 0;              // found by both (any reference area)
  std::size_t recalled = 0;          // reference_frames that the method found
  std::size_t false_positives = 0;   // found where the reference is not
  double recall = 0;                 // recalled / reference_frames
  double false_positive_fraction = 0;  // false_positives / frames
  double mean_dice = 0, min_dice = 0;  // of the filled polygons over the hits
  double mean_centroid_error_px = 0, max_centroid_error_px = 0;  // over the hits
};

/// Scores `result` against `reference` frame by frame (matched by FrameContour::frame); the
/// polygons are filled on a width x height grid. Throws InvalidArgument if width/height are not
/// positive.
SegmentationScore score_segmentation(const std::vector<FrameContour>& reference,
                                     const std::vector<FrameContour>& result, int width, int height,
                                     double min_reference_area_px = 300);

/// Label masks, one PNG per frame in a folder. Frame index: the last number in the file name
/// (e.g. mask_0007.png -> 7); a file per frame is not required (missing -> not found). `label`
/// selects a label value (0: any non-zero pixel).
class MaskSegmenter : public Segmenter {
 public:
  explicit MaskSegmenter(const std::string& folder, int label = 0);
  std::string name() const override { return "masks"; }
  FrameContour segment(const cv::Mat& image, std::size_t frame) override;
  std::size_t mask_count() const { return files_.size(); }

 private:
  std::string folder_;
  int label_;
  std::vector<std::pair<std::size_t, std::string>> files_;  // frame -> path
};

/// The outer boundary of the largest region of a binary mask (non-zero = inside), simplified by
/// `simplify_px`; empty if the mask is empty.
std::vector<Eigen::Vector2d> outer_contour(const cv::Mat& mask, double simplify_px = 0.75);

/// A readable mosaic of the segmentation: at most `max_tiles` frames (evenly spaced over the part
/// of the sweep where the inclusion was found, plus a margin), each with its contour (green) and
/// a caption strip under the image (frame, found and area, or the reason), a scale bar of
/// `mm_per_px` (0: none) and a header line; no wider than `max_width_px`. Written by extension
/// (PNG, JPG) with write_overlay.
cv::Mat overlay_montage(const std::vector<cv::Mat>& images, const Contours& contours, int max_width_px = 2400,
                        double mm_per_px = 0.0, int max_tiles = 24);
void write_overlay(const std::string& path, const std::vector<cv::Mat>& images, const Contours& contours,
                   double mm_per_px = 0.0);

}  // namespace mcscan::reconstruction
