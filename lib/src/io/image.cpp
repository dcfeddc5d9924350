#include "mcscan/io/image.h"

#include <cstdlib>
#include <filesystem>
#include <new>

#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"
#include "mcscan/io/media.h"

namespace mcscan::io {

namespace {
// OpenCV reads OPENCV_IO_MAX_IMAGE_PIXELS once, at its first decode: set it before that (unless
// the user set it), from MCSCAN_MAX_IMAGE_PIXELS.
std::uint64_t install_pixel_cap() {
  static const std::uint64_t cap = [] {
    const std::uint64_t c = limit_value(limits::image_pixels);
    ::setenv("OPENCV_IO_MAX_IMAGE_PIXELS", std::to_string(c).c_str(), /*overwrite=*/0);
    return c;
  }();
  return cap;
}
}  // namespace

cv::Mat read_image(const std::string& path, int flags) {
  const std::uint64_t cap = install_pixel_cap();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw FileError(path, "image file not found");
  cv::Mat m;
  try {
    m = load_image(path, flags);  // through the codec module (mcscan/io/media.h)
  } catch (const cv::Exception& e) {
    throw FileError(path, "cannot decode the image (more than " + std::to_string(cap) + " " + limits::image_pixels.what +
                              "? set " + limits::image_pixels.env + " to raise the limit): " + e.err);
  } catch (const std::bad_alloc&) {
    throw FileError(path, "out of memory decoding the image");
  }
  if (m.empty())
    throw FileError(path, "cannot read the image (not an image, corrupt, or more than " + std::to_string(cap) + " " +
                              limits::image_pixels.what + ": " + limits::image_pixels.env + ")");
  try {
    check_limit(limits::image_pixels, static_cast<long double>(m.total()), "decoded image");
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  }
  return m;
}

}  // namespace mcscan::io
