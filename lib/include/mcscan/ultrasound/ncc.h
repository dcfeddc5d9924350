#pragma once
// Ultrasound stabilisation measured as in the paper (§3, Fig. 4): the normalised cross-correlation
// of every frame against a reference frame (the frame at the exhale position), over an optional
// region or mask.
//
// NCC(a, b) = sum (a - mean a)(b - mean b) / sqrt(sum (a - mean a)^2 * sum (b - mean b)^2),
// which lies in [-1, 1]. The paper's range is [0, 1]: negative correlation (an anti-correlated,
// i.e. unrelated, image) is clamped to 0. Constant images have no correlation: two constant images
// (equal or not) give 0/0, undefined: NaN, counted as undefined_frames and left out of the
// summary (issue 13; it used to score 1 when equal); one constant image scores 0 (a probe without
// contact gives a black frame, which shares nothing with a textured reference).
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::ultrasound {

/// Raw NCC in [-1, 1] of two single- or multi-channel images of the same size (converted to grey),
/// over the non-zero pixels of `mask` (CV_8UC1, same size) when given. Constant images: see above
/// (NaN when both are constant).
/// Throws InvalidArgument on size/type mismatch or an empty mask.
double ncc_raw(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask = cv::Mat());
/// The paper's measure: max(0, ncc_raw); NaN (undefined) when both images are constant.
double ncc(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask = cv::Mat());

struct ReferenceSpec {
  enum class Kind { Index, First, Exhale };
  Kind kind = Kind::Exhale;
  std::size_t index = 0;
};
/// "first", "exhale" or a frame index. Throws InvalidArgument("reference", ...).
ReferenceSpec parse_reference(const std::string& text);
std::string to_string(const ReferenceSpec& r);

/// Where the exhale frame of a sequence comes from, most precise first:
///  1. `model` (a breathing model given by the caller) or the header key `BreathingModel`
///     ("z0_mm b_mm tau_frames phi_rad n fps", written by `mcscan simulate ultrasound`): the frame
///     whose timestamp is nearest to the first exhale time of Eq. (1) within the recording;
///  2. the per-frame ground truth `TissueOffset` (mm, Eq. (1) offset; 0 = exhale, -b = inhale):
///     the first frame with the largest offset (also when the model has no exhale inside the
///     recording);
///  3. a model without an exhale inside the recording and no ground truth: the frame nearest the
///     model's exhale closest to the recording.
/// Returns nullopt (and says why in `why`) when the sequence has neither.
std::optional<std::size_t> exhale_frame(const Sequence& seq, const std::optional<motion::BreathingModel>& model,
                                        std::string* why = nullptr);
/// "z0 b tau phi n fps" <-> BreathingModel (the BreathingModel header value).
std::string format_breathing_model(const motion::BreathingModel& m);
motion::BreathingModel parse_breathing_model(const std::string& text, const std::string& what = "BreathingModel");

struct NccOptions {
  ReferenceSpec reference;
  std::optional<cv::Rect> roi;  // x, y, w, h in pixels
  cv::Mat mask;                 // CV_8UC1, image size; combined with roi when both are given
  std::optional<motion::BreathingModel> model;  // for reference = exhale
  /// Throws InvalidArgument naming the field (roi outside the image, mask of the wrong size...).
  void validate(int width, int height) const;
};

struct NccSummary {
  std::size_t frames = 0;  // frames scored (ImageStatus OK)
  double mean = 0, std = 0, min = 0, p05 = 0;  // population std; p05 by linear interpolation
};

struct NccResult {
  std::vector<double> ncc;      // per frame, [0, 1]; NaN for frames not scored (ImageStatus != OK) or undefined
  std::vector<double> ncc_raw;  // per frame, [-1, 1] before clamping
  std::vector<double> timestamp_s;
  std::size_t reference_frame = 0;
  std::string reference_source;  // "index", "first", "model", "ground truth TissueOffset"
  std::size_t clamped_frames = 0;   // raw NCC < 0
  std::size_t constant_frames = 0;  // frames (in the region) without any variation
  std::size_t undefined_frames = 0; // constant frames against a constant reference: NaN, not in the summary
  NccSummary summary;
};

/// Per-frame NCC of `seq` against its reference frame. Throws InvalidArgument for an empty
/// sequence, a reference out of range, or `exhale` without a model or ground truth.
NccResult compute_ncc(const Sequence& seq, const NccOptions& opt);
/// The same, streaming: one frame in memory at a time besides the reference, whatever the length
/// of the sequence (the reader is rewound; its frames are read once more for the reference).
NccResult compute_ncc(SequenceReader& reader, const NccOptions& opt);
NccResult compute_ncc(const std::string& sequence_path, const NccOptions& opt);
NccSummary summarize(const std::vector<double>& values);

/// Plots NCC curves (NCC in [0, 1] on y) with a legend and the reference frame marked, as the
/// paper's Fig. 4: time in seconds on x when every curve has finite timestamps (from the first
/// frame), else the frame index. The format follows the extension: .png or .svg (io::write_chart).
struct NccCurve {
  std::string label;
  std::vector<double> ncc;
  std::vector<double> timestamp_s;             // per frame (may be empty)
  std::optional<std::size_t> reference_frame;  // marked with a dashed line
};
void plot_ncc(const std::string& path, const std::vector<NccCurve>& curves, const std::string& title = "");

}  // namespace mcscan::ultrasound
