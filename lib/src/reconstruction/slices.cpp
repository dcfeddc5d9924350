#include "mcscan/reconstruction/slices.h"

#include <spdlog/fmt/fmt.h>
#include <spdlog/spdlog.h>
#include <yaml-cpp/yaml.h>

#include <cmath>
#include <map>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/ultrasound/plus_config.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::reconstruction {
namespace {

Eigen::Matrix4d yaml_matrix(const YAML::Node& n, const std::string& path, const std::string& key) {
  std::vector<double> v;
  try {
    if (n.IsSequence())
      for (const auto& row : n) {
        if (row.IsSequence())
          for (const auto& x : row) v.push_back(x.as<double>());
        else
          v.push_back(row.as<double>());
      }
  } catch (const YAML::Exception& e) {
    throw FileError(path, key + ": not a list of numbers (" + e.what() + ")");
  }
  if (v.size() != 16) throw FileError(path, key + ": expected 16 numbers (4x4 row-major), got " + std::to_string(v.size()));
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) m(i / 4, i % 4) = v[std::size_t(i)];
  if (!m.allFinite()) throw FileError(path, key + ": non-finite value");
  return m;
}

}  // namespace

ProbeGeometry read_probe_yaml(const std::string& path) try {
  if (!std::filesystem::is_regular_file(path)) throw FileError(path, "no such probe file");
  if (std::filesystem::path(path).extension() == ".xml") {
    // A PLUS device set: ImageToProbe, where Probe is the tracked marker (marker_from_transducer = I).
    ProbeGeometry g;
    double shear_deg = 0;
    g.transducer_from_us_image = ultrasound::scaled_rigid(ultrasound::image_to_probe(ultrasound::read_plus_config(path)), &shear_deg);
    if (shear_deg > 0.5) spdlog::warn("{}: ImageToProbe has {:.1f} deg of shear; its nearest scaled rigid transform is used", path, shear_deg);
    return g;
  }
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("not valid YAML: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(path, "expected a YAML map of probe transforms");
  ProbeGeometry g;
  try {
    if (root["marker_from_transducer"])
      g.marker_from_transducer =
          geometry::isometry_from_matrix(yaml_matrix(root["marker_from_transducer"], path, "marker_from_transducer"),
                                         "marker_from_transducer");
    if (root["transducer_from_us_image"]) {
      g.transducer_from_us_image = geometry::TransducerFromUsImage::from_matrix(
          yaml_matrix(root["transducer_from_us_image"], path, "transducer_from_us_image"), "transducer_from_us_image");
    } else if (root["spacing_mm"]) {
      const auto s = root["spacing_mm"];
      if (!s.IsSequence() || s.size() != 2) throw FileError(path, "spacing_mm: expected [su, sv] in mm");
      const double su = s[0].as<double>(), sv = s[1].as<double>();
      if (!(su > 0) || !(sv > 0) || !std::isfinite(su) || !std::isfinite(sv))
        throw FileError(path, fmt::format("spacing_mm: must be positive, got [{}, {}]", su, sv));
      Eigen::Isometry3d plane = Eigen::Isometry3d::Identity();
      if (root["transducer_from_us_plane"])
        plane = geometry::isometry_from_matrix(
            yaml_matrix(root["transducer_from_us_plane"], path, "transducer_from_us_plane"), "transducer_from_us_plane");
      g.transducer_from_us_image = geometry::TransducerFromUsImage(plane, su, sv);
    } else if (root["footprint_width_mm"] || root["depth_mm"] || root["type"]) {
      // The ultrasound module's linear probe YAML (datasets/probes/*.yaml).
      const ultrasound::LinearProbe probe = ultrasound::read_probe(path);
      g.transducer_from_us_image = probe.transducer_from_us_image();
      if (!root["marker_from_transducer"]) g.marker_from_transducer = probe.marker_from_transducer;
    } else {
      throw FileError(path, "needs transducer_from_us_image (4x4), spacing_mm ([su, sv]) or a linear probe "
                            "description (footprint_width_mm, depth_mm, width_px, height_px)");
    }
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  } catch (const YAML::Exception& e) {
    throw FileError(path, std::string("bad value: ") + e.what());
  }
  return g;
} catch (const YAML::Exception& e) {  // a conversion deep inside (e.g. a list where a number goes)
  throw FileError(path, std::string("YAML: ") + e.what());
}

void PoseOptions::validate() const {
  if (pose_transform.empty()) throw InvalidArgument("pose_transform", "must name a per-frame transform");
  if (!(max_time_gap_s >= 0)) throw InvalidArgument("max_time_gap_s", "must be >= 0");
  if (!(max_speed_mm_s >= 0) || !std::isfinite(max_speed_mm_s))
    throw InvalidArgument("max_speed_mm_s", "must be >= 0 and finite (0: no check)");
}

namespace {

// Drops isolated pose jumps: slice k whose transducer origin moves faster than `vmax` from both
// neighbours while the neighbours agree with each other (or, at an end, with the next one).
void drop_pose_outliers(SweepSlices& out, const std::vector<Eigen::Vector3d>& origin, const std::vector<double>& t_s,
                        double vmax) {
  const std::size_t n = out.slices.size();
  if (vmax <= 0 || n < 3) return;
  auto fast = [&](std::size_t a, std::size_t b) {
    const double dt = std::max(std::abs(t_s[b] - t_s[a]), 1e-3);
    return (origin[b] - origin[a]).norm() / dt > vmax;
  };
  std::vector<bool> drop(n, false);
  for (std::size_t k = 0; k < n; ++k) {
    if (k == 0) drop[k] = fast(0, 1) && fast(0, 2) && !fast(1, 2);
    else if (k + 1 == n) drop[k] = fast(k - 1, k) && fast(k - 2, k) && !fast(k - 2, k - 1);
    else drop[k] = fast(k - 1, k) && fast(k, k + 1) && !fast(k - 1, k + 1);
  }
  SweepSlices kept;
  kept.warnings = std::move(out.warnings);
  for (std::size_t k = 0; k < n; ++k) {
    if (drop[k]) {
      const double v = (origin[k] - origin[k > 0 ? k - 1 : 1]).norm() / std::max(std::abs(t_s[k] - t_s[k > 0 ? k - 1 : 1]), 1e-3);
      kept.warnings.push_back(fmt::format("frame {}: the probe pose jumps at {:.0f} mm/s (limit {:.0f}): a tracking "
                                          "outlier; slice dropped", out.frames[k], v, vmax));
      ++kept.pose_outliers;
      continue;
    }
    kept.slices.push_back(std::move(out.slices[k]));
    kept.frames.push_back(out.frames[k]);
  }
  out = std::move(kept);
}

}  // namespace

SweepSlices contours_to_camera(const Contours& contours, const ultrasound::Sequence& images,
                               const ultrasound::Sequence& poses, const ProbeGeometry& probe, const PoseOptions& opt) {
  opt.validate();
  SweepSlices out;
  std::vector<Eigen::Vector3d> origins;  // transducer origin per slice (plausibility)
  std::vector<double> times;
  std::size_t missing = 0, missing_reference = 0;  // of which: the pose was there, the reference not
  std::optional<Eigen::Isometry3d> reference_pose;  // the reference at the first posed frame
  auto field = [&](std::size_t frame, const char* name) -> std::optional<double> {
    const auto& f = images.frames[frame].fields;
    const auto it = f.find(name);
    if (it == f.end()) return std::nullopt;
    try {
      return std::stod(it->second);
    } catch (const std::exception&) {
      throw InvalidArgument(name, fmt::format("frame {}: '{}' is not a number", frame, it->second));
    }
  };
  for (const auto& fc : contours.frames)
    if (fc.found && fc.frame >= images.frames.size())
      throw InvalidArgument("contours", fmt::format("frame {} is outside the sequence ({} frames)", fc.frame, images.frames.size()));
  if (opt.scan_line != PoseOptions::kAllLines) {
    out.line = opt.scan_line;
    if (opt.scan_line == PoseOptions::kMostSlicesLine) {  // a loft needs one monotonic sweep: lines overlap
      std::map<int, std::size_t> per_line;
      for (const auto& fc : contours.frames) {
        if (!fc.found) continue;
        const auto line = field(fc.frame, "ScanLine");
        if (!line) throw InvalidArgument("scan_line", fmt::format("frame {} has no ScanLine field (a session sweep has one)", fc.frame));
        const bool posed = opt.match == PoseOptions::Match::index && fc.frame < poses.frames.size() && poses.transform(fc.frame, opt.pose_transform);
        if (posed || opt.match != PoseOptions::Match::index) ++per_line[static_cast<int>(*line)];
      }
      std::size_t most = 0;
      for (const auto& [line, n] : per_line)
        if (n > most) most = n, out.line = line;
    }
  }
  for (const auto& fc : contours.frames) {
    if (!fc.found) continue;
    if (out.line >= 0) {
      const auto line = field(fc.frame, "ScanLine");
      if (!line) throw InvalidArgument("scan_line", fmt::format("frame {} has no ScanLine field (a session sweep has one)", fc.frame));
      if (static_cast<int>(*line) != out.line) continue;
    }
    const std::string where = "frame " + std::to_string(fc.frame);
    // The pose frame.
    std::optional<std::size_t> pi;
    if (opt.match == PoseOptions::Match::index) {
      if (fc.frame < poses.frames.size()) pi = fc.frame;
    } else {
      const double t = images.frames[fc.frame].timestamp_s;
      if (std::isfinite(t)) {
        double best = opt.max_time_gap_s;
        for (std::size_t j = 0; j < poses.frames.size(); ++j)
          if (std::abs(poses.frames[j].timestamp_s - t) <= best) best = std::abs(poses.frames[j].timestamp_s - t), pi = j;
      }
      if (!pi) {
        out.warnings.push_back(where + ": no pose within " + std::to_string(opt.max_time_gap_s) + " s of its timestamp" +
                               (std::isfinite(t) ? "" : " (the frame has no timestamp)") + "; skipped");
        ++missing;
        continue;
      }
    }
    std::optional<Eigen::Matrix4d> m;
    if (pi) m = poses.transform(*pi, opt.pose_transform);
    if (!m) {
      const bool present = pi && poses.frames[*pi].transforms.count(opt.pose_transform);
      out.warnings.push_back(where + ": " + opt.pose_transform + (present ? " is INVALID" : " is missing") + "; skipped");
      ++missing;
      continue;
    }
    Eigen::Isometry3d cam_from_marker;
    try {
      cam_from_marker = geometry::isometry_from_matrix(*m, where + " " + opt.pose_transform);
    } catch (const InvalidArgument& e) {
      out.warnings.push_back(std::string(e.what()) + "; skipped");
      ++missing;
      continue;
    }
    Eigen::Isometry3d cam_from_transducer = cam_from_marker * probe.marker_from_transducer;
    if (!opt.reference_transform.empty()) {
      const auto rm = poses.transform(*pi, opt.reference_transform);
      Eigen::Isometry3d cam_from_ref_t;
      try {
        if (!rm) throw InvalidArgument(where + " " + opt.reference_transform, "missing or INVALID");
        cam_from_ref_t = geometry::isometry_from_matrix(*rm, where + " " + opt.reference_transform);
      } catch (const InvalidArgument& e) {
        out.warnings.push_back(std::string(e.what()) + "; skipped");
        ++missing, ++missing_reference;
        continue;
      }
      if (!reference_pose) reference_pose = cam_from_ref_t;
      cam_from_transducer = *reference_pose * cam_from_ref_t.inverse() * cam_from_transducer;
    }
    // Back to the reference (exhale) tissue position with the learned motion: p_ref = p - (x_t - x_0).
    Eigen::Vector3d back_to_ref = Eigen::Vector3d::Zero();
    if (opt.motion_offset_in_cam) {
      const auto t = field(fc.frame, "FrameTime");
      if (!t) throw InvalidArgument("motion", fmt::format("frame {} has no FrameTime field (needed to undo the breathing motion)", fc.frame));
      back_to_ref = opt.motion_offset_in_cam(*t);
    }
    Contour3d c;
    c.reserve(fc.points_px.size());
    for (const auto& p : fc.points_px)  // paper §2.3: P^C = T_M^C T_D^M T_U^D P^U
      c.push_back(cam_from_transducer * (probe.transducer_from_us_image * geometry::UsPixel{p.x(), p.y()}) - back_to_ref);
    out.slices.push_back(std::move(c));
    out.frames.push_back(fc.frame);
    origins.push_back(cam_from_transducer.translation());
    const double ts = poses.frames[*pi].timestamp_s;
    times.push_back(std::isfinite(ts) ? ts : static_cast<double>(fc.frame) / 25.0);
  }
  drop_pose_outliers(out, origins, times, opt.max_speed_mm_s);
  if (out.slices.empty()) {
    std::string names;
    for (const auto& f : poses.frames)
      for (const auto& [name, t] : f.transforms)
        if (names.find(name) == std::string::npos) names += (names.empty() ? "" : ", ") + name;
    if (missing_reference > 0 && missing_reference == missing)  // the poses were there: blame the reference
      throw InvalidArgument("reference_transform",
                            fmt::format("no segmented frame has a valid '{}' reference pose ({} found frames with a '{}' "
                                        "pose, none with the reference); transforms in the pose sequence: {}",
                                        opt.reference_transform, missing, opt.pose_transform, names.empty() ? "none" : names));
    throw InvalidArgument("pose_transform",
                          fmt::format("no segmented frame has a valid '{}' pose ({} found frames, {} without pose); "
                                      "transforms in the pose sequence: {}",
                                      opt.pose_transform, contours.found_count(), missing, names.empty() ? "none" : names));
  }
  return out;
}

MeshReport reconstruct_mesh(const SweepSlices& sweep, MeshMethod method, const LoftOptions& loft_opt,
                            const WrapOptions& wrap_opt) {
  MeshReport r;
  r.method = method;
  r.warnings = sweep.warnings;
  if (sweep.slices.size() < 2)
    throw InvalidArgument("slices", "a mesh needs at least 2 segmented frames with poses, got " +
                                        std::to_string(sweep.slices.size()));
  r.spacing = slice_spacing(sweep.slices);
  {  // A probe that did not move gives coinciding slices: there is no volume to reconstruct.
    Eigen::AlignedBox3d box;
    for (const auto& c : sweep.slices)
      for (const auto& p : c) box.extend(p);
    const double size = box.diagonal().norm();
    if (!(r.spacing.max_mm > 1e-3 * size))
      throw InvalidArgument("slices", fmt::format("the {} slices lie in one plane (largest gap {:.2g} mm for a {:.3g} mm "
                                                  "contour): the probe did not sweep across the tumour",
                                                  sweep.slices.size(), r.spacing.max_mm, size));
  }
  if (method == MeshMethod::loft) {
    r.mesh = loft(sweep.slices, loft_opt);
  } else {
    const WrapResult w = wrap(sweep.slices, wrap_opt);
    r.mesh = w.mesh;
    r.alpha_mm = w.alpha_mm;
    r.offset_mm = w.offset_mm;
  }
  r.properties = analyse(r.mesh);
  if (method == MeshMethod::loft && r.properties.self_intersecting)
    r.warnings.push_back("the loft intersects itself (crossing or irregular slices): try --method wrap");
  if (!r.properties.closed) r.warnings.push_back("the mesh is not closed: " + r.properties.message);
  if (r.properties.extents_mm[0] > 300.0)
    r.warnings.push_back(fmt::format("the tumour is {:.0f} mm long: implausible, check the pixel spacing units",
                                     r.properties.extents_mm[0]));
  if (r.properties.extents_mm[2] < 0.1 * r.properties.extents_mm[0])
    r.warnings.push_back(fmt::format("the sweep covers only {:.2f} mm across a {:.1f} mm section: the mesh is a thin "
                                     "slab, not the whole tumour (did the probe sweep across it?)",
                                     r.properties.extents_mm[2], r.properties.extents_mm[0]));
  if (r.properties.extents_mm[0] < 0.5)
    r.warnings.push_back(fmt::format("the tumour is {:.3f} mm long: implausible, check the pixel spacing units",
                                     r.properties.extents_mm[0]));
  return r;
}

std::string to_json(const MeshReport& r, const SweepSlices& sweep) {
  using nlohmann::json;
  const auto& p = r.properties;
  auto vec = [](const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); };
  json j;
  j["method"] = r.method == MeshMethod::loft ? "loft" : "wrap";
  j["slices"] = sweep.slices.size();
  j["frames"] = sweep.frames;
  j["pose_outliers_dropped"] = sweep.pose_outliers;
  j["slice_spacing_median_mm"] = r.spacing.median_mm;
  j["slice_spacing_max_mm"] = r.spacing.max_mm;
  if (r.method == MeshMethod::wrap) j["alpha_mm"] = r.alpha_mm, j["offset_mm"] = r.offset_mm;
  j["closed"] = p.closed;
  j["self_intersecting"] = p.self_intersecting;
  j["vertices"] = p.vertices;
  j["triangles"] = p.triangles;
  j["volume_mm3"] = p.closed ? json(p.volume_mm3) : json(nullptr);
  j["diameter_mm"] = p.closed ? json(p.equivalent_diameter_mm) : json(nullptr);
  j["area_mm2"] = p.area_mm2;
  j["centroid_mm"] = vec(p.centroid);
  j["extents_mm"] = vec(p.extents_mm);
  json axes = json::array();
  for (int k = 0; k < 3; ++k) axes.push_back(vec(p.principal_axes.col(k)));
  j["principal_axes"] = axes;
  j["warnings"] = r.warnings;
  return j.dump(2);
}

}  // namespace mcscan::reconstruction
