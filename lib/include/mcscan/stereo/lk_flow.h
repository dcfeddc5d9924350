#pragma once
// cv::calcOpticalFlowPyrLK and cv::buildOpticalFlowPyramid (the same functions, the same
// defaults and results) through the optical-flow module libmcscan_video.so, loaded on the first
// call (mcscan/io/module.h: $MCSCAN_VIDEO_MODULE, else <exe>/../lib/mcscan/, the build tree):
// OpenCV's video library pulls in dnn and protobuf, ~12 ms of every start-up otherwise.
#include <opencv2/core.hpp>

namespace mcscan::stereo {

void lk_flow(cv::InputArray prev, cv::InputArray next, cv::InputArray prev_pts, cv::InputOutputArray next_pts,
             cv::OutputArray status, cv::OutputArray err, cv::Size window = cv::Size(21, 21), int max_level = 3,
             cv::TermCriteria criteria = cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 30, 0.01),
             int flags = 0, double min_eig_threshold = 1e-4);

int lk_pyramid(cv::InputArray image, cv::OutputArrayOfArrays pyramid, cv::Size window, int max_level,
               bool derivatives = true);

}  // namespace mcscan::stereo
