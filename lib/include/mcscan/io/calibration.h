#pragma once
// Stereo calibration in OpenCV's own key names (stereo_calib / stereoCalibrate):
// M1 D1 M2 D2 (intrinsics, distortion), R T (right camera from left camera: p_in_right = R p_in_left + T,
// T in mm), optional R1 R2 P1 P2 Q (rectification). The left camera is the camera frame C.
#include <opencv2/core.hpp>
#include <string>

namespace mcscan::io {

struct StereoCalibration {
  cv::Size image_size;   // per eye, pixels
  cv::Mat M1, D1, M2, D2;  // CV_64F 3x3 and 1xN
  cv::Mat R, T;            // CV_64F 3x3 and 3x1 (mm)
  cv::Mat R1, R2, P1, P2, Q;  // optional (empty when absent)

  /// Throws InvalidArgument naming the field on wrong sizes, non-finite values or a zero baseline.
  void validate() const;
  double baseline_mm() const;
};

/// Reads an OpenCV FileStorage file (.yaml/.yml/.xml). Accepts the image size as `image_size`
/// ([w, h]) or `image_width`/`image_height`; may be absent only when `image_size_fallback` is given.
/// Throws FileError naming the file and the missing/bad key.
StereoCalibration read_stereo_calibration(const std::string& path,
                                          cv::Size image_size_fallback = cv::Size());
void write_stereo_calibration(const std::string& path, const StereoCalibration& calib);

}  // namespace mcscan::io
