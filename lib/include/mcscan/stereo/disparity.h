#pragma once
// Disparity by semi-global matching (OpenCV SGBM; the paper used CSBP on a GPU) restricted to a
// band around the region that is needed: the images are rectified and matched only over the
// region's rows and the columns its disparity range reaches.
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "mcscan/stereo/rectifier.h"

namespace mcscan::stereo {

struct DisparitySettings {
  int min_disparity = 0;       // px, smallest disparity searched
  int num_disparities = 128;   // px, search range (multiple of 16)
  int block_size = 5;          // SGBM matching block (odd, px)
  int p1 = 0, p2 = 0;          // SGBM smoothness penalties; 0 = 8 / 32 * channels * block^2
  int uniqueness_ratio = 10;   // percent margin of the best match
  int disp12_max_diff = 1;     // left-right check (px); < 0 disables
  int speckle_window = 50;     // speckle filter area (px); 0 disables
  int speckle_range = 2;       // max disparity variation within a speckle (px)
  int mode = cv::StereoSGBM::MODE_SGBM_3WAY;  // SGBM mode (3WAY: fastest, single pass)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Disparity (px, CV_32F, NaN where invalid) of `region` (rectified left coordinates) from the
/// raw pair. Only the band [region.y, region.y+h) x [region.x - maxdisp - block, region.x+w) is
/// rectified and matched. The returned map has region.size() (after clipping; `region_out`).
class BandDisparity {
 public:
  BandDisparity(const StereoRectifier& rectifier, const DisparitySettings& settings = {});
  cv::Mat compute(const cv::Mat& raw_left, const cv::Mat& raw_right, const cv::Rect& region,
                  cv::Rect* region_out = nullptr);
  /// The same on already rectified full images (e.g. the Middlebury pairs).
  cv::Mat compute_rectified(const cv::Mat& rect_left, const cv::Mat& rect_right, const cv::Rect& region,
                            cv::Rect* region_out = nullptr);
  void set_range(int min_disparity, int num_disparities);
  /// Refines disparities `disp` (initial values, px) at points `pts` (rectified left px, full image
  /// coordinates, inside the region of the last compute) to sub-pixel precision by pyramidal
  /// Lucas-Kanade between the last rectified band pair (SGBM steps by 1/16 px and peak-locks,
  /// which biases medians). A point whose refinement fails, leaves its row by more than
  /// `max_row_px` or moves more than `max_change_px` from its initial value gets NaN.
  void refine(const std::vector<cv::Point2f>& pts, std::vector<float>& disp, int window_px = 11,
              float max_row_px = 0.5f, float max_change_px = 1.5f) const;
  const DisparitySettings& settings() const { return s_; }

 private:
  cv::Mat match(const cv::Mat& l, const cv::Mat& r, const cv::Rect& band, const cv::Rect& region);
  cv::Rect band_for(const cv::Rect& region, cv::Size size) const;
  const StereoRectifier* rect_;
  DisparitySettings s_;
  cv::Ptr<cv::StereoSGBM> sgbm_;
  int channels_ = -1;
  cv::Mat last_l_, last_r_;  // grey rectified band of the last compute
  cv::Rect last_band_;
};

/// Sub-pixel disparities at points by pyramidal Lucas-Kanade from a rectified left patch to a
/// rectified right patch (grey; each with its own origin in rectified image coordinates, so only
/// the pixels the points need are rectified). `pts` are rectified left pixels (full coordinates),
/// `disp` holds initial disparities (px) and receives the refined ones; NaN stays NaN, and a point
/// whose refinement fails, leaves its row by more than `max_row_px` or changes by more than
/// `max_change_px` gets NaN.
void refine_disparities(const cv::Mat& left_grey, cv::Point left_origin, const cv::Mat& right_grey,
                        cv::Point right_origin, const std::vector<cv::Point2f>& pts, std::vector<float>& disp,
                        int window_px = 11, int levels = 1, float max_row_px = 0.5f, float max_change_px = 1.5f);

/// The image pyramids refine_disparities builds (cv::buildOpticalFlowPyramid; the left one with
/// its Scharr derivatives), built once so that several batches of points (two threads) share them.
void build_lk_pyramid(const cv::Mat& grey, int window_px, int levels, bool derivatives, std::vector<cv::Mat>& pyramid);
/// refine_disparities on pyramids from build_lk_pyramid (left with derivatives, right without),
/// for the points [begin, end) only: the same disparities as the image version, point by point.
void refine_disparities(const std::vector<cv::Mat>& left_pyramid, cv::Point left_origin,
                        const std::vector<cv::Mat>& right_pyramid, cv::Point right_origin,
                        const std::vector<cv::Point2f>& pts, std::vector<float>& disp, int window_px, int levels,
                        float max_row_px, float max_change_px, std::size_t begin, std::size_t end);

/// Bilinear sample of a disparity map with NaN holes: the mean of the valid neighbours weighted
/// bilinearly; NaN when all four are invalid or they disagree by more than `max_spread` px.
float sample_disparity(const cv::Mat& disp32f, float x, float y, float max_spread = 1.0f);

}  // namespace mcscan::stereo
