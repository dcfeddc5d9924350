#pragma once
// The interface between mcscan and its codec module (lib/media/mcscan_media.cpp, a shared
// module loaded with dlopen on first use; see mcscan/io/media.h). Both sides are built from the
// same sources with the same compiler and OpenCV core, so C++ types cross the boundary.
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::io::detail {

struct VideoReaderBackend {
  virtual ~VideoReaderBackend() = default;
  virtual bool is_open() const = 0;
  virtual double get(int prop) const = 0;
  virtual bool set(int prop, double value) = 0;
  virtual bool read(cv::Mat& frame) = 0;
  virtual bool grab() = 0;
  virtual bool retrieve(cv::Mat& frame) = 0;
};

struct VideoWriterBackend {
  virtual ~VideoWriterBackend() = default;
  virtual bool is_open() const = 0;
  virtual void write(const cv::Mat& frame) = 0;
};

struct MediaApi {
  virtual ~MediaApi() = default;
  virtual cv::Mat imread(const std::string& path, int flags) = 0;
  virtual bool imwrite(const std::string& path, const cv::Mat& image, const std::vector<int>& params) = 0;
  virtual bool imencode(const std::string& ext, const cv::Mat& image, std::vector<unsigned char>& buf,
                        const std::vector<int>& params) = 0;
  virtual cv::Mat imdecode(const std::vector<unsigned char>& buf, int flags) = 0;
  virtual std::unique_ptr<VideoReaderBackend> open_reader(const std::string& path, int api,
                                                          const std::vector<int>& params) = 0;
  virtual std::unique_ptr<VideoReaderBackend> open_device(int device, int api) = 0;
  virtual std::unique_ptr<VideoWriterBackend> open_writer(const std::string& path, int api, int fourcc, double fps,
                                                          cv::Size size, bool is_color) = 0;
};

// Exported by the module: returns its (static) API object. The name carries the ABI version.
using MediaApiFn = MediaApi* (*)();
inline constexpr const char* kMediaApiSymbol = "mcscan_media_api_v2";

}  // namespace mcscan::io::detail
