// mcscan's optical-flow module: cv::calcOpticalFlowPyrLK and cv::buildOpticalFlowPyramid behind
// lib/src/stereo/lk_api.h, so that OpenCV's video library (with dnn and protobuf, ~12 ms of
// relocations and initialisers) is loaded by the commands that track, not by every start-up.
#include <opencv2/video/tracking.hpp>

#include "../src/stereo/lk_api.h"

namespace {

void flow(cv::InputArray prev, cv::InputArray next, cv::InputArray prev_pts, cv::InputOutputArray next_pts,
          cv::OutputArray status, cv::OutputArray err, cv::Size window, int max_level, cv::TermCriteria criteria,
          int flags, double min_eig_threshold) {
  cv::calcOpticalFlowPyrLK(prev, next, prev_pts, next_pts, status, err, window, max_level, criteria, flags,
                           min_eig_threshold);
}

int pyramid(cv::InputArray image, cv::OutputArrayOfArrays out, cv::Size window, int max_level, bool derivatives) {
  return cv::buildOpticalFlowPyramid(image, out, window, max_level, derivatives);
}

}  // namespace

extern "C" __attribute__((visibility("default"))) const void* mcscan_video_api() {
  static const mcscan::stereo::detail::LkApi api{&flow, &pyramid};
  return &api;
}
