#pragma once
// Reading one image file with bounded memory: the decoded size is capped (core/limits.h,
// MCSCAN_MAX_IMAGE_PIXELS, applied through OpenCV's OPENCV_IO_MAX_IMAGE_PIXELS) and every
// failure, a decompression bomb included, is a FileError naming the file.
#include <opencv2/core.hpp>
#include <string>

namespace mcscan::io {

/// cv::imread(path, flags), but throws FileError naming `path` when the file is missing, cannot be
/// decoded, or decodes to more pixels than the cap. Never returns an empty Mat.
cv::Mat read_image(const std::string& path, int flags);

}  // namespace mcscan::io
