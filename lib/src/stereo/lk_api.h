#pragma once
// The table of the optical-flow module (lib/video/mcscan_video.cpp, libmcscan_video.so): OpenCV's
// video library, which pulls in dnn and protobuf, loaded on the first Lucas-Kanade call
// (mcscan/stereo/lk_flow.h). Built from the same sources and OpenCV core: cv types cross.
#include <opencv2/core.hpp>

namespace mcscan::stereo::detail {

struct LkApi {
  void (*flow)(cv::InputArray prev, cv::InputArray next, cv::InputArray prev_pts, cv::InputOutputArray next_pts,
               cv::OutputArray status, cv::OutputArray err, cv::Size window, int max_level, cv::TermCriteria criteria,
               int flags, double min_eig_threshold);
  int (*pyramid)(cv::InputArray image, cv::OutputArrayOfArrays pyramid, cv::Size window, int max_level, bool derivatives);
};

inline constexpr const char* kLkModule = "libmcscan_video.so";
inline constexpr const char* kLkModuleEnv = "MCSCAN_VIDEO_MODULE";
inline constexpr const char* kLkApiSymbol = "mcscan_video_api";

}  // namespace mcscan::stereo::detail
