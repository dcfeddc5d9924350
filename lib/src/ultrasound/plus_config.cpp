// PLUS device-set XML through tinyxml2.
#include "mcscan/ultrasound/plus_config.h"

#include <tinyxml2.h>

#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <set>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan::ultrasound {
namespace {

Eigen::Matrix4d parse_matrix(const std::string& text, const std::string& path, const std::string& where) {
  std::istringstream in(text);
  std::vector<double> v;
  for (std::string t; in >> t;) {
    char* end = nullptr;
    const double x = std::strtod(t.c_str(), &end);
    if (end == t.c_str() || *end != '\0' || !std::isfinite(x))
      throw FileError(path, where + ": Matrix: '" + t + "' is not a finite number");
    v.push_back(x);
  }
  if (v.size() != 16) throw FileError(path, where + ": Matrix: expected 16 numbers (4x4 row-major), got " + std::to_string(v.size()));
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) m(i / 4, i % 4) = v[std::size_t(i)];
  if (!m.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1), 1e-9)) throw FileError(path, where + ": Matrix: last row must be 0 0 0 1");
  if (std::abs(m.topLeftCorner<3, 3>().determinant()) < 1e-15) throw FileError(path, where + ": Matrix is singular");
  return m;
}

}  // namespace

PlusConfig read_plus_config(const std::string& path) {
  if (!std::filesystem::is_regular_file(path)) throw FileError(path, "no such PLUS configuration file");
  tinyxml2::XMLDocument doc;
  if (doc.LoadFile(path.c_str()) != tinyxml2::XML_SUCCESS)
    throw FileError(path, std::string("not valid XML: ") + (doc.ErrorStr() ? doc.ErrorStr() : "parse error"));
  const tinyxml2::XMLElement* root = doc.RootElement();
  if (!root || std::string(root->Name()) != "PlusConfiguration")
    throw FileError(path, "root element must be <PlusConfiguration> (a PLUS device-set file)");
  PlusConfig c;
  c.path = path;
  if (const auto* defs = root->FirstChildElement("CoordinateDefinitions")) {
    int k = 0;
    for (const auto* t = defs->FirstChildElement("Transform"); t; t = t->NextSiblingElement("Transform"), ++k) {
      const std::string where = "CoordinateDefinitions/Transform[" + std::to_string(k) + "]";
      const char* from = t->Attribute("From");
      const char* to = t->Attribute("To");
      const char* matrix = t->Attribute("Matrix");
      if (!from || !*from || !to || !*to) throw FileError(path, where + ": needs the attributes From and To");
      if (!matrix) throw FileError(path, where + " (" + from + "To" + to + "): missing attribute Matrix");
      PlusTransform pt{from, to, parse_matrix(matrix, path, where + " (" + from + "To" + to + ")"), std::nullopt};
      double e = 0;
      if (t->QueryDoubleAttribute("Error", &e) == tinyxml2::XML_SUCCESS) pt.error = e;
      c.transforms.push_back(std::move(pt));
    }
  }
  if (const auto* vr = root->FirstChildElement("VolumeReconstruction"))
    for (const auto* a = vr->FirstAttribute(); a; a = a->Next()) c.volume_reconstruction[a->Name()] = a->Value();
  return c;
}

std::optional<Eigen::Matrix4d> PlusConfig::find(const std::string& from, const std::string& to) const {
  // Depth-first over the undirected graph of defined transforms; `m` maps `from` to the node.
  std::set<std::string> seen{from};
  std::vector<std::pair<std::string, Eigen::Matrix4d>> stack{{from, Eigen::Matrix4d::Identity()}};
  while (!stack.empty()) {
    auto [node, m] = stack.back();
    stack.pop_back();
    if (node == to) return m;
    for (const auto& t : transforms) {
      if (t.from == node && !seen.count(t.to)) seen.insert(t.to), stack.emplace_back(t.to, t.matrix * m);
      if (t.to == node && !seen.count(t.from)) seen.insert(t.from), stack.emplace_back(t.from, t.matrix.inverse() * m);
    }
  }
  return std::nullopt;
}

Eigen::Matrix4d image_to_probe(const PlusConfig& config) {
  for (const char* probe : {"Probe", "Transducer", "TransducerOrigin"})
    if (auto m = config.find("Image", probe)) return *m;
  std::string defined;
  for (const auto& t : config.transforms) defined += (defined.empty() ? "" : ", ") + t.from + "To" + t.to;
  throw FileError(config.path, "CoordinateDefinitions: no ImageToProbe calibration (Image to Probe, Transducer or "
                               "TransducerOrigin); defined: " + (defined.empty() ? std::string("none") : defined));
}

geometry::TransducerFromUsImage scaled_rigid(const Eigen::Matrix4d& m, double* shear_deg) {
  const Eigen::Matrix3d a = m.topLeftCorner<3, 3>();
  const double su = a.col(0).norm(), sv = a.col(1).norm();
  if (!m.allFinite() || su < 1e-12 || sv < 1e-12) throw InvalidArgument("image_to_probe", "degenerate image axes");
  const Eigen::Vector3d cu = a.col(0) / su, cv = a.col(1) / sv;
  if (cu.cross(cv).norm() < 1e-6) throw InvalidArgument("image_to_probe", "image axes are parallel");
  if (shear_deg) *shear_deg = std::abs(90.0 - std::acos(std::clamp(cu.dot(cv), -1.0, 1.0)) * 180.0 / M_PI);
  const Eigen::Vector3d b = (cu + cv).normalized(), d = (cu - cv).normalized();
  Eigen::Isometry3d plane = Eigen::Isometry3d::Identity();
  plane.linear().col(0) = (b + d).normalized();
  plane.linear().col(1) = (b - d).normalized();
  plane.linear().col(2) = plane.linear().col(0).cross(plane.linear().col(1));
  plane.translation() = m.block<3, 1>(0, 3);
  return geometry::TransducerFromUsImage(plane, su, sv);
}

}  // namespace mcscan::ultrasound
