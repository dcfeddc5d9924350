#pragma once
// Tracked ultrasound sequences in the PLUS / 3D Slicer sequence metafile format (.mha / .igs.mha
// with LOCAL data, or .mhd + external .raw; zlib-compressed or raw). See docs/formats.md.
//
// Naming: PLUS writes `Seq_FrameNNNN_<From>To<To>Transform`, a 4x4 row-major matrix mapping
// points in <From> to <To>, i.e. `ProbeToTracker` is `tracker_from_probe` in mcscan's convention.
#include <Eigen/Core>
#include <map>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace mcscan::ultrasound {

struct FrameTransform {
  Eigen::Matrix4d matrix = Eigen::Matrix4d::Identity();  // maps From to To (mm)
  bool valid = true;                                     // ...TransformStatus == OK
};

struct SequenceFrame {
  cv::Mat image;                 // CV_8UC1 (MET_UCHAR), CV_16SC1 (MET_SHORT) or CV_32FC1 (MET_FLOAT)
  double timestamp_s = 0.0;      // Seq_FrameNNNN_Timestamp
  std::string image_status = "OK";
  std::map<std::string, FrameTransform> transforms;  // key: "ProbeToTracker" (without "Transform")
  std::map<std::string, std::string> fields;         // any other per-frame field, verbatim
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
};

/// Throws FileError naming the file and the offending field on malformed input.
Sequence read_sequence(const std::string& path);
void write_sequence(const std::string& path, const Sequence& seq, const WriteOptions& opt = {});

}  // namespace mcscan::ultrasound
