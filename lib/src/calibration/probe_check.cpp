// Probe calibration check (see probe_check.h).
#include "mcscan/calibration/probe_check.h"


#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>
#include <fstream>
#include <regex>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"
#include "mcscan/geometry/transforms.h"

namespace mcscan::calibration {

Eigen::Matrix4d read_plus_transform(const std::string& path, const std::string& from, const std::string& to) {
  const std::string xml = read_file(path, "the PlusDeviceSet file");
  // <Transform From="Image" To="Probe" Matrix="..." .../>; attributes in any order.
  const std::regex element("<Transform\\b([^>]*)>");
  auto attribute = [](const std::string& attrs, const std::string& name) -> std::string {
    const std::regex a("\\b" + name + "\\s*=\\s*\"([^\"]*)\"");
    std::smatch m;
    return std::regex_search(attrs, m, a) ? m[1].str() : std::string();
  };
  std::string present;
  for (auto it = std::sregex_iterator(xml.begin(), xml.end(), element); it != std::sregex_iterator(); ++it) {
    const std::string attrs = (*it)[1].str();
    present += (present.empty() ? "" : ", ") + attribute(attrs, "From") + "To" + attribute(attrs, "To");
    if (attribute(attrs, "From") != from || attribute(attrs, "To") != to) continue;
    const std::string what = "Transform " + from + "To" + to + " Matrix";
    try {
      const Eigen::Matrix4d m = geometry::parse_matrix_row_major(attribute(attrs, "Matrix"), what);
      if (!m.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1))) throw InvalidArgument(what, "last row is not 0 0 0 1");
      return m;
    } catch (const InvalidArgument& e) {
      throw FileError(path, e.what());
    }
  }
  if (present.empty()) throw FileError(path, "no <Transform> element: not a PlusDeviceSet XML with CoordinateDefinitions");
  throw InvalidArgument("from/to", path + ": no <Transform From=\"" + from + "\" To=\"" + to + "\"> in CoordinateDefinitions (it has " +
                                       present + ")");
}

ImageToProbeCheck check_image_to_probe(const Eigen::Matrix4d& m, int width_px, int height_px) {
  if (!m.allFinite()) throw InvalidArgument("probe_from_image", "is not finite");
  if (width_px < 1 || height_px < 1) throw InvalidArgument("width_px", "image size must be positive");
  ImageToProbeCheck c;
  const Eigen::Matrix3d a = m.topLeftCorner<3, 3>();
  Eigen::Matrix3d unit;
  for (int k = 0; k < 3; ++k) {
    c.spacing_mm[k] = a.col(k).norm();
    if (!(c.spacing_mm[k] > 0)) throw InvalidArgument("probe_from_image", "column " + std::to_string(k) + " is zero");
    unit.col(k) = a.col(k) / c.spacing_mm[k];
  }
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      c.skew_deg = std::max(c.skew_deg, std::abs(90.0 - std::acos(std::clamp(unit.col(i).dot(unit.col(j)), -1.0, 1.0)) * 180.0 / M_PI));
  c.mirrored = unit.determinant() < 0;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(unit, Eigen::ComputeFullU | Eigen::ComputeFullV);
  c.rotation = svd.matrixU() * svd.matrixV().transpose();  // nearest orthogonal matrix (det -1 if mirrored)
  c.origin_mm = m.topRightCorner<3, 1>();
  c.width_mm = a.col(0) * (width_px - 1);
  c.height_mm = a.col(1) * (height_px - 1);
  return c;
}

}  // namespace mcscan::calibration
