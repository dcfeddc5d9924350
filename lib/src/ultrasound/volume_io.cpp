// Volumes to MetaIO (.mha/.mhd as PLUS writes them) and NRRD (RAS, for Slicer).
#include <spdlog/fmt/fmt.h>
#include <zlib.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/ultrasound/volume.h"

namespace mcscan::ultrasound {
namespace fs = std::filesystem;
namespace {

// zlib (window_bits 15) or gzip (31) stream of `data`.
std::string deflate_all(const std::vector<std::uint8_t>& data, int window_bits) {
  z_stream zs{};
  if (deflateInit2(&zs, Z_BEST_SPEED, Z_DEFLATED, window_bits, 8, Z_DEFAULT_STRATEGY) != Z_OK) throw InvariantError("deflateInit2 failed");
  std::string out(deflateBound(&zs, uLong(data.size())) + 64, '\0');
  zs.next_in = const_cast<Bytef*>(data.data());
  zs.avail_in = uInt(data.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = uInt(out.size());
  const int ret = deflate(&zs, Z_FINISH);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  if (ret != Z_STREAM_END) throw InvariantError("deflate did not finish");
  return out;
}

void inflate_all(const std::string& in, std::vector<std::uint8_t>& out, const std::string& path) {
  z_stream zs{};
  if (inflateInit2(&zs, 15 + 32) != Z_OK) throw InvariantError("inflateInit2 failed");  // zlib or gzip
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  zs.avail_in = uInt(in.size());
  zs.next_out = out.data();
  zs.avail_out = uInt(out.size());
  const int ret = inflate(&zs, Z_FINISH);
  const auto produced = zs.total_out;
  inflateEnd(&zs);
  if (ret != Z_STREAM_END || produced != out.size())
    throw FileError(path, fmt::format("compressed voxel data decodes to {} bytes, the header needs {}", produced, out.size()));
}

void write_binary_atomic(const std::string& path, const std::string& header, const std::string& data) {
  const std::string tmp = io::temporary_path_for(path);
  {
    std::ofstream out(tmp, std::ios::binary);
    out << header;
    out.write(data.data(), std::streamsize(data.size()));
    out.flush();
    if (!out) {
      std::error_code ec;
      fs::remove(tmp, ec);
      throw FileError(path, "write failed (disk full?)");
    }
  }
  io::commit_temporary(tmp, path);
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

Volume read_nrrd(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot open");
  std::string line, encoding = "raw";
  std::getline(in, line);
  if (line.rfind("NRRD", 0) != 0) throw FileError(path, "not a NRRD file (no NRRD magic)");
  Volume v;
  bool have_sizes = false;
  while (std::getline(in, line) && !line.empty() && line != "\r") {
    if (line[0] == '#') continue;
    const auto colon = line.find(": ");
    if (colon == std::string::npos) continue;
    const std::string key = line.substr(0, colon), value = line.substr(colon + 2);
    std::string cleaned = value;
    for (char& c : cleaned)
      if (c == '(' || c == ')' || c == ',') c = ' ';
    std::istringstream vs(cleaned);
    if (key == "type" && value != "unsigned char" && value != "uchar" && value != "uint8")
      throw FileError(path, "type: only unsigned char volumes are read, got '" + value + "'");
    if (key == "dimension" && value != "3") throw FileError(path, "dimension: expected 3, got " + value);
    if (key == "sizes") have_sizes = bool(vs >> v.nx >> v.ny >> v.nz);
    if (key == "encoding") encoding = value;
    if (key == "space origin") vs >> v.origin_mm.x() >> v.origin_mm.y() >> v.origin_mm.z();
    if (key == "space directions") {
      double d[9] = {};
      for (double& x : d) vs >> x;
      v.spacing_mm = d[0];
      if (!(d[0] > 0) || d[1] != 0 || d[2] != 0 || d[3] != 0 || d[4] != d[0] || d[5] != 0 || d[6] != 0 || d[7] != 0 || d[8] != d[0])
        throw FileError(path, "space directions: only axis-aligned isotropic grids are read, got '" + value + "'");
    }
  }
  if (!have_sizes || v.nx <= 0 || v.ny <= 0 || v.nz <= 0) throw FileError(path, "sizes: missing or not positive");
  std::ostringstream rest;
  rest << in.rdbuf();
  const std::string data = rest.str();
  v.voxels.assign(std::size_t(v.nx) * v.ny * v.nz, 0);
  if (encoding == "raw") {
    if (data.size() != v.voxels.size()) throw FileError(path, fmt::format("raw data has {} bytes, sizes need {}", data.size(), v.voxels.size()));
    std::memcpy(v.voxels.data(), data.data(), data.size());
  } else if (encoding == "gzip" || encoding == "gz") {
    inflate_all(data, v.voxels, path);
  } else {
    throw FileError(path, "encoding: '" + encoding + "' is not supported (raw, gzip)");
  }
  return v;
}

}  // namespace

void write_volume(const std::string& path, const Volume& v) {
  if (v.nx <= 0 || v.ny <= 0 || v.nz <= 0 || v.voxels.size() != std::size_t(v.nx) * v.ny * v.nz)
    throw InvalidArgument("volume", "empty or inconsistent grid");
  const auto o = v.origin_mm;
  if (ends_with(path, ".nrrd")) {
    const std::string data = deflate_all(v.voxels, 15 + 16);
    const std::string header = fmt::format(
        "NRRD0004\n# mcscan reconstruct-volume: the output frame read as RAS (docs/ultrasound.md)\n"
        "type: unsigned char\ndimension: 3\nspace: right-anterior-superior\nsizes: {} {} {}\n"
        "space directions: ({},0,0) (0,{},0) (0,0,{})\nkinds: domain domain domain\nendian: little\n"
        "encoding: gzip\nspace origin: ({},{},{})\n\n",
        v.nx, v.ny, v.nz, v.spacing_mm, v.spacing_mm, v.spacing_mm, o.x(), o.y(), o.z());
    write_binary_atomic(path, header, data);
    return;
  }
  if (!ends_with(path, ".mha"))
    throw InvalidArgument("path", "'" + path + "': expected .mha or .nrrd");
  const std::string data = deflate_all(v.voxels, 15);
  const std::string header = fmt::format(
      "ObjectType = Image\nNDims = 3\nAnatomicalOrientation = RAI\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
      "CenterOfRotation = 0 0 0\nCompressedData = True\nCompressedDataSize = {}\nDimSize = {} {} {}\n"
      "ElementNumberOfChannels = 1\nElementSpacing = {} {} {}\nElementType = MET_UCHAR\nKinds = domain domain domain\n"
      "Offset = {} {} {}\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nElementDataFile = LOCAL\n",
      data.size(), v.nx, v.ny, v.nz, v.spacing_mm, v.spacing_mm, v.spacing_mm, o.x(), o.y(), o.z());
  write_binary_atomic(path, header, data);
}

namespace {

/// Files keep no mask of what was imaged: a non-zero voxel counts as pasted (0 is PLUS's empty voxel).
Volume with_filled_mask(Volume v) {
  v.filled.resize(v.voxels.size());
  for (std::size_t k = 0; k < v.voxels.size(); ++k) v.filled[k] = v.voxels[k] ? 1 : 0;
  return v;
}

}  // namespace

Volume read_volume(const std::string& path) {
  if (!fs::is_regular_file(path)) throw FileError(path, "no such volume file");
  if (ends_with(path, ".nrrd")) return with_filled_mask(read_nrrd(path));
  // A MetaIO volume has the layout of a sequence: slices are frames.
  const Sequence s = read_sequence(path);
  Volume v;
  v.nx = s.width, v.ny = s.height, v.nz = int(s.frames.size());
  if (s.spacing_mm.x() != s.spacing_mm.y() || s.spacing_mm.y() != s.spacing_mm.z())
    throw FileError(path, "ElementSpacing: only isotropic volumes are read");
  v.spacing_mm = s.spacing_mm.x();
  if (auto it = s.header.find("Offset"); it != s.header.end()) {
    std::istringstream in(it->second);
    in >> v.origin_mm.x() >> v.origin_mm.y() >> v.origin_mm.z();
  }
  if (auto it = s.header.find("TransformMatrix"); it != s.header.end() && it->second.find_first_not_of("10 ") != std::string::npos) {
    std::istringstream in(it->second);
    double m[9] = {};
    for (double& x : m) in >> x;
    if (m[0] != 1 || m[4] != 1 || m[8] != 1) throw FileError(path, "TransformMatrix: only axis-aligned volumes are read");
  }
  v.voxels.reserve(std::size_t(v.nx) * v.ny * v.nz);
  for (const auto& f : s.frames) {
    if (f.image.type() != CV_8UC1) throw FileError(path, "ElementType: only MET_UCHAR volumes are read");
    const cv::Mat m = f.image.isContinuous() ? f.image : f.image.clone();
    v.voxels.insert(v.voxels.end(), m.data, m.data + m.total());
  }
  return with_filled_mask(std::move(v));
}

}  // namespace mcscan::ultrasound
