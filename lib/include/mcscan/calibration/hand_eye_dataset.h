#pragma once
// A hand-eye dataset folder (docs/formats.md, "Hand-eye dataset"):
//   poses.csv          header `image,measured_cp`; one line per pair: the image path relative to
//                      the folder, then base_from_ee (measured_cp) as 16 numbers, 4x4 row-major, mm
//   left/NNNNNN.png    the left endoscope images (8-bit)
//   calibration.yaml   stereo calibration of the endoscope (OpenCV keys; M1 D1 are used)
//   ground_truth.yaml  simulated data only: the true base_from_cam and ee_from_marker in the
//                      hand-eye file format (mcscan/io/hand_eye.h)
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "mcscan/calibration/hand_eye.h"

namespace mcscan::calibration {

inline constexpr const char* kHandEyePosesFile = "poses.csv";
inline constexpr const char* kHandEyeCalibrationFile = "calibration.yaml";
inline constexpr const char* kHandEyeTruthFile = "ground_truth.yaml";

struct HandEyeDatasetEntry {
  std::string image;  // relative to the dataset folder
  Eigen::Isometry3d base_from_ee = Eigen::Isometry3d::Identity();  // measured_cp (mm)
};

/// Reads DIR/poses.csv. Throws FileError naming the file and line (missing file, bad header, not 16
/// numbers, not a rigid transform, no pairs).
std::vector<HandEyeDatasetEntry> read_hand_eye_poses(const std::string& dir);
/// Writes DIR/poses.csv (temporary name, then renamed). Image names must not contain ',' or a newline
/// (InvalidArgument).
void write_hand_eye_poses(const std::string& dir, const std::vector<HandEyeDatasetEntry>& entries);
/// Reads the images of the entries (FileError naming an image that cannot be read or is not 8-bit).
std::vector<HandEyePair> load_hand_eye_pairs(const std::string& dir, const std::vector<HandEyeDatasetEntry>& entries);

}  // namespace mcscan::calibration
