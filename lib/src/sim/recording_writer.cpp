// simulate_recording and the ground-truth files (sim/recording.h).
#include <yaml-cpp/yaml.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/version.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/yaml_fields.h"
#include "mcscan/sim/recording.h"

namespace fs = std::filesystem;

namespace mcscan::sim {

void SimulatedRecordingOptions::validate() const {
  scene.validate();
  endoscope.validate();
  render.validate();
  if (!std::isfinite(seconds) || seconds <= 0 || seconds > 3600)
    throw InvalidArgument("seconds", "must be in (0, 3600]");
  if (std::llround(seconds * scene.fps) < 1) throw InvalidArgument("seconds", "gives no frame at this fps");
  if (out_dir.empty()) throw InvalidArgument("out", "output folder must be given");
}

namespace {

// Short fixed-point text for the CSV (1e-9 mm resolution is far below anything measured).
std::string fixed(double v, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", digits, v);
  if (std::string(buf) == "-0." + std::string(static_cast<std::size_t>(digits), '0')) return buf + 1;
  return buf;
}

void emit_vector(YAML::Emitter& out, const Eigen::Vector3d& v) {
  out << YAML::Flow << YAML::BeginSeq << v.x() << v.y() << v.z() << YAML::EndSeq;
}

void emit_matrix(YAML::Emitter& out, const Eigen::MatrixXd& m) {
  out << YAML::BeginSeq;
  for (int r = 0; r < m.rows(); ++r) {
    out << YAML::Flow << YAML::BeginSeq;
    for (int c = 0; c < m.cols(); ++c) out << m(r, c);
    out << YAML::EndSeq;
  }
  out << YAML::EndSeq;
}

YAML::Node scene_node(const SceneOptions& o) {
  YAML::Node n;
  n["name"] = o.scene_name();
  n["kind"] = to_string(o.kind);
  n["variant"] = o.variant;
  n["profile"] = o.profile;
  n["axis"] = to_string(o.axis);
  n["seed"] = o.seed;
  n["fps"] = o.fps;
  n["image_noise_sigma"] = o.image_noise_sigma;
  n["period_jitter"] = o.period_jitter;
  n["amplitude_jitter"] = o.amplitude_jitter;
  n["deformation_mm"] = o.deformation_mm;
  if (!o.motion_trace.empty()) n["motion_trace"] = o.motion_trace;
  if (!o.motion_trace_mm.empty()) n["motion_trace_samples"] = o.motion_trace_mm.size();
  if (o.trace_driven()) {
    n["motion_trace_start_s"] = o.motion_trace_start_s;
    n["motion_trace_amplitude_mm"] = o.motion_trace_amplitude_mm;
  }
  n["specular"] = o.specular;
  n["motion_blur"] = o.motion_blur;
  n["motion_blur_samples"] = o.motion_blur_samples;
  n["jpeg_quality"] = o.jpeg_quality;
  n["illumination_drift"] = o.illumination_drift;
  n["illumination_period_s"] = o.illumination_period_s;
  return n;
}

}  // namespace

void write_ground_truth(const std::string& dir, const Scene& scene, std::size_t frames) {
  const motion::BreathingModel& m = scene.truth();
  const SceneOptions& o = scene.options();
  YAML::Emitter out;
  out.SetDoublePrecision(12);
  out << YAML::BeginMap;
  out << YAML::Comment("Eq. (1): z(t) = z0 - b cos^(2n)(pi t / tau - phi), t in frames, along direction_cam");
  out << YAML::Key << "tau_frames" << YAML::Value << m.tau_frames;
  out << YAML::Key << "tau_s" << YAML::Value << m.tau_s();
  out << YAML::Key << "b_mm" << YAML::Value << m.b_mm;
  out << YAML::Key << "z0_mm" << YAML::Value << m.z0_mm;
  out << YAML::Key << "phi_rad" << YAML::Value << m.phi_rad;
  out << YAML::Key << "n" << YAML::Value << m.n;
  out << YAML::Key << "fps" << YAML::Value << m.fps;
  out << YAML::Key << "frame_count" << YAML::Value << frames;
  out << YAML::Key << "profile" << YAML::Value << o.profile;
  out << YAML::Key << "axis" << YAML::Value << to_string(o.axis);
  out << YAML::Key << "direction_cam" << YAML::Value;
  emit_vector(out, scene.direction_in_cam());
  out << YAML::Key << "exhale_frames" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (double t : scene.exhale_frames(0.0, frames > 0 ? static_cast<double>(frames - 1) : 0.0)) out << t;
  out << YAML::EndSeq;
  out << YAML::Key << "scene" << YAML::Value << scene_node(o);
  out << YAML::Key << "cam_from_device" << YAML::Value;
  emit_matrix(out, scene.cam_from_device());
  out << YAML::Key << "cam_from_surface_ref" << YAML::Value;
  emit_matrix(out, scene.cam_from_surface_ref().matrix());
  out << YAML::Key << "tumours" << YAML::Value << YAML::BeginSeq;
  for (const Tumour& t : scene.tumours()) {
    out << YAML::BeginMap;
    out << YAML::Key << "surface_from_tumour" << YAML::Value;
    emit_matrix(out, t.surface_from_tumour.matrix());
    out << YAML::Key << "radii_mm" << YAML::Value;
    emit_vector(out, t.radii_mm);
    out << YAML::Key << "echogenicity" << YAML::Value << t.echogenicity;
    out << YAML::EndMap;
  }
  out << YAML::EndSeq;
  out << YAML::Key << "displacement_csv" << YAML::Value << "ground_truth.csv";
  out << YAML::EndMap;
  const fs::path yaml_path = fs::path(dir) / "ground_truth.yaml";
  const fs::path csv_path = fs::path(dir) / "ground_truth.csv";
  io::AtomicOutput csv_file(csv_path.string());  // both files written whole or not at all
  std::ostream& csv = csv_file.out();
  csv << "frame,t_s,dx_mm,dy_mm,dz_mm\n";
  for (std::size_t i = 0; i < frames; ++i) {
    const Eigen::Vector3d d = scene.displacement_in_cam(static_cast<double>(i));
    csv << i << "," << fixed(static_cast<double>(i) / o.fps, 6) << "," << fixed(d.x(), 9) << "," << fixed(d.y(), 9)
        << "," << fixed(d.z(), 9) << "\n";
  }
  csv_file.commit();
  io::write_text_atomic(yaml_path.string(), std::string(out.c_str()) + "\n");
}

namespace {

template <typename T>
T required(const YAML::Node& root, const std::string& key, const std::string& path) {
  return io::YamlFields(path).required<T>(root, key);
}

Eigen::Vector3d read_vec3(const YAML::Node& n, const std::string& key, const std::string& path) {
  const auto v = required<std::vector<double>>(n, key, path);
  if (v.size() != 3) throw FileError(path, "key '" + key + "' must have 3 numbers");
  return {v[0], v[1], v[2]};
}

Eigen::MatrixXd read_matrix(const YAML::Node& n, const std::string& key, int rows, int cols, const std::string& path) {
  const auto v = required<std::vector<std::vector<double>>>(n, key, path);
  if (static_cast<int>(v.size()) != rows) throw FileError(path, "key '" + key + "' must have " + std::to_string(rows) + " rows");
  Eigen::MatrixXd m(rows, cols);
  for (int r = 0; r < rows; ++r) {
    if (static_cast<int>(v[r].size()) != cols)
      throw FileError(path, "key '" + key + "' must have " + std::to_string(cols) + " columns");
    for (int c = 0; c < cols; ++c) m(r, c) = v[r][c];
  }
  return m;
}

}  // namespace

GroundTruth read_ground_truth(const std::string& yaml_path) {
  if (!fs::exists(yaml_path)) throw FileError(yaml_path, "ground truth file not found");
  YAML::Node root;
  try {
    root = YAML::LoadFile(yaml_path);
  } catch (const YAML::Exception& e) {
    throw FileError(yaml_path, std::string("cannot parse YAML: ") + e.what());
  }
  GroundTruth g;
  g.model.tau_frames = required<double>(root, "tau_frames", yaml_path);
  g.model.b_mm = required<double>(root, "b_mm", yaml_path);
  g.model.z0_mm = required<double>(root, "z0_mm", yaml_path);
  g.model.phi_rad = required<double>(root, "phi_rad", yaml_path);
  g.model.n = required<int>(root, "n", yaml_path);
  g.model.fps = required<double>(root, "fps", yaml_path);
  try {
    g.model.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(yaml_path, e.what());
  }
  g.profile = required<int>(root, "profile", yaml_path);
  try {
    g.axis = parse_axis(required<std::string>(root, "axis", yaml_path));
  } catch (const InvalidArgument& e) {
    throw FileError(yaml_path, e.what());
  }
  g.direction_in_cam = read_vec3(root, "direction_cam", yaml_path);
  g.exhale_frames = required<std::vector<double>>(root, "exhale_frames", yaml_path);
  if (const YAML::Node s = root["scene"]) {
    g.scene = required<std::string>(s, "name", yaml_path);
    g.seed = required<std::uint64_t>(s, "seed", yaml_path);
    g.period_jitter = required<double>(s, "period_jitter", yaml_path);
    g.amplitude_jitter = required<double>(s, "amplitude_jitter", yaml_path);
    g.deformation_mm = required<double>(s, "deformation_mm", yaml_path);
    g.image_noise_sigma = required<double>(s, "image_noise_sigma", yaml_path);
  } else {
    throw FileError(yaml_path, "missing key 'scene'");
  }
  try {
    g.cam_from_device = read_matrix(root, "cam_from_device", 3, 3, yaml_path);
    g.cam_from_surface_ref = geometry::isometry_from_matrix(read_matrix(root, "cam_from_surface_ref", 4, 4, yaml_path),
                                                            "cam_from_surface_ref");
    if (const YAML::Node ts = root["tumours"]) {
      for (const auto& tn : ts) {
        Tumour t;
        t.surface_from_tumour =
            geometry::isometry_from_matrix(read_matrix(tn, "surface_from_tumour", 4, 4, yaml_path), "surface_from_tumour");
        t.radii_mm = read_vec3(tn, "radii_mm", yaml_path);
        t.echogenicity = required<double>(tn, "echogenicity", yaml_path);
        g.tumours.push_back(t);
      }
    }
  } catch (const InvalidArgument& e) {
    throw FileError(yaml_path, e.what());
  }

  const std::string csv_name = root["displacement_csv"] ? root["displacement_csv"].as<std::string>() : "ground_truth.csv";
  const fs::path csv_path = fs::path(yaml_path).parent_path() / csv_name;
  if (fs::exists(csv_path)) {
    std::ifstream f(csv_path);
    std::string line;
    std::getline(f, line);
    if (line.rfind("frame,t_s,dx_mm,dy_mm,dz_mm", 0) != 0)
      throw FileError(csv_path.string(), "bad header (expected frame,t_s,dx_mm,dy_mm,dz_mm)");
    std::size_t row = 0;
    while (std::getline(f, line)) {
      if (line.empty()) continue;
      std::istringstream ss(line);
      std::string cell;
      double v[5];
      for (int k = 0; k < 5; ++k) {
        if (!std::getline(ss, cell, ',')) throw FileError(csv_path.string(), "row " + std::to_string(row + 1) + ": expected 5 columns");
        try {
          v[k] = std::stod(cell);
        } catch (const std::exception&) {
          throw FileError(csv_path.string(), "row " + std::to_string(row + 1) + ": bad number '" + cell + "'");
        }
      }
      if (static_cast<std::size_t>(v[0]) != row)
        throw FileError(csv_path.string(), "row " + std::to_string(row + 1) + ": frame index " + cell + " out of order");
      g.t_s.push_back(v[1]);
      g.displacement_in_cam.emplace_back(v[2], v[3], v[4]);
      ++row;
    }
  }
  return g;
}

SimulatedRecordingResult simulate_recording(const SimulatedRecordingOptions& options_in, const ProgressFn& progress) {
  SimulatedRecordingOptions options = options_in;
  if (options.endoscope.seed == 0) options.endoscope.seed = options.scene.seed;
  options.validate();
  const auto t_start = std::chrono::steady_clock::now();

  const Scene scene(options.scene);
  const io::StereoCalibration calib = make_endoscope_calibration(options.endoscope);
  StereoRenderer renderer(scene, calib, options.render);
  const std::size_t frames = static_cast<std::size_t>(std::llround(options.seconds * options.scene.fps));

  std::error_code ec;
  fs::create_directories(options.out_dir, ec);
  if (ec) throw FileError(options.out_dir, "cannot create folder: " + ec.message());
  write_ground_truth(options.out_dir, scene, frames);

  io::RecordingWriterOptions wo;
  wo.dir = options.out_dir;
  wo.fps = options.scene.fps;
  wo.format = options.format;
  wo.grey = options.render.color == ColorMode::Grey;
  wo.source = options.source.empty() ? std::string("mcscan ") + kVersion + " simulator" : options.source;
  wo.scene = scene_node(options.scene);
  wo.ground_truth = "ground_truth.yaml";
  io::RecordingWriter writer(wo, calib);

  SimulatedRecordingResult result;
  result.dir = options.out_dir;
  cv::Mat left, right;
  double render_s = 0.0;
  for (std::size_t i = 0; i < frames; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    renderer.render(static_cast<double>(i), left, right);
    render_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    writer.write(left, right);
    report(progress, i + 1, frames);
  }
  writer.finish();
  result.frames = frames;
  result.render_s = render_s;
  result.stats = renderer.stats();
  result.total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return result;
}

}  // namespace mcscan::sim
