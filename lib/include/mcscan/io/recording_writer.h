#pragma once
// Writes a stereo recording folder (docs/formats.md): recording.yaml (manifest, written first and
// updated as frames land, so an aborted run leaves a readable prefix), calibration.yaml and the
// left/right streams as lossless video (HuffYUV colour, uncompressed grey) (left.avi, right.avi), PNG folders (left/, right/)
// or lossy Motion-JPEG video (left.avi, right.avi).
// Each stream is encoded in its own worker thread; the output is deterministic for the same frames.
#include <yaml-cpp/yaml.h>

#include <cstddef>
#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "mcscan/io/calibration.h"

namespace mcscan::io {

/// Video: lossless AVI (HuffYUV colour, uncompressed grey), bit-exact (ground-truth comparisons,
/// the evaluation); Png: PNG folders (lossless); Mjpeg: Motion-JPEG AVI, lossy, ~1/10 the size of
/// Video (to keep or share a recording where exact pixels are not needed; docs/formats.md).
enum class StreamFormat { Video, Png, Mjpeg };
/// "video" / "png" / "mjpeg"; throws InvalidArgument("format", ...).
StreamFormat parse_stream_format(const std::string& name);
std::string to_string(StreamFormat format);

struct RecordingWriterOptions {
  std::string dir;                        // created if missing
  double fps = 25.0;
  StreamFormat format = StreamFormat::Video;
  bool grey = false;                      // frames are CV_8UC1 (else CV_8UC3 BGR)
  std::string source;                     // free text: what made the recording (e.g. the command)
  YAML::Node scene;                       // optional map copied into the manifest under `scene`
  std::string ground_truth;               // optional file name (relative) stored in the manifest
  std::size_t manifest_every = 25;        // rewrite the manifest every N frames
  void validate() const;
};

class RecordingWriter {
 public:
  /// Writes calibration.yaml and an initial manifest (frame_count 0, complete false).
  /// Throws FileError when the folder or the streams cannot be created.
  RecordingWriter(const RecordingWriterOptions& options, const StereoCalibration& calibration);
  /// Without finish() (e.g. an exception) the streams are closed and the manifest keeps
  /// complete: false with the frames written so far.
  ~RecordingWriter();
  RecordingWriter(const RecordingWriter&) = delete;
  RecordingWriter& operator=(const RecordingWriter&) = delete;

  /// Queues one stereo frame (copied); sizes and type must match the calibration and `grey`.
  void write(const cv::Mat& left, const cv::Mat& right);
  /// Flushes the streams and writes the final manifest (complete: true).
  void finish();
  std::size_t frames_queued() const;
  const std::string& dir() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mcscan::io
