#pragma once
// Image and video files. OpenCV's imgcodecs and videoio pull in ~250 shared libraries (FFmpeg,
// GStreamer, GDAL, ...): linked into mcscan they were loaded at every start-up (0.6 s for
// `mcscan --version`). They live in a codec module (libmcscan_media.so) that these functions
// load with dlopen on first use; commands that read no image start in a few milliseconds.
// The module is $MCSCAN_MEDIA_MODULE when set (that path alone), else <exe>/../lib/mcscan/ or the build tree;
// when it cannot be loaded these functions throw FileError naming the places searched.
// The cv:: constants (cv::IMREAD_*, cv::CAP_*, cv::IMWRITE_*) keep their meaning.
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::io {

namespace detail {
struct VideoReaderBackend;
struct VideoWriterBackend;
}  // namespace detail

// The raw OpenCV calls. Most code wants the checked forms instead: io::read_image
// (mcscan/io/image.h: FileError, pixel cap) and io::write_image_atomic (mcscan/io/atomic_file.h:
// temporary name + rename, full disk reported), which are built on these.

/// cv::imread: an empty Mat when the file cannot be read. flags default: IMREAD_UNCHANGED.
cv::Mat load_image(const std::string& path, int flags = -1);
/// cv::imwrite: false when the file cannot be written.
bool save_image(const std::string& path, const cv::Mat& image, const std::vector<int>& params = {});
/// cv::imencode (ext: ".png", ".jpg", ...): false when the format is unknown.
bool encode_image(const std::string& ext, const cv::Mat& image, std::vector<unsigned char>& buf,
                  const std::vector<int>& params = {});
/// cv::imdecode: an empty Mat when `buf` does not decode.
cv::Mat decode_image(const std::vector<unsigned char>& buf, int flags);

/// cv::VideoCapture.
class VideoReader {
 public:
  VideoReader();
  ~VideoReader();
  VideoReader(VideoReader&&) noexcept;
  VideoReader& operator=(VideoReader&&) noexcept;
  /// api: cv::CAP_ANY, cv::CAP_FFMPEG, ...; params: cv::VideoCapture's open parameters.
  bool open(const std::string& path, int api = 0, const std::vector<int>& params = {});
  /// A capture device by index (cv::VideoCapture(int, api)).
  bool open(int device, int api = 0);
  bool is_open() const;
  double get(int prop) const;
  bool set(int prop, double value);
  bool read(cv::Mat& frame);
  bool grab();
  bool retrieve(cv::Mat& frame);
  void release();

 private:
  std::unique_ptr<detail::VideoReaderBackend> impl_;
};

/// cv::VideoWriter.
class VideoWriter {
 public:
  VideoWriter();
  ~VideoWriter();
  VideoWriter(VideoWriter&&) noexcept;
  VideoWriter& operator=(VideoWriter&&) noexcept;
  bool open(const std::string& path, int api, int fourcc, double fps, cv::Size size, bool is_color = true);
  bool is_open() const;
  void write(const cv::Mat& frame);
  void release();
  static constexpr int fourcc(char a, char b, char c, char d) {
    return (a & 255) | ((b & 255) << 8) | ((c & 255) << 16) | ((d & 255) << 24);
  }

 private:
  std::unique_ptr<detail::VideoWriterBackend> impl_;
};

}  // namespace mcscan::io
