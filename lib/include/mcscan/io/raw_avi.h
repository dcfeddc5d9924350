#pragma once
// Uncompressed 8-bit grey AVI streams (fourcc Y800 / GREY, what the recording writer writes for
// grey recordings) read without the codec module: the frames are the payloads of the AVI's
// '00dc'/'00db' chunks, read with one pread each into the caller's buffer. Through OpenCV's
// FFmpeg backend each grey frame was expanded to BGR (swscale) and converted back to grey, and
// the first video file of a process loaded ~250 shared libraries (docs/performance.md,
// "Decode (item 1)"). Anything else (another codec, a stream whose chunks do not all hold one
// whole w x h frame, an unfinished file) is not opened here: the caller uses the codec path.
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::io {

class RawGreyAvi {
 public:
  /// The file as a raw grey AVI, or nullptr when it is not one (or not complete and consistent):
  /// RIFF 'AVI ' (and OpenDML 'AVIX' parts), one video stream, BITMAPINFOHEADER with 8 bits and
  /// compression Y800/GREY, positive height (top-down rows), every frame chunk w * h bytes
  /// inside the file. Never throws for a file that merely is something else.
  static std::unique_ptr<RawGreyAvi> open(const std::string& path);
  ~RawGreyAvi();
  RawGreyAvi(const RawGreyAvi&) = delete;
  RawGreyAvi& operator=(const RawGreyAvi&) = delete;

  std::size_t count() const { return offsets_.size(); }
  cv::Size size() const { return size_; }
  double fps() const { return fps_; }
  const std::string& path() const { return path_; }
  /// Frame i into `out` (CV_8UC1, its buffer reused when the size matches). Throws FileError
  /// naming the file and frame when the read fails (e.g. the file was truncated since open).
  void read(std::size_t i, cv::Mat& out) const;

 private:
  RawGreyAvi() = default;
  std::string path_;
  int fd_ = -1;
  cv::Size size_;
  double fps_ = 0.0;
  std::vector<std::uint64_t> offsets_;  // file offset of each frame's pixels
};

}  // namespace mcscan::io
