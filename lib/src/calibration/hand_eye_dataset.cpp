// Hand-eye dataset folder: poses.csv and the images (see hand_eye_dataset.h).
#include "mcscan/calibration/hand_eye_dataset.h"

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/image.h
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/image.h"

namespace mcscan::calibration {

namespace fs = std::filesystem;

std::vector<HandEyeDatasetEntry> read_hand_eye_poses(const std::string& dir) {
  const std::string path = (fs::path(dir) / kHandEyePosesFile).string();
  std::ifstream in(path);
  if (!in) throw FileError(path, "cannot open (a hand-eye dataset has poses.csv: image,measured_cp)");
  std::string line;
  if (!std::getline(in, line)) throw FileError(path, "empty (expected the header 'image,measured_cp')");
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line != "image,measured_cp") throw FileError(path, "line 1: expected the header 'image,measured_cp', got '" + line + "'");
  std::vector<HandEyeDatasetEntry> out;
  int n = 1;
  while (std::getline(in, line)) {
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty() || line[0] == '#') continue;
    const auto comma = line.find(',');
    if (comma == std::string::npos || comma == 0)
      throw FileError(path, "line " + std::to_string(n) + ": expected 'image,16 numbers (4x4 row-major, mm)'");
    HandEyeDatasetEntry e;
    e.image = line.substr(0, comma);
    try {
      const Eigen::Matrix4d m = geometry::parse_matrix_row_major(line.substr(comma + 1), "measured_cp");
      e.base_from_ee = geometry::isometry_from_matrix(m, "measured_cp");
    } catch (const InvalidArgument& err) {
      throw FileError(path, "line " + std::to_string(n) + " (" + e.image + "): " + err.what());
    }
    out.push_back(e);
  }
  if (out.empty()) throw FileError(path, "no pairs (one line per image: image,measured_cp)");
  return out;
}

void write_hand_eye_poses(const std::string& dir, const std::vector<HandEyeDatasetEntry>& entries) {
  std::ostringstream s;
  s << "image,measured_cp\n";
  for (const auto& e : entries) {
    if (e.image.empty() || e.image.find_first_of(",\n\r") != std::string::npos)
      throw InvalidArgument("image", "'" + e.image + "': must be non-empty without ',' or newlines");
    s << e.image << ',' << geometry::format_matrix_row_major(e.base_from_ee.matrix()) << '\n';
  }
  io::write_text_atomic((fs::path(dir) / kHandEyePosesFile).string(), s.str());
}

std::vector<HandEyePair> load_hand_eye_pairs(const std::string& dir, const std::vector<HandEyeDatasetEntry>& entries) {
  std::vector<HandEyePair> pairs;
  for (const auto& e : entries) {
    const std::string path = (fs::path(dir) / e.image).string();
    if (!fs::exists(path)) throw FileError(path, "image listed in poses.csv does not exist");
    cv::Mat im = io::read_image(path, cv::IMREAD_UNCHANGED);  // FileError naming the file
    if (im.depth() != CV_8U) throw FileError(path, "must be an 8-bit image");
    pairs.push_back({e.image, im, e.base_from_ee});
  }
  return pairs;
}

}  // namespace mcscan::calibration
