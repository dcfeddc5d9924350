#pragma once
// A stereo recording: a folder with recording.yaml (manifest), calibration.yaml, left/right
// streams (lossless video or PNG folders) and optional ground truth. Also opens user recordings:
// two videos, two image folders, or one side-by-side video. See docs/formats.md.
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "mcscan/io/calibration.h"

namespace mcscan::io {

class Recording {
 public:
  virtual ~Recording() = default;
  virtual std::size_t frame_count() const = 0;
  virtual double fps() const = 0;
  virtual const StereoCalibration& calibration() const = 0;
  /// Reads frame i (8-bit, grey or BGR as stored, grey after set_grey(true)) into `left` and
  /// `right`, reusing their buffers when the size matches (no allocation per frame). Throws
  /// FileError if the frame cannot be decoded.
  virtual void read(std::size_t i, cv::Mat& left, cv::Mat& right) = 0;
  /// Deliver grey frames (what the motion estimator and the tracker use) whatever the stored colour.
  virtual void set_grey(bool grey) = 0;
  /// The folder or file the recording came from (for messages).
  virtual const std::string& source() const = 0;
  /// Path of ground_truth.yaml when the recording has one.
  virtual std::optional<std::string> ground_truth_path() const = 0;
};

/// A numbered file pattern such as "left/%06d.png": prefix, the frame number (printf-style width
/// and zero padding, "%d", "%6d", "%06d"; also i/u) and suffix; "%%" is a literal '%'.
/// Parsed by mcscan itself (never handed to printf), so any other '%' in a path is an ordinary character.
struct FramePattern {
  std::string prefix, suffix;
  int width = 0;
  bool zero_pad = false;
  std::string file(std::size_t i) const;
};
/// The pattern in `spec`, or nullopt when it has no frame-number conversion (a plain path).
/// Throws InvalidArgument("pattern") when it has more than one.
std::optional<FramePattern> parse_frame_pattern(const std::string& spec);

/// Opens a recording folder (with recording.yaml) or a user recording described by `spec`.
/// Validates equal left/right frame counts, image size against the calibration and required keys;
/// every error names the file and field.
std::unique_ptr<Recording> open_recording(const std::string& path);

}  // namespace mcscan::io
