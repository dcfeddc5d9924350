// Hand-eye calibration file (see hand_eye.h).
#include "mcscan/io/hand_eye.h"

#include <yaml-cpp/yaml.h>

#include <cmath>
#include <sstream>
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/yaml_fields.h"

namespace mcscan::io {

namespace {

Eigen::Isometry3d read_pose(const std::string& path, const YAML::Node& node, const std::string& key) {
  std::vector<double> v;
  try {
    v = node.as<std::vector<double>>();
  } catch (const std::exception&) {
    throw FileError(path, key + ": expected a list of 16 numbers (4x4 row-major, mm)");
  }
  if (v.size() != 16) throw FileError(path, key + ": expected 16 numbers (4x4 row-major, mm), got " + std::to_string(v.size()));
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) {
    if (!std::isfinite(v[static_cast<std::size_t>(i)])) throw FileError(path, key + ": value " + std::to_string(i) + " is not finite");
    m(i / 4, i % 4) = v[static_cast<std::size_t>(i)];
  }
  try {
    return geometry::isometry_from_matrix(m, key);
  } catch (const Error& e) {
    throw FileError(path, e.what());
  }
}

std::string flow(const Eigen::Isometry3d& t) {
  std::ostringstream s;
  s.precision(12);
  s << '[';
  for (int i = 0; i < 16; ++i) s << (i ? ", " : "") << t.matrix()(i / 4, i % 4);
  s << ']';
  return s.str();
}

}  // namespace

namespace {
HandEyeCalibration parse_hand_eye(const std::string& path, const YAML::Node& root);
}  // namespace

HandEyeCalibration read_hand_eye(const std::string& path) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const std::exception& e) {
    throw FileError(path, std::string("cannot read hand-eye calibration: ") + e.what());
  }
  try {
    return parse_hand_eye(path, root);
  } catch (const YAML::Exception& e) {  // a key or value of an unexpected kind (fuzz_calibration finding)
    throw FileError(path, std::string("unexpected structure: ") + e.what());
  }
}

namespace {
HandEyeCalibration parse_hand_eye(const std::string& path, const YAML::Node& root) {
  if (!root.IsMap()) throw FileError(path, "expected a map with base_from_cam (and optionally ee_from_marker, residuals, source)");
  const YamlFields fields(path);
  fields.check_keys(root, {"base_from_cam", "ee_from_marker", "residuals", "source"});
  if (!root["base_from_cam"]) throw FileError(path, "missing key 'base_from_cam' (16 numbers, 4x4 row-major, mm)");
  HandEyeCalibration c;
  c.base_from_cam = read_pose(path, root["base_from_cam"], "base_from_cam");
  if (root["ee_from_marker"]) c.ee_from_marker = read_pose(path, root["ee_from_marker"], "ee_from_marker");
  if (const YAML::Node r = root["residuals"]) {
    if (!r.IsMap()) fields.wrong_type(r, "residuals", "a map of translation_mm, rotation_deg, reprojection_px, poses");
    fields.check_keys(r, {"translation_mm", "rotation_deg", "reprojection_px", "poses"}, "residuals.");
    fields.get(r, "translation_mm", c.residuals.translation_mm, "residuals.");
    fields.get(r, "rotation_deg", c.residuals.rotation_deg, "residuals.");
    fields.get(r, "reprojection_px", c.residuals.reprojection_px, "residuals.");
    fields.get(r, "poses", c.residuals.poses, "residuals.");
  }
  fields.get(root, "source", c.source);
  return c;
}
}  // namespace

void write_hand_eye(const std::string& path, const HandEyeCalibration& c) {
  std::ostringstream s;
  s.precision(9);
  s << "# mcscan hand-eye calibration: 4x4 row-major, millimetres (docs/robot.md)\n";
  if (!c.source.empty()) {
    YAML::Emitter e;
    e << c.source;
    s << "source: " << e.c_str() << "\n";
  }
  s << "base_from_cam: " << flow(c.base_from_cam) << "\n";
  if (c.ee_from_marker) s << "ee_from_marker: " << flow(*c.ee_from_marker) << "\n";
  s << "residuals:\n"
    << "  translation_mm: " << c.residuals.translation_mm << "\n"
    << "  rotation_deg: " << c.residuals.rotation_deg << "\n"
    << "  reprojection_px: " << c.residuals.reprojection_px << "\n"
    << "  poses: " << c.residuals.poses << "\n";
  write_text_atomic(path, s.str());
}

}  // namespace mcscan::io
