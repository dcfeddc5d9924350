#pragma once
// Stereo calibration in OpenCV's own key names (stereo_calib / stereoCalibrate):
// M1 D1 M2 D2 (intrinsics, distortion), R T (right camera from left camera: p_in_right = R p_in_left + T,
// T in mm), optional R1 R2 P1 P2 Q (rectification). The left camera is the camera frame C.
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace mcscan::io {

struct StereoCalibration {
  cv::Size image_size;   // per eye, pixels
  cv::Mat M1, D1, M2, D2;  // CV_64F 3x3 and 1xN
  cv::Mat R, T;            // CV_64F 3x3 and 3x1 (mm)
  cv::Mat R1, R2, P1, P2, Q;  // optional (empty when absent)

  /// Throws InvalidArgument naming the field on wrong sizes, non-finite values or a zero baseline.
  void validate() const;
  double baseline_mm() const;
  /// True when R1 R2 P1 P2 Q are all present.
  bool has_rectification() const;
  /// Fills R1 R2 P1 P2 Q with cv::stereoRectify (CALIB_ZERO_DISPARITY, the given alpha).
  void compute_rectification(double alpha = 0.0);
};

/// Reads an OpenCV FileStorage file (.yaml/.yml/.xml). Accepts the image size as `image_size`
/// ([w, h]) or `image_width`/`image_height`; may be absent only when `image_size_fallback` is given.
/// Throws FileError naming the file and the missing/bad key.
StereoCalibration read_stereo_calibration(const std::string& path,
                                          cv::Size image_size_fallback = cv::Size());
/// The same from several files whose keys are merged, first file first: e.g. OpenCV's
/// stereo_calib sample writes intrinsics.yml (M1 D1 M2 D2) and extrinsics.yml (R T R1 R2 P1 P2 Q).
StereoCalibration read_stereo_calibration(const std::vector<std::string>& paths,
                                          cv::Size image_size_fallback = cv::Size());
/// Writes image_width image_height M1 D1 M2 D2 R T (and R1 R2 P1 P2 Q when present).
void write_stereo_calibration(const std::string& path, const StereoCalibration& calib);

}  // namespace mcscan::io
