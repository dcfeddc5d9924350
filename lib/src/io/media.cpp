#include "mcscan/io/media.h"

#include <dlfcn.h>

#include <cstdlib>
#include <filesystem>
#include <mutex>

#include "mcscan/core/error.h"
#include "media_api.h"

namespace fs = std::filesystem;

namespace mcscan::io {

namespace {

constexpr const char* kModuleName = "libmcscan_media.so";

std::vector<std::string> module_candidates() {
  std::vector<std::string> c;
  if (const char* env = std::getenv("MCSCAN_MEDIA_MODULE"); env && *env) c.emplace_back(env);
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) c.push_back((exe.parent_path().parent_path() / "lib" / "mcscan" / kModuleName).string());
#ifdef MCSCAN_MEDIA_MODULE_DIR
  c.push_back((fs::path(MCSCAN_MEDIA_MODULE_DIR) / kModuleName).string());
#endif
  return c;
}

detail::MediaApi& api() {
  static detail::MediaApi* loaded = nullptr;
  static std::string failure;
  static std::once_flag once;
  std::call_once(once, [] {
    std::string tried;
    for (const auto& path : module_candidates()) {
      std::error_code ec;
      if (!fs::exists(path, ec)) {
        tried += (tried.empty() ? "" : "; ") + path + " (missing)";
        continue;
      }
      void* h = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
      if (!h) {
        tried += (tried.empty() ? "" : "; ") + path + " (" + dlerror() + ")";
        continue;
      }
      auto fn = reinterpret_cast<detail::MediaApiFn>(dlsym(h, detail::kMediaApiSymbol));
      if (!fn) {
        tried += (tried.empty() ? "" : "; ") + path + " (no " + detail::kMediaApiSymbol + ")";
        continue;
      }
      loaded = fn();  // the module stays loaded for the life of the process
      return;
    }
    failure = "mcscan's codec module was not found or could not be loaded (tried: " + tried +
              "; set MCSCAN_MEDIA_MODULE to its path)";
  });
  if (!loaded) throw FileError(kModuleName, failure);
  return *loaded;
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
