#include "mcscan/ultrasound/probe.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/yaml_fields.h"
#include "mcscan/geometry/transforms.h"

namespace mcscan::ultrasound {

Eigen::Isometry3d LinearProbe::default_marker_from_transducer() {
  Eigen::Isometry3d marker_from_transducer = Eigen::Isometry3d::Identity();
  // Rotation by pi about x: x_M = x_D, y_M = -y_D, z_M = -z_D (the plate faces away from tissue).
  marker_from_transducer.linear() = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();
  // The plate on the back of a drop-in probe, 12 mm above the face, the dot grid centred on the
  // probe axis: the transducer origin seen from the first dot is at the centre of the 5x3
  // asymmetric grid (6.25 mm along +x_M, 5 mm along -y_M) and 12 mm below the plate.
  marker_from_transducer.translation() = Eigen::Vector3d(6.25, -5.0, -12.0);
  return marker_from_transducer;
}

void LinearProbe::validate() const {
  auto pos = [](double v) { return std::isfinite(v) && v > 0; };
  if (!pos(footprint_width_mm)) throw InvalidArgument("footprint_width_mm", "must be > 0");
  if (!pos(depth_mm)) throw InvalidArgument("depth_mm", "must be > 0");
  if (width_px < 2 || width_px > 8192) throw InvalidArgument("width_px", "must be in [2, 8192]");
  if (height_px < 2 || height_px > 8192) throw InvalidArgument("height_px", "must be in [2, 8192]");
  if (!pos(center_frequency_mhz)) throw InvalidArgument("center_frequency_mhz", "must be > 0");
  if (!pos(axial_resolution_mm)) throw InvalidArgument("axial_resolution_mm", "must be > 0");
  if (!pos(lateral_resolution_mm)) throw InvalidArgument("lateral_resolution_mm", "must be > 0");
  if (!pos(elevation_thickness_mm)) throw InvalidArgument("elevation_thickness_mm", "must be > 0");
  if (!(std::isfinite(attenuation_db_per_cm_mhz) && attenuation_db_per_cm_mhz >= 0))
    throw InvalidArgument("attenuation_db_per_cm_mhz", "must be >= 0");
  if (!(dynamic_range_db >= 10 && dynamic_range_db <= 120)) throw InvalidArgument("dynamic_range_db", "must be in [10, 120]");
  (void)geometry::isometry_from_matrix(marker_from_transducer.matrix(), "marker_from_transducer");
}

Eigen::Isometry3d LinearProbe::transducer_from_us_plane() const {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear().col(0) = Eigen::Vector3d::UnitX();   // u along the array
  t.linear().col(1) = Eigen::Vector3d::UnitZ();   // v along the beam (depth)
  t.linear().col(2) = -Eigen::Vector3d::UnitY();  // u x v
  // Pixel centres: column 0 at -footprint/2 + half a pixel, row 0 half a pixel below the face.
  t.translation() = Eigen::Vector3d(-footprint_width_mm / 2 + spacing_u_mm() / 2, 0, spacing_v_mm() / 2);
  return t;
}

geometry::TransducerFromUsImage LinearProbe::transducer_from_us_image() const {
  validate();
  return geometry::TransducerFromUsImage(transducer_from_us_plane(), spacing_u_mm(), spacing_v_mm());
}

LinearProbe read_probe(const std::string& path) try {
  {  // a PLUS device set given where an mcscan probe is expected: say which commands read it
    std::ifstream in(path);
    char c = 0;
    while (in.get(c) && std::isspace(static_cast<unsigned char>(c))) {
    }
    if (in && c == '<')
      throw FileError(path, "is XML (a PLUS device set?), not an mcscan probe YAML (probes/*.yaml, docs/formats.md): this "
                            "command needs the probe's footprint, depth and marker offset; a PLUS device set's ImageToProbe is "
                            "read by 'mesh --probe', 'reconstruct-volume --config/--probe' and 'calibrate probe-check'");
  }
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw FileError(path, "cannot open");
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("not valid YAML: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(path, "expected a map of probe parameters");
  LinearProbe p;
  const io::YamlFields fields(path);
  fields.check_keys(root, {"name", "footprint_width_mm", "depth_mm", "width_px", "height_px", "center_frequency_mhz",
                           "axial_resolution_mm", "lateral_resolution_mm", "elevation_thickness_mm",
                           "attenuation_db_per_cm_mhz", "dynamic_range_db", "marker_from_transducer", "pixel_spacing_mm", "type"});
  auto num = [&](const char* key, double& v) { fields.get(root, key, v); };
  auto integer = [&](const char* key, int& v) { fields.get(root, key, v); };
  std::string type = "linear";
  fields.get(root, "type", type);
  if (type != "linear") throw FileError(path, "type: only 'linear' probes are modelled, got '" + type + "'");
  fields.get(root, "name", p.name);
  num("footprint_width_mm", p.footprint_width_mm);
  num("depth_mm", p.depth_mm);
  integer("width_px", p.width_px);
  integer("height_px", p.height_px);
  num("center_frequency_mhz", p.center_frequency_mhz);
  num("axial_resolution_mm", p.axial_resolution_mm);
  num("lateral_resolution_mm", p.lateral_resolution_mm);
  num("elevation_thickness_mm", p.elevation_thickness_mm);
  num("attenuation_db_per_cm_mhz", p.attenuation_db_per_cm_mhz);
  num("dynamic_range_db", p.dynamic_range_db);
  if (const auto m = root["marker_from_transducer"]) {
    if (!m.IsSequence() || m.size() != 16) throw FileError(path, "marker_from_transducer: expected 16 numbers (row-major 4x4)");
    Eigen::Matrix4d mat;
    try {
      for (int i = 0; i < 16; ++i) mat(i / 4, i % 4) = m[i].as<double>();
      p.marker_from_transducer = geometry::isometry_from_matrix(mat, "marker_from_transducer");
    } catch (const YAML::Exception&) {
      throw FileError(path, "marker_from_transducer: expected 16 numbers");
    } catch (const InvalidArgument& e) {
      throw FileError(path, e.what());
    }
  }
  try {
    p.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  }
  if (const auto s = root["pixel_spacing_mm"]) {
    if (!s.IsSequence() || s.size() != 2) throw FileError(path, "pixel_spacing_mm: expected [u, v]");
    const double su = s[0].as<double>(), sv = s[1].as<double>();
    if (std::abs(su - p.spacing_u_mm()) > 0.01 * p.spacing_u_mm() || std::abs(sv - p.spacing_v_mm()) > 0.01 * p.spacing_v_mm())
      throw FileError(path, "pixel_spacing_mm: [" + std::to_string(su) + ", " + std::to_string(sv) +
                                "] disagrees with footprint_width_mm/width_px and depth_mm/height_px (" +
                                std::to_string(p.spacing_u_mm()) + ", " + std::to_string(p.spacing_v_mm()) + ")");
  }
  return p;
} catch (const YAML::Exception& e) {  // a conversion deep inside (e.g. a list where a number goes)
  throw FileError(path, std::string("YAML: ") + e.what());
}

void write_probe(const std::string& path, const LinearProbe& p) {
  p.validate();
  YAML::Emitter e;
  e << YAML::BeginMap;
  e << YAML::Key << "type" << YAML::Value << "linear";
  e << YAML::Key << "name" << YAML::Value << p.name;
  e << YAML::Key << "footprint_width_mm" << YAML::Value << p.footprint_width_mm;
  e << YAML::Key << "depth_mm" << YAML::Value << p.depth_mm;
  e << YAML::Key << "width_px" << YAML::Value << p.width_px;
  e << YAML::Key << "height_px" << YAML::Value << p.height_px;
  e << YAML::Key << "pixel_spacing_mm" << YAML::Value << YAML::Flow << YAML::BeginSeq << p.spacing_u_mm()
    << p.spacing_v_mm() << YAML::EndSeq;
  e << YAML::Key << "center_frequency_mhz" << YAML::Value << p.center_frequency_mhz;
  e << YAML::Key << "axial_resolution_mm" << YAML::Value << p.axial_resolution_mm;
  e << YAML::Key << "lateral_resolution_mm" << YAML::Value << p.lateral_resolution_mm;
  e << YAML::Key << "elevation_thickness_mm" << YAML::Value << p.elevation_thickness_mm;
  e << YAML::Key << "attenuation_db_per_cm_mhz" << YAML::Value << p.attenuation_db_per_cm_mhz;
  e << YAML::Key << "dynamic_range_db" << YAML::Value << p.dynamic_range_db;
  e << YAML::Key << "marker_from_transducer" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (int i = 0; i < 16; ++i) e << p.marker_from_transducer.matrix()(i / 4, i % 4);
  e << YAML::EndSeq << YAML::EndMap;
  io::write_text_atomic(path, std::string(e.c_str()) + "\n");
}

}  // namespace mcscan::ultrasound
