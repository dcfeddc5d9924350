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

/// Opens a recording folder (with recording.yaml) or a user recording described by `spec`.
/// Validates equal left/right frame counts, image size against the calibration and required keys;
/// every error names the file and field.
std::unique_ptr<Recording> open_recording(const std::string& path);

}  // namespace mcscan::io
