#include "stl_binary.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <unordered_map>

namespace mcscan::reconstruction::detail {
namespace {

bool has_stl_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return ext == ".stl";
}

std::uint32_t u32_at(const std::string& bytes, std::size_t at) {
  std::uint32_t v = 0;
  std::memcpy(&v, bytes.data() + at, sizeof v);
  return v;
}

// A position's bits, -0 as +0 (assimp's std::hash<float> and its comparison take them as one).
struct Key {
  std::uint32_t x, y, z;
  bool operator==(const Key&) const = default;
};
struct KeyHash {
  std::size_t operator()(const Key& k) const {
    return std::size_t(k.x) * 0x9E3779B97F4A7C15ull ^ std::size_t(k.y) * 0xC2B2AE3D27D4EB4Full ^ std::size_t(k.z);
  }
};
std::uint32_t bits(float f) {
  if (f == 0.0f) f = 0.0f;
  std::uint32_t b = 0;
  std::memcpy(&b, &f, sizeof b);
  return b;
}

// assimp's JoinIdenticalVertices also merges distinct positions closer than 1e-5 that share a
// hash bucket: whether any two distinct vertices are within twice that (a grid of that cell size:
// such a pair lies in neighbouring cells).
bool has_near_duplicates(const std::vector<Eigen::Vector3d>& v) {
  constexpr double kNear = 2e-5;
  struct Cell {
    std::int64_t x, y, z;
    bool operator==(const Cell&) const = default;
  };
  struct CellHash {
    std::size_t operator()(const Cell& c) const {
      return std::size_t(c.x) * 73856093u ^ std::size_t(c.y) * 19349663u ^ std::size_t(c.z) * 83492791u;
    }
  };
  std::unordered_map<Cell, std::vector<std::size_t>, CellHash> grid;
  grid.reserve(v.size());
  auto cell = [](double x) { return std::int64_t(std::floor(x / kNear)); };
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (v[i].cwiseAbs().maxCoeff() > 1e12) return true;  // beyond the grid's integers: assimp decides
    const Cell c{cell(v[i].x()), cell(v[i].y()), cell(v[i].z())};
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          const auto it = grid.find(Cell{c.x + dx, c.y + dy, c.z + dz});
          if (it == grid.end()) continue;
          for (const std::size_t j : it->second)
            if ((v[j] - v[i]).squaredNorm() <= kNear * kNear) return true;
        }
    grid[c].push_back(i);
  }
  return false;
}

}  // namespace

std::optional<Mesh> read_binary_stl(const std::string& path) {
  if (!has_stl_extension(path)) return std::nullopt;
  std::ifstream in(path, std::ios::binary);
  if (!in) return std::nullopt;
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // 80-byte header, facet count, 50 bytes a facet (normal, 3 corners, attribute): assimp's test.
  if (bytes.size() < 84) return std::nullopt;
  const std::uint64_t facets = u32_at(bytes, 80);
  if (facets == 0 || 84 + 50 * facets != bytes.size()) return std::nullopt;

  Mesh mesh;
  mesh.triangles.reserve(facets);
  mesh.vertices.reserve(facets / 2 + 3);
  std::unordered_map<Key, int, KeyHash> index;
  index.reserve(facets);
  for (std::size_t f = 0; f < facets; ++f) {
    std::array<int, 3> t{};
    for (std::size_t k = 0; k < 3; ++k) {
      float p[3];
      std::memcpy(p, bytes.data() + 84 + 50 * f + 12 * (k + 1), sizeof p);
      if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) return std::nullopt;
      const auto [it, added] = index.try_emplace(Key{bits(p[0]), bits(p[1]), bits(p[2])}, int(mesh.vertices.size()));
      if (added) mesh.vertices.emplace_back(p[0], p[1], p[2]);
      t[k] = it->second;
    }
    mesh.triangles.push_back(t);
  }
  if (has_near_duplicates(mesh.vertices)) return std::nullopt;
  return mesh;
}

}  // namespace mcscan::reconstruction::detail
