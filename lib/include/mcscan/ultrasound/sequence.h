#pragma once
// Tracked ultrasound sequences in the PLUS / 3D Slicer sequence metafile format (.mha / .igs.mha
// with LOCAL data, or .mhd + external .raw; zlib-compressed or raw). See docs/formats.md.
//
// Naming: PLUS writes `Seq_FrameNNNN_<From>To<To>Transform`, a 4x4 row-major matrix mapping
// points in <From> to <To>, i.e. `ProbeToTracker` is `tracker_from_probe` in mcscan's convention.
#include <Eigen/Core>
#include <cstdint>
#include <cstdio>
#include <map>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/core/limits.h"

namespace mcscan::ultrasound {

struct FrameTransform {
  Eigen::Matrix4d matrix = Eigen::Matrix4d::Identity();  // maps From to To (mm)
  bool valid = true;                                     // ...TransformStatus == OK
};

struct SequenceFrame {
  cv::Mat image;                 // CV_8UC1 (MET_UCHAR), CV_16SC1 (MET_SHORT) or CV_32FC1 (MET_FLOAT)
  double timestamp_s = 0.0;      // Seq_FrameNNNN_Timestamp (NaN when the file has none for this frame)
  std::string image_status = "OK";
  std::map<std::string, FrameTransform> transforms;  // key: "ProbeToTracker" (without "Transform")
  std::map<std::string, std::string> fields;         // any other per-frame field, verbatim
  /// False when the file has an image for this frame but no Seq_FrameNNNN_* field at all (a gap in
  /// the numbering, as in PLUS's Prostate10_video sample). Such frames are not written back.
  bool has_fields = true;
};

struct Sequence {
  int width = 0, height = 0;
  Eigen::Vector3d spacing_mm{1.0, 1.0, 1.0};  // ElementSpacing
  std::string orientation = "MF";             // UltrasoundImageOrientation (e.g. MF, MFA)
  std::string image_type = "BRIGHTNESS";      // UltrasoundImageType
  std::map<std::string, std::string> header;  // other header keys, verbatim
  std::vector<SequenceFrame> frames;

  /// The transform `name` (e.g. "ProbeToTracker") of frame i, or nullopt if absent or INVALID.
  std::optional<Eigen::Matrix4d> transform(std::size_t i, const std::string& name) const;
};

struct WriteOptions {
  bool compress = true;  // CompressedData = True (zlib)
  int threads = 0;       // deflate threads (0: thread_budget); the bytes do not depend on it
};

struct ReadOptions {
  /// Throw when a frame has an image but no per-frame field (a numbering gap). Default: accept
  /// it with a warning and `has_fields = false` (PLUS itself reads such files).
  bool require_frame_fields = false;
  /// Upper bound of the pixel data a header may claim (bytes); checked before any allocation.
  /// Default 4 GiB, or $MCSCAN_MAX_SEQUENCE_BYTES (core/limits.h).
  std::uint64_t max_data_bytes = limit_value(limits::sequence_bytes);
  /// Upper bound of the frame count (each frame has a fixed overhead beyond its pixels).
  std::size_t max_frames = 1000000;
  /// Skip the pixel data (frames get empty images); header and fields are still checked.
  bool header_only = false;
};

/// Throws FileError naming the file and the offending field on malformed input.
Sequence read_sequence(const std::string& path);
Sequence read_sequence(const std::string& path, const ReadOptions& opt);
/// Parses a whole metafile held in memory (`name` is used in messages). External data files
/// (ElementDataFile = x.raw) are resolved against `data_dir`; an empty `data_dir` refuses them.
Sequence parse_sequence(const std::string& bytes, const std::string& name, const ReadOptions& opt = {},
                        const std::string& data_dir = {});

/// Streaming reader: the header and every frame's fields at construction, then the pixels one
/// frame at a time, so that memory holds one frame (plus zlib's buffers) whatever the length of
/// the sequence. read_sequence is this reader keeping every frame. Errors as read_sequence's
/// (FileError naming the file and field); corrupt zlib data is found when its frame is read.
class SequenceReader {
 public:
  explicit SequenceReader(const std::string& path, const ReadOptions& opt = {});
  ~SequenceReader();
  SequenceReader(const SequenceReader&) = delete;
  SequenceReader& operator=(const SequenceReader&) = delete;

  /// Header, geometry and per-frame fields; the frames' images are empty.
  const Sequence& layout() const;
  std::size_t frame_count() const;
  /// Index of the frame next() reads.
  std::size_t position() const;
  /// Bytes of pixels in all frames (only one frame's worth is ever held; ReadOptions::
  /// max_data_bytes caps one frame here, the whole sequence in read_sequence).
  std::uint64_t pixel_bytes() const;
  /// The pixels of the next frame into `image` (a new buffer); false after the last frame.
  bool next(cv::Mat& image);
  /// Frame i (raw data: a seek; zlib data: decoded from the start again when i is behind).
  cv::Mat read(std::size_t i);
  void rewind();
  /// After the last frame: checks that the zlib stream ends there, exactly (nothing for raw data).
  void finish();
  /// Decodes every remaining frame without keeping it, then finish(): the whole file is checked.
  void validate();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Writes .mha/.igs.mha (LOCAL data) or .mhd/.igs.mhd (+ <stem>.raw, or <stem>.zraw if compressed),
/// with the header keys in the order PLUS writes them and ElementDataFile last.
void write_sequence(const std::string& path, const Sequence& seq, const WriteOptions& opt = {});

/// As write_sequence, with the pixel data already compressed: `zlib` is every frame's pixels in
/// order through a DeflateStream (ultrasound/deflate.h) of level 1, e.g. fed while the frames were
/// produced; the frames' images may be empty, `cv_type` is their pixel type.
void write_compressed_sequence(const std::string& path, const Sequence& seq, int cv_type, const std::string& zlib);

/// The text header write_sequence would produce (for `compressed_size` bytes of zlib data, or
/// uncompressed when compressed_size < 0). `data_file` is "LOCAL" or the external file name.
std::string format_header(const Sequence& seq, const std::string& data_file, long long compressed_size = -1);

/// Incremental writer for live sessions: appends each frame's pixels to <stem>.raw (uncompressed)
/// and rewrites the .mhd header atomically (temp file + rename) every `flush_every` frames and on
/// close(), so a killed session leaves a readable sequence of the frames flushed so far. (The
/// reader tolerates whole frames in the .raw beyond the header's count, with a warning.)
class SequenceWriter {
 public:
  /// `layout` gives width, height, spacing, orientation and extra header keys (its frames are
  /// ignored); `cv_type` the pixel type of every frame (CV_8UC1, CV_16SC1, CV_32FC1...).
  SequenceWriter(const std::string& mhd_path, const Sequence& layout, int cv_type = CV_8UC1,
                 int flush_every = 25);
  ~SequenceWriter();  // close()s; errors are logged, not thrown
  SequenceWriter(const SequenceWriter&) = delete;
  SequenceWriter& operator=(const SequenceWriter&) = delete;

  /// Throws InvalidArgument if the image size or type differs from the layout.
  void append(const SequenceFrame& frame);
  /// Flushes pixels to disk and rewrites the header with every frame appended so far.
  void flush();
  void close();
  std::size_t frames_written() const { return meta_.frames.size(); }
  const std::string& path() const { return path_; }

 private:
  std::string path_, raw_path_;
  Sequence meta_;  // frames hold fields only (no pixels)
  int cv_type_;
  int flush_every_;
  std::FILE* raw_ = nullptr;
  std::size_t since_flush_ = 0;
};

/// OpenCV type of a MET element type and channel count ("MET_UCHAR" -> CV_8UC1); -1 if unknown.
int cv_type_of(const std::string& met_type, int channels = 1);
/// MET element type of an OpenCV depth ("MET_UCHAR"...); throws InvalidArgument if unsupported.
std::string met_type_of(int cv_type);

}  // namespace mcscan::ultrasound
