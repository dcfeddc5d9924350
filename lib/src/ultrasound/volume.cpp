// Pixel-nearest-neighbour volume reconstruction with compounding and stick hole filling, as
// PLUS's vtkPlusVolumeReconstructor (NEAREST_NEIGHBOR, MEAN/MAXIMUM/LATEST, STICK).
#include "mcscan/ultrasound/volume.h"

#include <spdlog/fmt/fmt.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan::ultrasound {

void VolumeOptions::validate() const {
  if (!(std::isfinite(spacing_mm) && spacing_mm > 0)) throw InvalidArgument("spacing_mm", "must be > 0");
  if (clip.width < 0 || clip.height < 0 || clip.x < 0 || clip.y < 0)
    throw InvalidArgument("clip", "origin and size must be >= 0");
  if (stick_length_vox < 1 || stick_length_vox > 100) throw InvalidArgument("stick_length_vox", "must be in [1, 100]");
  if (sticks_to_use < 1 || sticks_to_use > 13) throw InvalidArgument("sticks_to_use", "must be in [1, 13]");
  if (max_voxels < 1) throw InvalidArgument("max_voxels", "must be >= 1");
}

VolumeOptions volume_options_from_plus(const std::map<std::string, std::string>& a, const std::string& path) {
  VolumeOptions o;
  auto get = [&](const char* k) -> const std::string* {
    const auto it = a.find(k);
    return it == a.end() ? nullptr : &it->second;
  };
  auto nums = [&](const char* k, std::size_t n) {
    std::vector<double> v;
    std::istringstream in(*get(k));
    for (double x; in >> x;) v.push_back(x);
    if (v.size() != n) throw FileError(path, fmt::format("VolumeReconstruction/@{}: expected {} numbers, got '{}'", k, n, *get(k)));
    return v;
  };
  if (get("OutputSpacing")) {
    const auto s = nums("OutputSpacing", 3);
    if (s[0] != s[1] || s[1] != s[2])
      throw FileError(path, "VolumeReconstruction/@OutputSpacing: only isotropic spacing is supported, got '" + *get("OutputSpacing") + "'");
    o.spacing_mm = s[0];
  }
  if (get("ClipRectangleOrigin") && get("ClipRectangleSize")) {
    const auto c = nums("ClipRectangleOrigin", 2), s = nums("ClipRectangleSize", 2);
    o.clip = cv::Rect(int(c[0]), int(c[1]), int(s[0]), int(s[1]));
  }
  if (const auto* v = get("Interpolation"); v && *v != "NEAREST_NEIGHBOR")
    throw FileError(path, "VolumeReconstruction/@Interpolation: '" + *v + "' is not implemented (NEAREST_NEIGHBOR only)");
  if (const auto* v = get("CompoundingMode")) {
    if (*v == "MEAN") o.compounding = Compounding::mean;
    else if (*v == "MAXIMUM") o.compounding = Compounding::max;
    else if (*v == "LATEST") o.compounding = Compounding::latest;
    else throw FileError(path, "VolumeReconstruction/@CompoundingMode: expected MEAN, MAXIMUM or LATEST, got '" + *v + "'");
  }
  if (const auto* v = get("FillHoles")) o.fill_holes = *v == "ON";
  try {
    o.validate();
  } catch (const InvalidArgument& e) {
    throw FileError(path, std::string("VolumeReconstruction: ") + e.what());
  }
  return o;
}

std::vector<std::optional<Eigen::Matrix4d>> image_to_frame(const Sequence& seq, const std::string& to,
                                                           const std::vector<NamedTransform>& fixed) {
  std::vector<std::optional<Eigen::Matrix4d>> out;
  out.reserve(seq.frames.size());
  for (const auto& f : seq.frames) out.push_back(find_transform(f, "Image", to, fixed));
  return out;
}

namespace {

// The 13 directions of PLUS's stick kernel (one of each opposite pair of the 26-neighbourhood).
std::vector<std::array<int, 3>> stick_directions() {
  std::vector<std::array<int, 3>> d;
  for (int z = -1; z <= 1; ++z)
    for (int y = -1; y <= 1; ++y)
      for (int x = -1; x <= 1; ++x) {
        const int key = z * 9 + y * 3 + x;
        if (key > 0) d.push_back({x, y, z});
      }
  return d;
}

std::size_t fill_holes_stick(Volume& v, int limit, int sticks_to_use) {
  const auto dirs = stick_directions();
  const std::vector<std::uint8_t> pasted = v.filled;  // only pasted voxels feed the sticks
  const std::vector<std::uint8_t> value = v.voxels;
  auto idx = [&](int x, int y, int z) { return (std::size_t(z) * v.ny + y) * v.nx + x; };
  auto inside = [&](int x, int y, int z) { return x >= 0 && y >= 0 && z >= 0 && x < v.nx && y < v.ny && z < v.nz; };
  std::size_t filled = 0;
  std::vector<std::pair<int, double>> sticks;  // (length, interpolated value)
  for (int z = 0; z < v.nz; ++z)
    for (int y = 0; y < v.ny; ++y)
      for (int x = 0; x < v.nx; ++x) {
        if (pasted[idx(x, y, z)]) continue;
        sticks.clear();
        for (const auto& d : dirs) {
          int a = 0, b = 0;  // steps to the first pasted voxel forward / backward
          for (int k = 1; k < limit && !a; ++k) {
            const int X = x + k * d[0], Y = y + k * d[1], Z = z + k * d[2];
            if (!inside(X, Y, Z)) break;
            if (pasted[idx(X, Y, Z)]) a = k;
          }
          if (!a) continue;
          for (int k = 1; a + k <= limit && !b; ++k) {
            const int X = x - k * d[0], Y = y - k * d[1], Z = z - k * d[2];
            if (!inside(X, Y, Z)) break;
            if (pasted[idx(X, Y, Z)]) b = k;
          }
          if (!b) continue;
          const double va = value[idx(x + a * d[0], y + a * d[1], z + a * d[2])];
          const double vb = value[idx(x - b * d[0], y - b * d[1], z - b * d[2])];
          sticks.emplace_back(a + b, (va * b + vb * a) / (a + b));  // linear along the stick
        }
        if (sticks.empty()) continue;
        const std::size_t n = std::min<std::size_t>(sticks.size(), std::size_t(sticks_to_use));
        std::partial_sort(sticks.begin(), sticks.begin() + long(n), sticks.end(),
                          [](const auto& p, const auto& q) { return p.first < q.first; });
        double sum = 0;
        for (std::size_t i = 0; i < n; ++i) sum += sticks[i].second;
        v.voxels[idx(x, y, z)] = std::uint8_t(std::clamp(std::lround(sum / double(n)), 0L, 255L));
        v.filled[idx(x, y, z)] = 2;
        ++filled;
      }
  return filled;
}

}  // namespace

VolumeReport reconstruct_volume(const Sequence& seq, const std::vector<std::optional<Eigen::Matrix4d>>& reference_from_image,
                                const VolumeOptions& opt, const ProgressFn& progress) {
  opt.validate();
  if (reference_from_image.size() != seq.frames.size())
    throw InvalidArgument("reference_from_image", fmt::format("{} transforms for {} frames", reference_from_image.size(), seq.frames.size()));
  const cv::Rect whole(0, 0, seq.width, seq.height);
  const cv::Rect clip = opt.clip.area() > 0 ? (opt.clip & whole) : whole;
  if (clip.area() <= 0)
    throw InvalidArgument("clip", fmt::format("rectangle {}x{} at ({}, {}) lies outside the {}x{} frames", opt.clip.width,
                                              opt.clip.height, opt.clip.x, opt.clip.y, seq.width, seq.height));
  VolumeReport r;
  // Extent: the clip corners of every usable frame (pixel centres), as PLUS sets its output extent.
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  std::vector<std::size_t> used;
  for (std::size_t i = 0; i < seq.frames.size(); ++i) {
    const auto& m = reference_from_image[i];
    const cv::Mat& img = seq.frames[i].image;
    std::string why;
    if (!m) why = "no ImageToReference chain (missing or INVALID transform)";
    else if (!m->allFinite()) why = "non-finite transform";
    else if (img.empty()) why = "no image";
    if (!why.empty()) {
      if (r.warnings.size() < 10) r.warnings.push_back(fmt::format("frame {}: {}; skipped", i, why));
      ++r.frames_skipped;
      continue;
    }
    if (img.type() != CV_8UC1)
      throw InvalidArgument("frames[" + std::to_string(i) + "].image", "volume reconstruction takes 8-bit single-channel (MET_UCHAR) frames");
    for (int cy : {clip.y, clip.y + clip.height - 1})
      for (int cx : {clip.x, clip.x + clip.width - 1}) {
        const Eigen::Vector3d p = (*m * Eigen::Vector4d(cx, cy, 0, 1)).head<3>();
        lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
      }
    used.push_back(i);
  }
  if (used.empty()) throw InvalidArgument("sequence", "no frame has a usable image-to-output transform" +
                                                        (r.warnings.empty() ? std::string() : " (" + r.warnings[0] + ")"));
  Volume& v = r.volume;
  v.spacing_mm = opt.spacing_mm;
  v.origin_mm = lo;
  // As PLUS: floor(extent / spacing) + 1 voxels; a pixel rounding past the last voxel is dropped.
  const Eigen::Vector3d n = ((hi - lo) / opt.spacing_mm).array().unaryExpr([](double x) { return std::floor(x + 1e-9); }) + 1;
  const long double total = static_cast<long double>(n.x()) * n.y() * n.z();
  if (total > static_cast<long double>(opt.max_voxels))
    throw InvalidArgument("spacing_mm", fmt::format("the sweep spans {:.0f} x {:.0f} x {:.0f} mm: {:.0f} x {:.0f} x {:.0f} voxels "
                                                    "at {} mm exceed the limit of {} (coarser spacing, or check the poses)",
                                                    hi.x() - lo.x(), hi.y() - lo.y(), hi.z() - lo.z(), n.x(), n.y(), n.z(),
                                                    opt.spacing_mm, opt.max_voxels));
  v.nx = int(n.x()), v.ny = int(n.y()), v.nz = int(n.z());
  const std::size_t count = std::size_t(v.nx) * v.ny * v.nz;
  v.voxels.assign(count, 0);
  v.filled.assign(count, 0);
  std::vector<std::uint32_t> sum, hits;
  if (opt.compounding == Compounding::mean) sum.assign(count, 0), hits.assign(count, 0);

  // Paste: voxel coordinates are affine in (u, v): g = A (u, v) + b.
  const std::size_t steps = used.size() + 1;
  for (std::size_t j = 0; j < used.size(); ++j) {
    if (j % 8 == 0) report(progress, j, steps);
    const std::size_t i = used[j];
    const Eigen::Matrix4d& m = *reference_from_image[i];
    const Eigen::Vector3d gu = m.block<3, 1>(0, 0) / v.spacing_mm, gv = m.block<3, 1>(0, 1) / v.spacing_mm;
    const Eigen::Vector3d g0 = (m.block<3, 1>(0, 3) - v.origin_mm) / v.spacing_mm;
    const cv::Mat& img = seq.frames[i].image;
    for (int row = clip.y; row < clip.y + clip.height; ++row) {
      const std::uint8_t* px = img.ptr<std::uint8_t>(row);
      const Eigen::Vector3d g_row = g0 + gv * row;
      for (int col = clip.x; col < clip.x + clip.width; ++col) {
        const Eigen::Vector3d g = g_row + gu * col;
        const long x = std::lround(g.x()), y = std::lround(g.y()), z = std::lround(g.z());
        if (x < 0 || y < 0 || z < 0 || x >= v.nx || y >= v.ny || z >= v.nz) continue;
        const std::size_t k = (std::size_t(z) * v.ny + std::size_t(y)) * v.nx + std::size_t(x);
        const std::uint8_t val = px[col];
        switch (opt.compounding) {
          case Compounding::mean: sum[k] += val, ++hits[k]; break;
          case Compounding::max: v.voxels[k] = v.filled[k] ? std::max(v.voxels[k], val) : val; break;
          case Compounding::latest: v.voxels[k] = val; break;
        }
        v.filled[k] = 1;
      }
    }
  }
  if (opt.compounding == Compounding::mean)
    for (std::size_t k = 0; k < count; ++k)
      if (hits[k]) v.voxels[k] = std::uint8_t((sum[k] + hits[k] / 2) / hits[k]);
  r.pasted_voxels = std::size_t(std::count(v.filled.begin(), v.filled.end(), std::uint8_t{1}));
  r.frames_used = used.size();
  report(progress, used.size(), steps);
  if (opt.fill_holes) r.hole_filled_voxels = fill_holes_stick(v, opt.stick_length_vox, opt.sticks_to_use);
  report(progress, steps, steps);
  return r;
}

}  // namespace mcscan::ultrasound
