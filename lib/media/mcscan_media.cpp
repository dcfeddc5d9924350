// mcscan's codec module: OpenCV imgcodecs and videoio behind the small interface of
// lib/src/io/media_api.h. It is a separate shared module, loaded on first use, because those two
// OpenCV libraries pull in ~250 shared libraries (FFmpeg, GStreamer, GDAL, ...) whose loading
// was 87 % of every mcscan start-up (docs/performance.md).
#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "../src/io/media_api.h"

namespace {

using namespace mcscan::io::detail;

class Reader final : public VideoReaderBackend {
 public:
  Reader(const std::string& path, int api, const std::vector<int>& params) { cap_.open(path, api, params); }
  Reader(int device, int api) { cap_.open(device, api); }
  bool is_open() const override { return cap_.isOpened(); }
  double get(int prop) const override { return cap_.get(prop); }
  bool set(int prop, double value) override { return cap_.set(prop, value); }
  bool read(cv::Mat& frame) override { return cap_.read(frame); }
  bool grab() override { return cap_.grab(); }
  bool retrieve(cv::Mat& frame) override { return cap_.retrieve(frame); }

 private:
  cv::VideoCapture cap_;
};

class Writer final : public VideoWriterBackend {
 public:
  Writer(const std::string& path, int api, int fourcc, double fps, cv::Size size, bool is_color) {
    writer_.open(path, api, fourcc, fps, size, is_color);
  }
  bool is_open() const override { return writer_.isOpened(); }
  void write(const cv::Mat& frame) override { writer_.write(frame); }

 private:
  cv::VideoWriter writer_;
};

class Api final : public MediaApi {
 public:
  cv::Mat imread(const std::string& path, int flags) override { return cv::imread(path, flags); }
  bool imwrite(const std::string& path, const cv::Mat& image, const std::vector<int>& params) override {
    return cv::imwrite(path, image, params);
  }
  bool imencode(const std::string& ext, const cv::Mat& image, std::vector<unsigned char>& buf,
                const std::vector<int>& params) override {
    return cv::imencode(ext, image, buf, params);
  }
  cv::Mat imdecode(const std::vector<unsigned char>& buf, int flags) override { return cv::imdecode(buf, flags); }
  std::unique_ptr<VideoReaderBackend> open_reader(const std::string& path, int api, const std::vector<int>& params) override {
    return std::make_unique<Reader>(path, api, params);
  }
  std::unique_ptr<VideoReaderBackend> open_device(int device, int api) override { return std::make_unique<Reader>(device, api); }
  std::unique_ptr<VideoWriterBackend> open_writer(const std::string& path, int api, int fourcc, double fps, cv::Size size,
                                                  bool is_color) override {
    return std::make_unique<Writer>(path, api, fourcc, fps, size, is_color);
  }
};

}  // namespace

extern "C" __attribute__((visibility("default"))) MediaApi* mcscan_media_api_v2() {
  static Api api;
  return &api;
}
