#include "mcscan/io/media.h"

#include "mcscan/core/error.h"
#include "mcscan/io/module.h"
#include "media_api.h"


namespace mcscan::io {

namespace {

/// The codec module's table, loaded on first use (mcscan/io/module.h: $MCSCAN_MEDIA_MODULE, else
/// <exe>/../lib/mcscan/, then the build tree; a failure names every path tried).
detail::MediaApi& api() {
  static detail::MediaApi* const table = static_cast<detail::MediaApi*>(
      const_cast<void*>(load_module_entry("libmcscan_media.so", "MCSCAN_MEDIA_MODULE", detail::kMediaApiSymbol)));
  return *table;
}

}  // namespace

cv::Mat load_image(const std::string& path, int flags) { return api().imread(path, flags); }

bool save_image(const std::string& path, const cv::Mat& image, const std::vector<int>& params) {
  return api().imwrite(path, image, params);
}

bool encode_image(const std::string& ext, const cv::Mat& image, std::vector<unsigned char>& buf,
                  const std::vector<int>& params) {
  return api().imencode(ext, image, buf, params);
}

cv::Mat decode_image(const std::vector<unsigned char>& buf, int flags) { return api().imdecode(buf, flags); }

VideoReader::VideoReader() = default;
VideoReader::~VideoReader() = default;
VideoReader::VideoReader(VideoReader&&) noexcept = default;
VideoReader& VideoReader::operator=(VideoReader&&) noexcept = default;
bool VideoReader::open(const std::string& path, int api_preference, const std::vector<int>& params) {
  impl_ = api().open_reader(path, api_preference, params);
  if (!impl_->is_open()) impl_.reset();
  return impl_ != nullptr;
}
bool VideoReader::open(int device, int api_preference) {
  impl_ = api().open_device(device, api_preference);
  if (!impl_->is_open()) impl_.reset();
  return impl_ != nullptr;
}
bool VideoReader::is_open() const { return impl_ != nullptr; }
double VideoReader::get(int prop) const { return impl_ ? impl_->get(prop) : 0.0; }
bool VideoReader::set(int prop, double value) { return impl_ && impl_->set(prop, value); }
bool VideoReader::read(cv::Mat& frame) {
  if (!impl_ || !impl_->read(frame)) {
    frame.release();
    return false;
  }
  return true;
}
bool VideoReader::grab() { return impl_ && impl_->grab(); }
bool VideoReader::retrieve(cv::Mat& frame) {
  if (!impl_ || !impl_->retrieve(frame)) {
    frame.release();
    return false;
  }
  return true;
}
void VideoReader::release() { impl_.reset(); }

VideoWriter::VideoWriter() = default;
VideoWriter::~VideoWriter() = default;
VideoWriter::VideoWriter(VideoWriter&&) noexcept = default;
VideoWriter& VideoWriter::operator=(VideoWriter&&) noexcept = default;
bool VideoWriter::open(const std::string& path, int api_preference, int fourcc, double fps, cv::Size size, bool is_color) {
  impl_ = api().open_writer(path, api_preference, fourcc, fps, size, is_color);
  if (!impl_->is_open()) impl_.reset();
  return impl_ != nullptr;
}
bool VideoWriter::is_open() const { return impl_ != nullptr; }
void VideoWriter::write(const cv::Mat& frame) {
  if (!impl_) throw InvariantError("VideoWriter::write on a writer that is not open");
  impl_->write(frame);
}
void VideoWriter::release() { impl_.reset(); }

}  // namespace mcscan::io
