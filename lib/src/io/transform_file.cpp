// ITK transform files (see the header for the LPS/RAS and "from parent" conventions).
#include "mcscan/io/transform_file.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::io {
namespace {

constexpr const char* kMagic = "#Insight Transform File";

struct Block {
  std::string type;  // e.g. AffineTransform_double_3_3
  std::vector<double> parameters, fixed;
  int line = 0;
};

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r") - a + 1);
}

std::vector<double> numbers(const std::string& text, const std::string& path, int line, const std::string& key) {
  std::vector<double> v;
  std::istringstream in(text);
  for (std::string t; in >> t;) {
    char* end = nullptr;
    const double x = std::strtod(t.c_str(), &end);
    if (end == t.c_str() || *end != '\0' || !std::isfinite(x))
      throw FileError(path, "line " + std::to_string(line) + ": " + key + ": '" + t + "' is not a finite number");
    v.push_back(x);
  }
  return v;
}

std::vector<Block> parse(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw FileError(path, "cannot open the transform file");
  std::vector<Block> blocks;
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    line = trim(line);
    if (n == 1 && line.rfind(kMagic, 0) != 0)
      throw FileError(path, "not an ITK transform file (first line is not '#Insight Transform File V1.0')");
    if (line.empty() || line[0] == '#') continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos) throw FileError(path, "line " + std::to_string(n) + ": expected 'Key: value', got '" + line + "'");
    const std::string key = trim(line.substr(0, colon)), value = trim(line.substr(colon + 1));
    if (key == "Transform") {
      blocks.push_back({value, {}, {}, n});
    } else if (key == "Parameters" || key == "FixedParameters") {
      if (blocks.empty()) throw FileError(path, "line " + std::to_string(n) + ": " + key + " before any 'Transform:'");
      (key == "Parameters" ? blocks.back().parameters : blocks.back().fixed) = numbers(value, path, n, key);
    } else {
      throw FileError(path, "line " + std::to_string(n) + ": unknown key '" + key + "'");
    }
  }
  if (n == 0) throw FileError(path, "empty transform file");
  if (blocks.empty()) throw FileError(path, "no 'Transform:' entry");
  return blocks;
}

bool starts(const std::string& s, const std::string& prefix) { return s.rfind(prefix, 0) == 0; }

// x' = A (x - c) + t + c
Eigen::Matrix4d affine(const Eigen::Matrix3d& a, const Eigen::Vector3d& t, const Eigen::Vector3d& c) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = a;
  m.topRightCorner<3, 1>() = t + c - a * c;
  return m;
}

Eigen::Matrix4d matrix_of(const Block& b, const std::string& path) {
  const std::string where = "line " + std::to_string(b.line) + ": " + b.type;
  auto need = [&](std::size_t np, std::size_t nf_min) {
    if (b.parameters.size() != np)
      throw FileError(path, where + ": expected " + std::to_string(np) + " Parameters, got " + std::to_string(b.parameters.size()));
    if (b.fixed.size() < nf_min)
      throw FileError(path, where + ": expected " + std::to_string(nf_min) + " FixedParameters (the centre), got " +
                                std::to_string(b.fixed.size()));
  };
  auto centre = [&] { return b.fixed.size() >= 3 ? Eigen::Vector3d(b.fixed[0], b.fixed[1], b.fixed[2]) : Eigen::Vector3d::Zero(); };
  const auto& p = b.parameters;
  const std::string t = b.type;
  if (!(t.size() > 4 && t.compare(t.size() - 4, 4, "_3_3") == 0) && !starts(t, "TranslationTransform") &&
      !starts(t, "IdentityTransform"))
    throw FileError(path, where + ": only 3D transforms (..._3_3) are supported");
  if (starts(t, "AffineTransform_") || starts(t, "MatrixOffsetTransformBase_") || starts(t, "Rigid3DTransform_")) {
    need(12, 0);
    Eigen::Matrix3d a;
    for (int i = 0; i < 9; ++i) a(i / 3, i % 3) = p[std::size_t(i)];
    return affine(a, {p[9], p[10], p[11]}, centre());
  }
  if (starts(t, "Euler3DTransform_")) {
    need(6, 0);
    const Eigen::Matrix3d rx = Eigen::AngleAxisd(p[0], Eigen::Vector3d::UnitX()).toRotationMatrix();
    const Eigen::Matrix3d ry = Eigen::AngleAxisd(p[1], Eigen::Vector3d::UnitY()).toRotationMatrix();
    const Eigen::Matrix3d rz = Eigen::AngleAxisd(p[2], Eigen::Vector3d::UnitZ()).toRotationMatrix();
    const bool zyx = b.fixed.size() >= 4 && b.fixed[3] != 0;  // ComputeZYX flag
    return affine(zyx ? Eigen::Matrix3d(rz * ry * rx) : Eigen::Matrix3d(rz * rx * ry), {p[3], p[4], p[5]}, centre());
  }
  if (starts(t, "VersorRigid3DTransform_")) {
    need(6, 0);
    const double s2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
    if (s2 > 1.0 + 1e-9) throw FileError(path, where + ": versor part has norm > 1");
    const Eigen::Quaterniond q(std::sqrt(std::max(0.0, 1.0 - s2)), p[0], p[1], p[2]);
    return affine(q.normalized().toRotationMatrix(), {p[3], p[4], p[5]}, centre());
  }
  if (starts(t, "TranslationTransform_")) {
    need(3, 0);
    return affine(Eigen::Matrix3d::Identity(), {p[0], p[1], p[2]}, Eigen::Vector3d::Zero());
  }
  if (starts(t, "IdentityTransform_")) return Eigen::Matrix4d::Identity();
  throw FileError(path, where + ": unsupported transform type (linear 3D transforms only: Affine, MatrixOffsetTransformBase, "
                                "Rigid3D, Euler3D, VersorRigid3D, Translation, Identity, Composite of these)");
}

const Eigen::Matrix4d& lps_ras() {
  static const Eigen::Matrix4d c = Eigen::Vector4d(-1, -1, 1, 1).asDiagonal();
  return c;
}

std::string fmt(double v) {
  std::ostringstream s;
  s.precision(17);
  s << (v == 0.0 ? 0.0 : v);
  return s.str();
}

}  // namespace

bool is_itk_transform_file(const std::string& path) {
  std::ifstream in(path);
  std::string first;
  return in && std::getline(in, first) && trim(first).rfind(kMagic, 0) == 0;
}

Eigen::Matrix4d read_itk_transform(const std::string& path) {
  const std::vector<Block> blocks = parse(path);
  if (starts(blocks[0].type, "CompositeTransform_")) {
    // ITK applies a composite's transforms in reverse order of the list: x' = T1(T2(...Tn(x))).
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    for (std::size_t i = 1; i < blocks.size(); ++i) m = m * matrix_of(blocks[i], path);
    return m;
  }
  if (blocks.size() != 1)
    throw FileError(path, "holds " + std::to_string(blocks.size()) + " transforms; expected one (or a CompositeTransform)");
  return matrix_of(blocks[0], path);
}

Eigen::Matrix4d read_slicer_to_parent(const std::string& path) {
  const Eigen::Matrix4d m = read_itk_transform(path);
  if (std::abs(m.topLeftCorner<3, 3>().determinant()) < 1e-12) throw FileError(path, "singular transform");
  return lps_ras() * m.inverse() * lps_ras();
}

Eigen::Isometry3d read_registration_tfm(const std::string& path, const std::string& what) {
  const Eigen::Matrix4d m = read_slicer_to_parent(path);
  try {
    return geometry::isometry_from_matrix(m, what);
  } catch (const InvalidArgument& e) {
    throw FileError(path, std::string(e.what()) + " (a rigid registration is needed; the file holds scaling or shear)");
  }
}

void write_registration_tfm(const std::string& path, const Eigen::Matrix4d& parent_from_child) {
  if (!parent_from_child.allFinite()) throw InvalidArgument("transform", "non-finite matrix");
  if (std::abs(parent_from_child.topLeftCorner<3, 3>().determinant()) < 1e-12)
    throw InvalidArgument("transform", "singular matrix");
  if (!parent_from_child.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1)))
    throw InvalidArgument("transform", "last row must be 0 0 0 1");
  const Eigen::Matrix4d m = lps_ras() * parent_from_child.inverse() * lps_ras();
  std::string s = "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\nParameters:";
  for (int i = 0; i < 9; ++i) s.append(" ").append(fmt(m(i / 3, i % 3)));
  for (int i = 0; i < 3; ++i) s.append(" ").append(fmt(m(i, 3)));
  s += "\nFixedParameters: 0 0 0\n";
  write_text_atomic(path, s);
}

}  // namespace mcscan::io
