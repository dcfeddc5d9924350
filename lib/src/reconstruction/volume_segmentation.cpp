// Seeded region growing in a reconstructed ultrasound volume, and its iso-surface (CGAL Mesh_3 in
// isosurface_cgal.cpp).
#include "mcscan/reconstruction/volume_segmentation.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <deque>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>

#include "cgal_ops.h"
#include "mcscan/core/error.h"

namespace mcscan::reconstruction {

void VolumeSegmentOptions::validate() const {
  auto positive = [](double v, const char* f) {
    if (!(std::isfinite(v) && v > 0)) throw InvalidArgument(f, fmt::format("must be > 0, got {}", v));
  };
  auto non_negative = [](double v, const char* f) {
    if (!(std::isfinite(v) && v >= 0)) throw InvalidArgument(f, fmt::format("must be >= 0, got {}", v));
  };
  if (median_vox < 0 || median_vox > 3) throw InvalidArgument("median_vox", fmt::format("must be in [0, 3], got {}", median_vox));
  non_negative(smooth_sigma_mm, "smooth_sigma_mm");
  if (!(min_coverage > 0 && min_coverage <= 1)) throw InvalidArgument("min_coverage", fmt::format("must be in (0, 1], got {}", min_coverage));
  if (!std::isfinite(threshold_offset)) throw InvalidArgument("threshold_offset", "must be finite");
  positive(window_mm, "window_mm");
  positive(max_diameter_mm, "max_diameter_mm");
  non_negative(min_volume_mm3, "min_volume_mm3");
  non_negative(max_extra_threshold, "max_extra_threshold");
  positive(threshold_step, "threshold_step");
  non_negative(open_mm, "open_mm");
  non_negative(seed_search_mm, "seed_search_mm");
  non_negative(min_cnr, "min_cnr");
  non_negative(facet_size_mm, "facet_size_mm");
  non_negative(facet_distance_mm, "facet_distance_mm");
}

Eigen::Vector3i seed_voxel_of(const ultrasound::Volume& v, const Eigen::Vector3d& seed_mm) {
  const Eigen::Vector3d g = (seed_mm - v.origin_mm) / v.spacing_mm;
  const Eigen::Vector3i n(v.nx, v.ny, v.nz);
  const Eigen::Vector3d lo = v.origin_mm, hi = v.centre_of(v.nx - 1, v.ny - 1, v.nz - 1);
  Eigen::Vector3i k;
  for (int a = 0; a < 3; ++a) {
    const double r = std::round(g[a]);
    if (!std::isfinite(g[a]) || r < 0 || r >= n[a])
      throw InvalidArgument("seed", fmt::format("({:.2f}, {:.2f}, {:.2f}) mm lies outside the volume, which spans "
                                                "x {:.2f}..{:.2f}, y {:.2f}..{:.2f}, z {:.2f}..{:.2f} mm",
                                                seed_mm.x(), seed_mm.y(), seed_mm.z(), lo.x(), hi.x(), lo.y(), hi.y(),
                                                lo.z(), hi.z()));
    k[a] = int(r);
  }
  return k;
}

namespace {

/// A box of voxels of the crop, inclusive bounds.
struct Box {
  Eigen::Vector3i lo, hi;
  bool contains(int x, int y, int z) const {
    return x >= lo.x() && y >= lo.y() && z >= lo.z() && x <= hi.x() && y <= hi.y() && z <= hi.z();
  }
  bool on_face(int x, int y, int z) const {
    return x == lo.x() || y == lo.y() || z == lo.z() || x == hi.x() || y == hi.y() || z == hi.z();
  }
};

/// The part of the volume the segmentation works in (about the seed), as float arrays.
struct Crop {
  int nx = 0, ny = 0, nz = 0;
  Eigen::Vector3i offset;  // crop voxel (0,0,0) in the volume
  std::vector<float> value, weight;  // grey level; imaged fraction (1 pasted or hole-filled, 0 empty)
  std::vector<std::uint8_t> imaged;  // after smoothing: the weight reached min_coverage
  std::size_t idx(int x, int y, int z) const { return (std::size_t(z) * ny + y) * nx + x; }
  bool inside(int x, int y, int z) const { return x >= 0 && y >= 0 && z >= 0 && x < nx && y < ny && z < nz; }
};

constexpr std::array<std::array<int, 3>, 6> kFaces{{{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}}};

void median_filter(Crop& c, int r) {
  if (r <= 0) return;
  std::vector<float> out = c.value;
  std::vector<float> buf;
  for (int z = 0; z < c.nz; ++z)
    for (int y = 0; y < c.ny; ++y)
      for (int x = 0; x < c.nx; ++x) {
        if (c.weight[c.idx(x, y, z)] == 0) continue;
        buf.clear();
        for (int dz = -r; dz <= r; ++dz)
          for (int dy = -r; dy <= r; ++dy)
            for (int dx = -r; dx <= r; ++dx) {
              const int X = x + dx, Y = y + dy, Z = z + dz;
              if (c.inside(X, Y, Z) && c.weight[c.idx(X, Y, Z)] > 0) buf.push_back(c.value[c.idx(X, Y, Z)]);
            }
        std::nth_element(buf.begin(), buf.begin() + long(buf.size() / 2), buf.end());
        out[c.idx(x, y, z)] = buf[buf.size() / 2];
      }
  c.value = std::move(out);
}

/// Separable Gaussian of an nx x ny x nz array (the kernel renormalised at the array's ends).
void gaussian(std::vector<float>& a, int nx, int ny, int nz, double sigma_vox) {
  if (sigma_vox <= 0) return;
  const int r = std::max(1, int(std::ceil(3 * sigma_vox)));
  std::vector<float> k(std::size_t(2 * r + 1));
  for (int i = -r; i <= r; ++i) k[std::size_t(i + r)] = float(std::exp(-0.5 * i * i / (sigma_vox * sigma_vox)));
  const std::array<int, 3> n{nx, ny, nz};
  const std::array<std::size_t, 3> stride{1, std::size_t(nx), std::size_t(nx) * ny};
  std::vector<float> line, out;
  for (int axis = 0; axis < 3; ++axis) {
    const int len = n[axis];
    line.resize(std::size_t(len));
    out.resize(std::size_t(len));
    const int a1 = (axis + 1) % 3, a2 = (axis + 2) % 3;
    for (int j = 0; j < n[a2]; ++j)
      for (int i = 0; i < n[a1]; ++i) {
        const std::size_t base = std::size_t(i) * stride[a1] + std::size_t(j) * stride[a2];
        for (int t = 0; t < len; ++t) line[std::size_t(t)] = a[base + std::size_t(t) * stride[axis]];
        for (int t = 0; t < len; ++t) {  // the kernel renormalised where the array ends
          float s = 0, w = 0;
          for (int q = std::max(0, t - r); q <= std::min(len - 1, t + r); ++q)
            s += k[std::size_t(q - t + r)] * line[std::size_t(q)], w += k[std::size_t(q - t + r)];
          out[std::size_t(t)] = s / w;
        }
        for (int t = 0; t < len; ++t) a[base + std::size_t(t) * stride[axis]] = out[std::size_t(t)];
      }
  }
}

/// Normalised convolution: the Gaussian of the imaged values over the Gaussian of the imaged
/// fraction (holes take their neighbours' values, borders are not darkened by the empty outside).
void smooth_imaged(Crop& c, double sigma_vox, double min_coverage) {
  std::vector<float> num(c.value.size()), den = c.weight;
  for (std::size_t i = 0; i < num.size(); ++i) num[i] = c.value[i] * c.weight[i];
  gaussian(num, c.nx, c.ny, c.nz, sigma_vox);
  gaussian(den, c.nx, c.ny, c.nz, sigma_vox);
  c.imaged.assign(c.value.size(), 0);
  for (std::size_t i = 0; i < num.size(); ++i) {
    if (den[i] > 0) c.value[i] = num[i] / den[i];
    c.imaged[i] = den[i] >= min_coverage - 1e-6;
  }
}

/// Otsu's threshold of the imaged voxels of a box (grey levels 0..255).
double otsu(const Crop& c, const Box& b) {
  std::array<double, 256> h{};
  double n = 0;
  for (int z = b.lo.z(); z <= b.hi.z(); ++z)
    for (int y = b.lo.y(); y <= b.hi.y(); ++y)
      for (int x = b.lo.x(); x <= b.hi.x(); ++x)
        if (c.imaged[c.idx(x, y, z)]) h[std::size_t(std::clamp(std::lround(c.value[c.idx(x, y, z)]), 0L, 255L))] += 1, n += 1;
  if (n == 0) return 128;
  double sum = 0;
  for (int i = 0; i < 256; ++i) sum += i * h[std::size_t(i)];
  double w0 = 0, sum0 = 0, best = -1, t = 128;
  for (int i = 0; i < 256; ++i) {
    w0 += h[std::size_t(i)];
    sum0 += i * h[std::size_t(i)];
    if (w0 == 0 || w0 == n) continue;
    const double m0 = sum0 / w0, m1 = (sum - sum0) / (n - w0);
    const double between = w0 * (n - w0) * (m0 - m1) * (m0 - m1);
    if (between > best) best = between, t = i + 0.5;
  }
  return t;
}

/// 6-connected flood fill of `pass` voxels of box `b` from the passing ones of `seeds`.
std::vector<std::uint8_t> flood(const Crop& c, const Box& b, std::deque<Eigen::Vector3i> seeds,
                                const std::function<bool(std::size_t)>& pass) {
  std::vector<std::uint8_t> m(c.value.size(), 0);
  std::deque<Eigen::Vector3i> q;
  for (const auto& s : seeds)
    if (const std::size_t k = c.idx(s.x(), s.y(), s.z()); !m[k] && pass(k)) m[k] = 1, q.push_back(s);
  while (!q.empty()) {
    const Eigen::Vector3i p = q.front();
    q.pop_front();
    for (const auto& d : kFaces) {
      const int X = p.x() + d[0], Y = p.y() + d[1], Z = p.z() + d[2];
      if (!b.contains(X, Y, Z)) continue;
      const std::size_t k = c.idx(X, Y, Z);
      if (m[k] || !pass(k)) continue;
      m[k] = 1;
      q.emplace_back(X, Y, Z);
    }
  }
  return m;
}

/// Erosion (dilate = false) or dilation by one 6-neighbour step inside box b.
std::vector<std::uint8_t> morph_step(const Crop& c, const Box& b, const std::vector<std::uint8_t>& m, bool dilate) {
  std::vector<std::uint8_t> out = m;
  for (int z = b.lo.z(); z <= b.hi.z(); ++z)
    for (int y = b.lo.y(); y <= b.hi.y(); ++y)
      for (int x = b.lo.x(); x <= b.hi.x(); ++x) {
        const std::size_t k = c.idx(x, y, z);
        if (bool(m[k]) == dilate) continue;  // erosion only removes set voxels, dilation only adds
        for (const auto& d : kFaces) {
          const int X = x + d[0], Y = y + d[1], Z = z + d[2];
          const bool set = b.contains(X, Y, Z) && m[c.idx(X, Y, Z)];
          if (dilate ? set : !set) {
            out[k] = dilate ? 1 : 0;
            break;
          }
        }
      }
  return out;
}

/// Opening by r steps that keeps the eroded component nearest the seed (thin bridges to
/// neighbouring speckle or tissue detach); the region itself if erosion leaves nothing.
std::vector<std::uint8_t> open_region(const Crop& c, const Box& b, const std::vector<std::uint8_t>& region,
                                      const Eigen::Vector3i& seed, int r) {
  if (r <= 0) return region;
  std::vector<std::uint8_t> e = region;
  for (int i = 0; i < r; ++i) e = morph_step(c, b, e, false);
  Eigen::Vector3i start(-1, -1, -1);
  long best = std::numeric_limits<long>::max();
  for (int z = b.lo.z(); z <= b.hi.z(); ++z)
    for (int y = b.lo.y(); y <= b.hi.y(); ++y)
      for (int x = b.lo.x(); x <= b.hi.x(); ++x)
        if (e[c.idx(x, y, z)]) {
          const long d = long(x - seed.x()) * (x - seed.x()) + long(y - seed.y()) * (y - seed.y()) + long(z - seed.z()) * (z - seed.z());
          if (d < best) best = d, start = {x, y, z};
        }
  if (start.x() < 0) return region;
  std::vector<std::uint8_t> kept = flood(c, b, {start}, [&](std::size_t k) { return e[k] != 0; });
  for (int i = 0; i < r; ++i) kept = morph_step(c, b, kept, true);
  for (std::size_t k = 0; k < kept.size(); ++k) kept[k] = kept[k] && region[k];
  return kept;
}

/// Fills the region's cavities: everything in box b not reachable from b's faces through
/// non-region voxels.
void fill_cavities(const Crop& c, const Box& b, std::vector<std::uint8_t>& region) {
  std::deque<Eigen::Vector3i> faces;
  for (int z = b.lo.z(); z <= b.hi.z(); ++z)
    for (int y = b.lo.y(); y <= b.hi.y(); ++y)
      for (int x = b.lo.x(); x <= b.hi.x(); ++x)
        if (b.on_face(x, y, z)) faces.emplace_back(x, y, z);
  const std::vector<std::uint8_t> outside = flood(c, b, std::move(faces), [&](std::size_t k) { return region[k] == 0; });
  for (int z = b.lo.z(); z <= b.hi.z(); ++z)
    for (int y = b.lo.y(); y <= b.hi.y(); ++y)
      for (int x = b.lo.x(); x <= b.hi.x(); ++x)
        if (!outside[c.idx(x, y, z)]) region[c.idx(x, y, z)] = 1;
}

const char* failure_name(VolumeSegmentation::Failure f) {
  switch (f) {
    case VolumeSegmentation::Failure::none: return "none";
    case VolumeSegmentation::Failure::volume_border: return "volume_border";
    case VolumeSegmentation::Failure::imaged_border: return "imaged_border";
    case VolumeSegmentation::Failure::size_bound: return "size_bound";
    case VolumeSegmentation::Failure::no_contrast: return "no_contrast";
    case VolumeSegmentation::Failure::too_small: return "too_small";
    case VolumeSegmentation::Failure::seed_off_region: return "seed_off_region";
  }
  return "?";
}

}  // namespace

VolumeSegmentation segment_volume(const ultrasound::Volume& v, const Eigen::Vector3i& seed_voxel,
                                  const VolumeSegmentOptions& opt, const ProgressFn& progress) {
  opt.validate();
  if (v.nx < 1 || v.ny < 1 || v.nz < 1 || v.voxels.size() != std::size_t(v.nx) * v.ny * v.nz ||
      v.filled.size() != v.voxels.size())
    throw InvalidArgument("volume", "is empty or its voxel arrays do not match its size");
  const Eigen::Vector3i n(v.nx, v.ny, v.nz);
  for (int a = 0; a < 3; ++a)
    if (seed_voxel[a] < 0 || seed_voxel[a] >= n[a])
      throw InvalidArgument("seed", fmt::format("voxel ({}, {}, {}) lies outside the {} x {} x {} volume", seed_voxel.x(),
                                                seed_voxel.y(), seed_voxel.z(), v.nx, v.ny, v.nz));
  const double sp = v.spacing_mm;
  VolumeSegmentation r;
  r.seed_voxel = seed_voxel;

  // The crop: the seed +- max_diameter_mm (a region reaching its faces is too large anyway).
  const int half = int(std::ceil(opt.max_diameter_mm / sp)) + 2;
  Crop c;
  Eigen::Vector3i hi;
  for (int a = 0; a < 3; ++a) c.offset[a] = std::max(0, seed_voxel[a] - half), hi[a] = std::min(n[a] - 1, seed_voxel[a] + half);
  c.nx = hi.x() - c.offset.x() + 1, c.ny = hi.y() - c.offset.y() + 1, c.nz = hi.z() - c.offset.z() + 1;
  const double crop_voxels = double(c.nx) * c.ny * c.nz;
  if (crop_voxels > double(1 << 26))
    throw InvalidArgument("max_diameter_mm", fmt::format("{} mm at {} mm voxels needs {:.0f} voxels about the seed (limit 2^26): "
                                                         "a smaller bound or a coarser volume",
                                                         opt.max_diameter_mm, sp, crop_voxels));
  c.value.resize(std::size_t(crop_voxels));
  c.weight.resize(c.value.size());
  std::vector<std::uint8_t> unfilled(c.value.size());
  for (int z = 0; z < c.nz; ++z)
    for (int y = 0; y < c.ny; ++y)
      for (int x = 0; x < c.nx; ++x) {
        const std::size_t k = (std::size_t(z + c.offset.z()) * v.ny + std::size_t(y + c.offset.y())) * v.nx + std::size_t(x + c.offset.x());
        c.value[c.idx(x, y, z)] = v.voxels[k];
        c.weight[c.idx(x, y, z)] = v.filled[k] ? 1.0f : 0.0f;
        unfilled[c.idx(x, y, z)] = v.filled[k] == 0;
      }

  // 1. Speckle: median over imaged voxels, then the normalised Gaussian (fills small holes).
  report(progress, 0, 5);
  median_filter(c, opt.median_vox);
  smooth_imaged(c, opt.smooth_sigma_mm / sp, opt.min_coverage);
  report(progress, 1, 5);
  const Eigen::Vector3i seed0 = seed_voxel - c.offset;
  if (!c.imaged[c.idx(seed0.x(), seed0.y(), seed0.z())])
    throw InvalidArgument("seed", fmt::format("voxel ({}, {}, {}) at ({:.2f}, {:.2f}, {:.2f}) mm is not in the imaged part of the "
                                              "volume (no frame covers it)",
                                              seed_voxel.x(), seed_voxel.y(), seed_voxel.z(), v.centre_of(seed_voxel.x(), seed_voxel.y(), seed_voxel.z()).x(),
                                              v.centre_of(seed_voxel.x(), seed_voxel.y(), seed_voxel.z()).y(),
                                              v.centre_of(seed_voxel.x(), seed_voxel.y(), seed_voxel.z()).z()));
  auto fail = [&](VolumeSegmentation::Failure f, std::string why) {
    r.found = false, r.failure = f, r.message = std::move(why);
    return false;
  };

  // 2. Threshold and region in a window that grows until the region closes inside it; the
  // threshold `extra` grey levels stricter than Otsu's (toward the inclusion).
  const Box crop{Eigen::Vector3i::Zero(), Eigen::Vector3i(c.nx - 1, c.ny - 1, c.nz - 1)};
  const int max_half = int(std::ceil(opt.max_diameter_mm / sp));
  std::vector<std::uint8_t> region;
  Box win;
  Eigen::Vector3i seed = seed0, lo, top;
  auto attempt = [&](double extra) -> bool {
  r.voxels = r.unfilled_voxels = 0;
  int wh = std::max(2, int(std::lround(opt.window_mm / 2 / sp)));
  for (;;) {
    wh = std::min(wh, max_half);
    win = {(seed0.array() - wh).max(0).matrix(), (seed0.array() + wh).min(crop.hi.array()).matrix()};
    const double t = otsu(c, win);
    const float s0 = c.value[c.idx(seed0.x(), seed0.y(), seed0.z())];
    r.bright = opt.polarity == VolumeSegmentOptions::Polarity::bright ||
               (opt.polarity == VolumeSegmentOptions::Polarity::automatic && s0 > t);
    r.threshold = r.bright ? t + opt.threshold_offset + extra : t - opt.threshold_offset - extra;
    r.window_mm = (2 * wh + 1) * sp;
    const double th = r.threshold;
    const bool bright = r.bright;
    auto pass = [&](std::size_t k) { return c.imaged[k] && (bright ? c.value[k] > th : c.value[k] < th); };
    // A seed on a speckle spot of the other side moves to the nearest voxel of its side.
    seed = seed0;
    if (!pass(c.idx(seed.x(), seed.y(), seed.z()))) {
      const int s = int(std::ceil(opt.seed_search_mm / sp));
      long best = std::numeric_limits<long>::max();
      for (int dz = -s; dz <= s; ++dz)
        for (int dy = -s; dy <= s; ++dy)
          for (int dx = -s; dx <= s; ++dx) {
            const Eigen::Vector3i q = seed0 + Eigen::Vector3i(dx, dy, dz);
            const long d = long(dx) * dx + long(dy) * dy + long(dz) * dz;
            if (win.contains(q.x(), q.y(), q.z()) && d < best && pass(c.idx(q.x(), q.y(), q.z()))) best = d, seed = q;
          }
      if (best == std::numeric_limits<long>::max())
        return fail(VolumeSegmentation::Failure::seed_off_region,
                    fmt::format("the seed's grey level {:.0f} (smoothed) is on the background's side of the threshold "
                                "{:.0f} within {} mm: it is not in a {} inclusion (--polarity auto?)",
                                s0, th, opt.seed_search_mm, bright ? "bright" : "dark"));
    }
    region = open_region(c, win, flood(c, win, {seed}, pass), seed, int(std::lround(opt.open_mm / sp)));
    bool at_volume_border = false, at_imaged_border = false, at_window = false;
    for (int z = win.lo.z(); z <= win.hi.z(); ++z)
      for (int y = win.lo.y(); y <= win.hi.y(); ++y)
        for (int x = win.lo.x(); x <= win.hi.x(); ++x) {
          if (!region[c.idx(x, y, z)]) continue;
          const Eigen::Vector3i g = Eigen::Vector3i(x, y, z) + c.offset;
          if ((g.array() == 0).any() || (g.array() == n.array() - 1).any()) at_volume_border = true;
          if (win.on_face(x, y, z)) at_window = true;
          for (const auto& d : kFaces) {
            const int X = x + d[0], Y = y + d[1], Z = z + d[2];
            if (c.inside(X, Y, Z) && !c.imaged[c.idx(X, Y, Z)]) at_imaged_border = true;
          }
        }
    if (at_volume_border)
      return fail(VolumeSegmentation::Failure::volume_border,
                  fmt::format("the region leaks: it reaches the border of the volume (threshold {:.0f}, {} inclusion, "
                              "window {:.1f} mm); the seed is not in an inclusion the sweep covers whole",
                              th, bright ? "bright" : "dark", r.window_mm));
    if (at_imaged_border)
      return fail(VolumeSegmentation::Failure::imaged_border,
                  fmt::format("the region leaks: it reaches the edge of the imaged part of the volume (threshold {:.0f}, "
                              "{} inclusion, window {:.1f} mm); the sweep does not cover the inclusion whole, or the "
                              "seed is not in one",
                              th, bright ? "bright" : "dark", r.window_mm));
    if (!at_window) break;
    if (wh >= max_half)
      return fail(VolumeSegmentation::Failure::size_bound,
                  fmt::format("the region leaks: it spreads beyond {:.0f} mm about the seed (max_diameter_mm; threshold "
                              "{:.0f}, {} inclusion)",
                              opt.max_diameter_mm, th, bright ? "bright" : "dark"));
    wh = int(std::ceil(wh * 1.5));
  }

  // 3. Cavities, size and contrast.
  fill_cavities(c, win, region);
  lo = Eigen::Vector3i::Constant(std::numeric_limits<int>::max()), top = -lo;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (int z = win.lo.z(); z <= win.hi.z(); ++z)
    for (int y = win.lo.y(); y <= win.hi.y(); ++y)
      for (int x = win.lo.x(); x <= win.hi.x(); ++x)
        if (region[c.idx(x, y, z)]) {
          ++r.voxels;
          r.unfilled_voxels += unfilled[c.idx(x, y, z)];
          const Eigen::Vector3i p(x, y, z);
          lo = lo.cwiseMin(p), top = top.cwiseMax(p);
          sum += v.centre_of(x + c.offset.x(), y + c.offset.y(), z + c.offset.z());
        }
  r.seed_voxel = seed + c.offset;
  r.voxel_volume_mm3 = double(r.voxels) * sp * sp * sp;
  r.voxel_centroid_mm = sum / double(std::max<std::size_t>(r.voxels, 1));
  r.extent_mm = (top - lo).cast<double>().array() * sp + sp;
  if (r.extent_mm.maxCoeff() > opt.max_diameter_mm)
    return fail(VolumeSegmentation::Failure::size_bound,
                fmt::format("the region leaks: it is {:.1f} x {:.1f} x {:.1f} mm, more than max_diameter_mm {:.0f}", r.extent_mm.x(),
                            r.extent_mm.y(), r.extent_mm.z(), opt.max_diameter_mm));
  if (r.voxel_volume_mm3 < opt.min_volume_mm3)
    return fail(VolumeSegmentation::Failure::too_small,
                fmt::format("the region is {:.1f} mm^3 ({} voxels), less than min_volume_mm3 {}: speckle, not an inclusion",
                            r.voxel_volume_mm3, r.voxels, opt.min_volume_mm3));
  {
    const Box shell_box{(win.lo.array() - 3).max(0).matrix(), (win.hi.array() + 3).min(crop.hi.array()).matrix()};
    std::vector<std::uint8_t> grown = region;
    for (int i = 0, steps = std::max(1, int(std::lround(1.0 / sp))); i < steps; ++i) grown = morph_step(c, shell_box, grown, true);
    double si = 0, si2 = 0, ni = 0, so = 0, so2 = 0, no = 0;
    for (int z = shell_box.lo.z(); z <= shell_box.hi.z(); ++z)
      for (int y = shell_box.lo.y(); y <= shell_box.hi.y(); ++y)
        for (int x = shell_box.lo.x(); x <= shell_box.hi.x(); ++x) {
          const std::size_t k = c.idx(x, y, z);
          if (!c.imaged[k]) continue;
          const double s = c.value[k];
          if (region[k]) si += s, si2 += s * s, ni += 1;
          else if (grown[k]) so += s, so2 += s * s, no += 1;
        }
    const double mi = si / std::max(ni, 1.0), mo = so / std::max(no, 1.0);
    const double vi = std::max(0.0, si2 / std::max(ni, 1.0) - mi * mi), vo = std::max(0.0, so2 / std::max(no, 1.0) - mo * mo);
    r.contrast = mi - mo;
    r.cnr = std::abs(r.contrast) / std::max(std::sqrt(0.5 * (vi + vo)), 1e-6);
    if (r.cnr < opt.min_cnr)
      return fail(VolumeSegmentation::Failure::no_contrast,
                  fmt::format("the region's contrast with its 1 mm shell is {:.1f} grey levels, CNR {:.2f} < min_cnr {}: "
                              "not an inclusion",
                              r.contrast, r.cnr, opt.min_cnr));
  }
  return true;
  };
  // A region that leaks at Otsu's threshold (through speckle bridges of a low-contrast inclusion)
  // is tried again at stricter thresholds, in steps, up to `max_extra_threshold`; the first that
  // closes and passes the checks is the inclusion. Else the failure at Otsu's threshold is returned.
  VolumeSegmentation first;
  bool ok = false;
  for (double extra = 0; extra <= opt.max_extra_threshold + 1e-9; extra += opt.threshold_step) {
    if ((ok = attempt(extra))) break;
    if (extra == 0) first = r;
    if (r.failure == VolumeSegmentation::Failure::seed_off_region) break;  // stricter only moves further off
  }
  report(progress, 2, 5);
  if (!ok) {
    const std::string later = r.message;
    r = first;
    if (opt.max_extra_threshold > 0 && later != r.message)
      r.message += fmt::format("; up to {} grey levels stricter: {}", opt.max_extra_threshold, later);
    report(progress, 5, 5);
    return r;
  }

  report(progress, 3, 5);

  // 4. The boundary: iso-surface 0.5 of the region's indicator, lightly smoothed (sub-voxel).
  detail::GridField field;
  const int pad = 3;
  field.nx = top.x() - lo.x() + 1 + 2 * pad, field.ny = top.y() - lo.y() + 1 + 2 * pad, field.nz = top.z() - lo.z() + 1 + 2 * pad;
  field.spacing_mm = sp;
  const Eigen::Vector3i f0 = lo + c.offset - Eigen::Vector3i::Constant(pad);  // volume voxel of field (0,0,0)
  field.origin_mm = v.origin_mm + sp * f0.cast<double>();
  field.values.assign(std::size_t(field.nx) * field.ny * field.nz, 0.0f);
  for (int z = lo.z(); z <= top.z(); ++z)
    for (int y = lo.y(); y <= top.y(); ++y)
      for (int x = lo.x(); x <= top.x(); ++x)
        if (region[c.idx(x, y, z)])
          field.values[(std::size_t(z - lo.z() + pad) * field.ny + std::size_t(y - lo.y() + pad)) * field.nx + std::size_t(x - lo.x() + pad)] = 1.0f;
  gaussian(field.values, field.nx, field.ny, field.nz, 0.6);
  // Mesh_3 starts from a point well inside: the field's maximum nearest the centroid.
  std::size_t best = 0;
  double best_key = -1e300;
  for (int z = 0; z < field.nz; ++z)
    for (int y = 0; y < field.ny; ++y)
      for (int x = 0; x < field.nx; ++x) {
        const std::size_t k = (std::size_t(z) * field.ny + y) * field.nx + x;
        const Eigen::Vector3d p = field.origin_mm + sp * Eigen::Vector3d(x, y, z);
        const double key = field.values[k] - 1e-3 * (p - r.voxel_centroid_mm).norm() / sp;
        if (key > best_key) best_key = key, best = k;
      }
  const Eigen::Vector3d inside = field.origin_mm + sp * Eigen::Vector3d(double(best % std::size_t(field.nx)),
                                                                       double((best / std::size_t(field.nx)) % std::size_t(field.ny)),
                                                                       double(best / (std::size_t(field.nx) * field.ny)));
  const double facet = opt.facet_size_mm > 0 ? opt.facet_size_mm : 1.5 * sp;
  const double dist = opt.facet_distance_mm > 0 ? opt.facet_distance_mm : sp / 4;
  r.mesh = repair(detail::isosurface(field, 0.5, inside, facet, dist));
  report(progress, 4, 5);
  if (r.mesh.empty()) {
    fail(VolumeSegmentation::Failure::too_small, "the iso-surface has no triangles");
    return r;
  }
  r.properties = analyse(r.mesh);
  r.found = true;
  r.message = fmt::format("{} region of {} voxels ({} interpolated in holes), threshold {:.0f}, CNR {:.2f}",
                          r.bright ? "bright" : "dark", r.voxels, r.unfilled_voxels, r.threshold, r.cnr);
  report(progress, 5, 5);
  return r;
}

std::string to_json(const VolumeSegmentation& r) {
  auto vec = [](const Eigen::Vector3d& p) { return nlohmann::json::array({p.x(), p.y(), p.z()}); };
  nlohmann::json j;
  j["found"] = r.found;
  j["failure"] = failure_name(r.failure);
  j["message"] = r.message;
  j["seed_voxel"] = {r.seed_voxel.x(), r.seed_voxel.y(), r.seed_voxel.z()};
  j["polarity"] = r.bright ? "bright" : "dark";
  j["threshold"] = r.threshold;
  j["window_mm"] = r.window_mm;
  j["voxels"] = r.voxels;
  j["unfilled_voxels"] = r.unfilled_voxels;
  j["voxel_volume_mm3"] = r.voxel_volume_mm3;
  j["voxel_centroid_mm"] = vec(r.voxel_centroid_mm);
  j["extent_mm"] = vec(r.extent_mm);
  j["contrast"] = r.contrast;
  j["cnr"] = r.cnr;
  if (r.found) {
    const auto& p = r.properties;
    const bool closed = p.closed && !p.self_intersecting && p.volume_mm3 > 0;
    j["closed"] = closed;
    j["triangles"] = p.triangles;
    j["volume_mm3"] = closed ? nlohmann::json(p.volume_mm3) : nlohmann::json();
    j["diameter_mm"] = closed ? nlohmann::json(p.equivalent_diameter_mm) : nlohmann::json();
    j["centroid_mm"] = vec(p.centroid);
    j["extents_mm"] = vec(p.extents_mm);
  }
  return j.dump(2);
}

}  // namespace mcscan::reconstruction
