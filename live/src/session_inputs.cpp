// The session's input files (session_inputs.h): read, check, and the YAML that names them.
#include "mcscan/live/session_inputs.h"

#include <yaml-cpp/yaml.h>

#include <filesystem>

#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/reconstruction/compare.h"

namespace fs = std::filesystem;

namespace mcscan::live {

void TargetSpec::validate() const {
  const int given = static_cast<int>(roi.has_value()) + static_cast<int>(point_px.has_value()) + static_cast<int>(point_cam.has_value());
  if (given != 1) throw InvalidArgument("target", "give exactly one of roi, point_px, point_cam (got " + std::to_string(given) + ")");
  if (roi && (roi->width <= 0 || roi->height <= 0)) throw InvalidArgument("target.roi", "width and height must be > 0");
  if (point_px && !point_px->allFinite()) throw InvalidArgument("target.point_px", "must be finite");
  if (point_cam && !(point_cam->allFinite() && point_cam->z() > 0)) throw InvalidArgument("target.point_cam", "must be finite, in front of the camera (z > 0)");
  if (!(std::isfinite(size_mm) && size_mm >= 2 && size_mm <= 100)) throw InvalidArgument("target.size_mm", "must be in [2, 100] mm");
}

namespace {

std::string resolve(const SessionInputFiles& f, const std::string& p) {
  if (p.empty() || fs::path(p).is_absolute() || f.base_dir.empty()) return p;
  return (fs::path(f.base_dir) / p).string();
}

}  // namespace

SessionInputs read_session_inputs(const SessionInputFiles& files) {
  SessionInputs in;
  if (files.calibration.empty()) throw InvalidArgument("calibration", "a stereo calibration file is required");
  if (files.hand_eye.empty()) throw InvalidArgument("hand_eye", "a hand-eye calibration file is required (mcscan calibrate hand-eye)");
  files.target.validate();
  in.calibration = io::read_stereo_calibration(resolve(files, files.calibration));
  const io::HandEyeCalibration he = io::read_hand_eye(resolve(files, files.hand_eye));
  in.base_from_cam = he.base_from_cam;
  in.probe = ultrasound::read_probe(files.probe.empty() ? data_path("probes/linear_intraop.yaml") : resolve(files, files.probe));
  in.marker = tracking::read_marker_pattern(files.marker.empty() ? data_path("markers/probe_dots.yaml") : resolve(files, files.marker));
  if (!he.ee_from_marker)
    throw FileError(resolve(files, files.hand_eye), "ee_from_marker is required (the marker's pose on the end-effector, from the hand-eye calibration)");
  in.ee_from_marker = *he.ee_from_marker;
  in.target = files.target;
  if (!files.ct_mesh.empty()) {
    const Eigen::Isometry3d cam_from_ct =
        files.cam_from_ct.empty() ? Eigen::Isometry3d::Identity() : reconstruction::read_transform_file(resolve(files, files.cam_from_ct));
    in.ct_in_cam = reconstruction::transformed(reconstruction::read_mesh(resolve(files, files.ct_mesh)), cam_from_ct);
  } else if (!files.cam_from_ct.empty()) {
    throw InvalidArgument("ct.cam_from_ct", "given without ct.mesh");
  }
  in.tumour_seed_cam = files.tumour_seed_cam;
  if (files.tumour_echo != "auto" && files.tumour_echo != "bright" && files.tumour_echo != "dark")
    throw InvalidArgument("tumour_echo", "must be bright, dark or auto (got '" + files.tumour_echo + "')");
  in.tumour_echo = files.tumour_echo;
  return in;
}

void write_session_inputs_yaml(const std::string& path, const SessionInputFiles& f) {
  const fs::path dir = fs::absolute(fs::path(path)).parent_path();
  auto rel = [&](const std::string& p) {
    if (p.empty()) return p;
    const fs::path r = fs::path(resolve(f, p)).lexically_relative(dir);
    return (!r.empty() && *r.begin() != "..") ? r.string() : fs::absolute(resolve(f, p)).string();
  };
  YAML::Emitter e;
  e << YAML::BeginMap;
  e << YAML::Key << "calibration" << YAML::Value << rel(f.calibration);
  e << YAML::Key << "hand_eye" << YAML::Value << rel(f.hand_eye);
  if (!f.probe.empty()) e << YAML::Key << "probe" << YAML::Value << rel(f.probe);
  if (!f.marker.empty()) e << YAML::Key << "marker" << YAML::Value << rel(f.marker);
  e << YAML::Key << "target" << YAML::Value << YAML::Flow << YAML::BeginMap;
  if (f.target.roi) e << YAML::Key << "roi" << YAML::Value << YAML::Flow << std::vector<int>{f.target.roi->x, f.target.roi->y, f.target.roi->width, f.target.roi->height};
  if (f.target.point_px) e << YAML::Key << "point_px" << YAML::Value << YAML::Flow << std::vector<double>{f.target.point_px->x(), f.target.point_px->y()};
  if (f.target.point_cam)
    e << YAML::Key << "point_cam" << YAML::Value << YAML::Flow << std::vector<double>{f.target.point_cam->x(), f.target.point_cam->y(), f.target.point_cam->z()};
  if (!f.target.roi) e << YAML::Key << "size_mm" << YAML::Value << f.target.size_mm;
  e << YAML::EndMap;
  if (!f.ct_mesh.empty()) {
    e << YAML::Key << "ct" << YAML::Value << YAML::BeginMap << YAML::Key << "mesh" << YAML::Value << rel(f.ct_mesh);
    if (!f.cam_from_ct.empty()) e << YAML::Key << "cam_from_ct" << YAML::Value << rel(f.cam_from_ct);
    e << YAML::EndMap;
  }
  if (f.tumour_seed_cam)
    e << YAML::Key << "tumour_seed_cam" << YAML::Value << YAML::Flow
      << std::vector<double>{f.tumour_seed_cam->x(), f.tumour_seed_cam->y(), f.tumour_seed_cam->z()};
  if (f.tumour_echo != "auto") e << YAML::Key << "tumour_echo" << YAML::Value << f.tumour_echo;
  e << YAML::EndMap;
  io::write_text_atomic(path, std::string("# mcscan session inputs (docs/live.md): the files a real set-up provides; paths relative to this file\n") + e.c_str() + "\n");
}

}  // namespace mcscan::live
