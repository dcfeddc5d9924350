#include "mcscan/reconstruction/compare.h"

#include <spdlog/fmt/fmt.h>

#include <cmath>
#include <exception>
#include <thread>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "cgal_ops.h"
#include "mcscan/core/error.h"
#include "mcscan/core/file.h"
#include "mcscan/core/threads.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/transform_file.h"

namespace mcscan::reconstruction {

namespace detail {
void in_parallel(const std::function<void()>& first, const std::function<void()>& second) {
  if (thread_budget(2) < 2) {
    first();
    second();
    return;
  }
  std::exception_ptr failed_first, failed_second;
  std::thread other([&] {
    try {
      second();
    } catch (...) {
      failed_second = std::current_exception();
    }
  });
  try {
    first();
  } catch (...) {
    failed_first = std::current_exception();
  }
  other.join();
  if (failed_first) std::rethrow_exception(failed_first);
  if (failed_second) std::rethrow_exception(failed_second);
}
}  // namespace detail

void CompareOptions::validate() const {
  if (!geometry::is_finite(cam_from_ct)) throw InvalidArgument("cam_from_ct", "is not finite");
  if (!(ct_scale_to_mm > 0.0) || !std::isfinite(ct_scale_to_mm))
    throw InvalidArgument("ct_scale_to_mm", "must be > 0, got " + std::to_string(ct_scale_to_mm));
  if (!(mesh_scale_to_mm > 0.0) || !std::isfinite(mesh_scale_to_mm))
    throw InvalidArgument("mesh_scale_to_mm", "must be > 0, got " + std::to_string(mesh_scale_to_mm));
  if (!(sample_spacing_mm >= 0.0)) throw InvalidArgument("sample_spacing_mm", "must be >= 0 (0 = automatic)");
  if (!(voxel_mm >= 0.0)) throw InvalidArgument("voxel_mm", "must be >= 0 (0 = automatic)");
  if (!(max_plausible_mm > 0.0)) throw InvalidArgument("max_plausible_mm", "must be > 0");
}

CompareResult compare(const Mesh& mesh_in, const Mesh& ct_in, const CompareOptions& opt) {
  opt.validate();
  validate(mesh_in, "mesh");
  validate(ct_in, "ct mesh");
  // The two meshes are repaired and analysed side by side (detail::in_parallel); the repaired
  // meshes' Surface_mesh (as analyse, the distances and the Dice would each make it) made once.
  Mesh mesh, ct;
  std::optional<detail::RepairedMesh> rmesh, rct;
  MeshProperties p, q;
  detail::in_parallel(
      [&] {
        mesh = repair(transformed(mesh_in, Eigen::Isometry3d::Identity(), opt.mesh_scale_to_mm));
        p = detail::analyse(rmesh.emplace(mesh));
      },
      [&] {
        ct = transformed(ct_in, Eigen::Isometry3d::Identity(), opt.ct_scale_to_mm);
        for (auto& v : ct.vertices) v = opt.cam_from_ct * v;
        ct = repair(ct);
        q = detail::analyse(rct.emplace(ct));
      });

  CompareResult r;
  r.closed = p.closed;
  r.ct_closed = q.closed;
  const double size = p.extents_mm[0], ct_size = q.extents_mm[0];
  for (const auto& [what, s] : {std::pair{"reconstructed mesh", size}, std::pair{"CT mesh", ct_size}})
    if (s > opt.max_plausible_mm)
      r.warnings.push_back(fmt::format("the {} is {:.0f} mm long: implausible for a tumour, check the units (--units)",
                                       what, s));
  if (!(size > 0.0) || !(ct_size > 0.0)) throw InvalidArgument("mesh", "has zero extent");
  const double ratio = size / ct_size;
  if (ratio > 20.0 || ratio < 1.0 / 20.0)
    throw InvalidArgument("units", fmt::format("the reconstructed mesh is {:.4g} mm and the CT mesh {:.4g} mm long "
                                               "(ratio {:.3g}): the units differ (--units mm|m)",
                                               size, ct_size, ratio));
  if (!p.closed) r.warnings.push_back("the reconstructed mesh is not closed: " + p.message + "volume metrics skipped");
  // A closed mesh that passes through itself has no well-defined inside: its signed volume (and
  // the diameter and Dice from it) would be silently wrong.
  r.self_intersecting = p.self_intersecting;
  const bool has_volume = p.closed && !p.self_intersecting;
  if (p.closed && p.self_intersecting)
    r.warnings.push_back("the reconstructed mesh intersects itself (folded slices?): volume metrics skipped");
  if (!q.closed) r.warnings.push_back("the CT mesh is not closed: " + q.message + "volume metrics skipped");

  r.centroid = p.centroid;
  r.ct_centroid = q.centroid;
  r.location_error_mm = (p.centroid - q.centroid).norm();
  r.extents_mm = p.extents_mm;
  r.ct_extents_mm = q.extents_mm;
  if (has_volume) r.volume_mm3 = p.volume_mm3, r.diameter_mm = p.equivalent_diameter_mm;
  if (q.closed) r.ct_volume_mm3 = q.volume_mm3, r.ct_diameter_mm = q.equivalent_diameter_mm;
  if (r.diameter_mm && r.ct_diameter_mm) r.diameter_error_mm = std::abs(*r.diameter_mm - *r.ct_diameter_mm);

  r.sample_spacing_mm = opt.sample_spacing_mm > 0 ? opt.sample_spacing_mm : std::max(size, ct_size) / 80.0;
  const auto d = detail::surface_distances(*rmesh, *rct, r.sample_spacing_mm, DistanceMethod::bvh);
  r.hausdorff_mm = d.hausdorff_mm;
  r.mean_surface_distance_mm = d.mean_mm;

  if (has_volume && q.closed) {
    Eigen::AlignedBox3d box;
    for (const auto& v : mesh.vertices) box.extend(v);
    for (const auto& v : ct.vertices) box.extend(v);
    r.voxel_mm = opt.voxel_mm > 0 ? opt.voxel_mm : std::cbrt(box.volume() / 3e5);
    r.dice = detail::dice_voxels(*rmesh, *rct, r.voxel_mm, DiceMethod::columns);
  }
  return r;
}

SurfaceDistances surface_distances(const Mesh& a, const Mesh& b, double sample_spacing_mm, DistanceMethod method) {
  return detail::surface_distances(a, b, sample_spacing_mm, method);
}

double dice_voxels(const Mesh& a, const Mesh& b, double voxel_mm, DiceMethod method) {
  return detail::dice_voxels(a, b, voxel_mm, method);
}

std::string to_json(const CompareResult& r) {
  using nlohmann::json;
  auto opt = [](const std::optional<double>& v) { return v ? json(*v) : json(nullptr); };
  auto vec = [](const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); };
  json j;
  j["closed"] = r.closed;
  j["ct_closed"] = r.ct_closed;
  j["self_intersecting"] = r.self_intersecting;
  j["location_error_mm"] = r.location_error_mm;
  j["diameter_error_mm"] = opt(r.diameter_error_mm);
  j["diameter_mm"] = opt(r.diameter_mm);
  j["ct_diameter_mm"] = opt(r.ct_diameter_mm);
  j["hausdorff_mm"] = r.hausdorff_mm;
  j["mean_surface_distance_mm"] = r.mean_surface_distance_mm;
  j["volume_mm3"] = opt(r.volume_mm3);
  j["ct_volume_mm3"] = opt(r.ct_volume_mm3);
  j["dice"] = opt(r.dice);
  j["centroid_mm"] = vec(r.centroid);
  j["ct_centroid_mm"] = vec(r.ct_centroid);
  j["extents_mm"] = vec(r.extents_mm);
  j["ct_extents_mm"] = vec(r.ct_extents_mm);
  j["extents_error_mm"] = vec((r.extents_mm - r.ct_extents_mm).cwiseAbs());
  j["sample_spacing_mm"] = r.sample_spacing_mm;
  j["voxel_mm"] = r.voxel_mm;
  j["warnings"] = r.warnings;
  return j.dump(2);
}

Eigen::Isometry3d read_transform_file(const std::string& path) {
  // ITK/Slicer .tfm (LPS, "from parent"): converted to cam_from_ct, docs/formats.md.
  if (io::is_itk_transform_file(path) || std::filesystem::path(path).extension() == ".tfm") return io::read_registration_tfm(path, "cam_from_ct");
  std::string text = read_file(path, "the transform file");
  for (char& c : text)
    if (c == ',' || c == '[' || c == ']' || c == ':' || c == '{' || c == '}' || c == ';' || c == '"') c = ' ';
  std::istringstream tokens(text);
  std::vector<double> values;
  for (std::string t; tokens >> t;) {
    std::size_t used = 0;
    try {
      const double v = std::stod(t, &used);
      if (used == t.size()) values.push_back(v);
    } catch (const std::exception&) {
    }
  }
  if (values.size() != 16)
    throw FileError(path, "expected 16 numbers (a 4x4 row-major matrix), found " + std::to_string(values.size()));
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) m(i / 4, i % 4) = values[std::size_t(i)];
  try {
    return geometry::isometry_from_matrix(m, "cam_from_ct");
  } catch (const InvalidArgument& e) {
    throw FileError(path, e.what());
  }
}

}  // namespace mcscan::reconstruction
