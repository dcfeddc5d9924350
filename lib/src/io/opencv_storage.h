// The files OpenCV's cv::FileStorage writes (YAML "%YAML:1.0", JSON, XML <opencv_storage>), read
// as a plain tree with yaml-cpp and tinyxml2. Not with OpenCV's own parser: it crashes and loops
// forever on malformed files (fuzz_calibration findings), and a user's calibration file must get
// an error naming it instead.
#pragma once

#include <opencv2/core/mat.hpp>
#include <string>
#include <string_view>
#include <vector>

namespace mcscan::io::detail {

/// One value of such a file: a scalar (its text), a sequence or a map (keys in file order).
struct StorageNode {
  enum class Kind { Scalar, Seq, Map };
  struct Field;
  Kind kind = Kind::Scalar;
  std::string scalar;
  std::vector<StorageNode> items;
  std::vector<Field> fields;

  /// The map's value for `key`, nullptr when absent or when this is not a map.
  const StorageNode* find(std::string_view key) const;
};

struct StorageNode::Field {
  std::string key;
  StorageNode value;
};

/// The root map of the file. The syntax is told by the first non-blank character: '<' XML,
/// '{' JSON, anything else YAML. Throws FileError(path, ...) naming the line when it cannot be
/// parsed, when the root is not a map, or when it nests deeper than a calibration ever does.
StorageNode read_opencv_storage(const std::string& path);

/// The number a scalar holds (YAML's .nan / .inf spellings included); false when it is not one.
bool storage_number(const StorageNode& n, double& value);
/// The integer a scalar holds; false when it is not an integer.
bool storage_int(const StorageNode& n, int& value);

/// An `opencv-matrix` node ({rows, cols, dt, data}) or a plain sequence of numbers (a 1xN row) as
/// a CV_64F matrix. Throws FileError(path, "key 'KEY': ...") naming what is wrong.
cv::Mat storage_matrix(const StorageNode& n, const std::string& path, const std::string& key);

}  // namespace mcscan::io::detail
