// PLUS / 3D Slicer sequence metafiles (MetaIO with Seq_FrameNNNN_* fields). Reading is strict:
// every size is checked against the bytes actually present before anything is allocated.
#include "mcscan/ultrasound/sequence.h"

#include <spdlog/spdlog.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/ultrasound/deflate.h"
#include "sequence_detail.h"

namespace mcscan::ultrasound {
namespace fs = std::filesystem;

namespace {

std::string trim(std::string_view s) {
  std::size_t a = 0, b = s.size();
  while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\r')) ++a;
  while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\r' || s[b - 1] == '\0')) --b;
  return std::string(s.substr(a, b - a));
}

std::vector<std::string> split_ws(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  std::string t;
  while (in >> t) out.push_back(t);
  return out;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

bool parse_double(const std::string& s, double& v) {
  if (s.empty()) return false;
  char* end = nullptr;
  v = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0' && std::isfinite(v);
}

bool parse_int64(const std::string& s, long long& v) {
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

std::string fmt_double(double v) {
  if (v == 0.0) return "0";  // no "-0"
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

std::string fmt_matrix(const Eigen::Matrix4d& m) {
  std::string s;
  for (int i = 0; i < 16; ++i) {
    if (i) s += ' ';
    s += fmt_double(m(i / 4, i % 4));
  }
  return s;
}

std::string frame_prefix(std::size_t i) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "Seq_Frame%04zu_", i);
  return buf;
}

std::size_t elem_size(int cv_type) { return CV_ELEM_SIZE1(cv_type); }

// Keys that write_sequence generates itself; never copied from Sequence::header.
const std::set<std::string>& generated_keys() {
  static const std::set<std::string> k{
      "ObjectType", "NDims", "AnatomicalOrientation", "BinaryData", "BinaryDataByteOrderMSB",
      "ElementByteOrderMSB", "CenterOfRotation", "CompressedData", "CompressedDataSize", "DimSize",
      "Kinds", "ElementNumberOfChannels", "ElementSpacing", "ElementType", "Offset",
      "TransformMatrix", "UltrasoundImageOrientation", "UltrasoundImageType", "ElementDataFile"};
  return k;
}

std::string header_or(const Sequence& seq, const std::string& key, const std::string& def,
                      std::size_t want_numbers = 0) {
  auto it = seq.header.find(key);
  if (it == seq.header.end()) return def;
  if (want_numbers && split_ws(it->second).size() != want_numbers) return def;  // e.g. a 2D value
  return it->second;
}

void check_text(const std::string& s, const std::string& what) {
  if (s.find_first_of("\r\n") != std::string::npos)
    throw InvalidArgument(what, "contains a line break: cannot be written to a metafile header");
}

std::string format_header_impl(const Sequence& seq, int cv_type, const std::vector<SequenceFrame>& frames,
                               const std::string& data_file, long long compressed_size) {
  std::ostringstream h;
  h << "ObjectType = Image\n";
  h << "NDims = 3\n";
  h << "AnatomicalOrientation = " << header_or(seq, "AnatomicalOrientation", "RAI") << "\n";
  h << "BinaryData = True\n";
  h << "BinaryDataByteOrderMSB = False\n";
  h << "CenterOfRotation = " << header_or(seq, "CenterOfRotation", "0 0 0", 3) << "\n";
  h << "CompressedData = " << (compressed_size >= 0 ? "True" : "False") << "\n";
  if (compressed_size >= 0) h << "CompressedDataSize = " << compressed_size << "\n";
  h << "DimSize = " << seq.width << " " << seq.height << " " << frames.size() << "\n";
  h << "Kinds = domain domain list\n";
  h << "ElementNumberOfChannels = " << CV_MAT_CN(cv_type) << "\n";
  h << "ElementSpacing = " << fmt_double(seq.spacing_mm.x()) << " " << fmt_double(seq.spacing_mm.y()) << " "
    << fmt_double(seq.spacing_mm.z()) << "\n";
  h << "ElementType = " << met_type_of(cv_type) << "\n";
  h << "Offset = " << header_or(seq, "Offset", "0 0 0", 3) << "\n";
  h << "TransformMatrix = " << header_or(seq, "TransformMatrix", "1 0 0 0 1 0 0 0 1", 9) << "\n";
  h << "UltrasoundImageOrientation = " << (seq.orientation.empty() ? "MF" : seq.orientation) << "\n";
  h << "UltrasoundImageType = " << (seq.image_type.empty() ? "BRIGHTNESS" : seq.image_type) << "\n";
  for (const auto& [k, v] : seq.header) {
    if (generated_keys().count(k) || k.rfind("Seq_Frame", 0) == 0) continue;
    check_text(k, "header key"), check_text(v, "header " + k);
    if (k.empty() || k.find('=') != std::string::npos) throw InvalidArgument("header key", "invalid key '" + k + "'");
    h << k << " = " << v << "\n";
  }
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const SequenceFrame& f = frames[i];
    if (!f.has_fields) continue;
    const std::string p = frame_prefix(i);
    // PLUS writes the frame fields in key order, then Timestamp and ImageStatus.
    std::map<std::string, std::string> kv;
    for (const auto& [name, t] : f.transforms) {
      check_text(name, "transform name");
      if (!t.matrix.allFinite()) throw InvalidArgument(p + name + "Transform", "non-finite matrix");
      kv[name + "Transform"] = fmt_matrix(t.matrix);
      kv[name + "TransformStatus"] = t.valid ? "OK" : "INVALID";
    }
    for (const auto& [k, v] : f.fields) {
      if (k == "Timestamp" || k == "ImageStatus" || ends_with(k, "Transform") || ends_with(k, "TransformStatus"))
        throw InvalidArgument(p + k, "reserved per-frame field name in SequenceFrame::fields");
      check_text(k, "frame field"), check_text(v, p + k);
      kv[k] = v;
    }
    for (const auto& [k, v] : kv) h << p << k << " = " << v << "\n";
    if (std::isfinite(f.timestamp_s)) h << p << "Timestamp = " << fmt_double(f.timestamp_s) << "\n";
    check_text(f.image_status, p + "ImageStatus");
    h << p << "ImageStatus = " << (f.image_status.empty() ? "OK" : f.image_status) << "\n";
  }
  h << "ElementDataFile = " << data_file << "\n";
  return h.str();
}

int frames_cv_type(const Sequence& seq) {
  if (seq.frames.empty()) return CV_8UC1;
  const int t = seq.frames[0].image.type();
  for (std::size_t i = 0; i < seq.frames.size(); ++i) {
    const cv::Mat& m = seq.frames[i].image;
    if (m.empty() || m.cols != seq.width || m.rows != seq.height)
      throw InvalidArgument("frames[" + std::to_string(i) + "].image",
                            "must be " + std::to_string(seq.width) + "x" + std::to_string(seq.height));
    if (m.type() != t) throw InvalidArgument("frames[" + std::to_string(i) + "].image", "type differs from frame 0");
  }
  return t;
}

void validate_layout(const Sequence& seq) {
  if (seq.width <= 0 || seq.height <= 0) throw InvalidArgument("width/height", "must be positive");
  if (!seq.spacing_mm.allFinite() || (seq.spacing_mm.array() <= 0).any())
    throw InvalidArgument("spacing_mm", "must be positive and finite");
  check_text(seq.orientation, "orientation"), check_text(seq.image_type, "image_type");
}

void inflate_exact(const std::string& file, const unsigned char* in, std::size_t n_in, unsigned char* out,
                   std::size_t n_out) {
  z_stream zs{};
  if (inflateInit(&zs) != Z_OK) throw InvariantError("inflateInit failed");
  std::size_t in_pos = 0, out_pos = 0;
  int ret = Z_OK;
  while (true) {
    if (zs.avail_in == 0 && in_pos < n_in) {
      const std::size_t c = std::min<std::size_t>(n_in - in_pos, 1u << 30);
      zs.next_in = const_cast<unsigned char*>(in + in_pos);
      zs.avail_in = static_cast<uInt>(c);
      in_pos += c;
    }
    const std::size_t room = std::min<std::size_t>(n_out - out_pos, 1u << 30);
    unsigned char overflow_probe = 0;
    zs.next_out = room ? out + out_pos : &overflow_probe;
    zs.avail_out = room ? static_cast<uInt>(room) : 1;
    const uLong before = zs.total_out;
    ret = inflate(&zs, Z_NO_FLUSH);
    const std::size_t produced = zs.total_out - before;
    if (!room && produced) {
      inflateEnd(&zs);
      throw FileError(file, "CompressedData: zlib data decompresses to more than the " + std::to_string(n_out) +
                                " bytes DimSize and ElementType give");
    }
    out_pos += produced;
    if (ret == Z_STREAM_END) break;
    if (ret == Z_BUF_ERROR && zs.avail_in == 0 && in_pos >= n_in) {
      inflateEnd(&zs);
      throw FileError(file, "CompressedData: zlib stream is truncated (" + std::to_string(out_pos) + " of " +
                                std::to_string(n_out) + " bytes decoded)");
    }
    if (ret != Z_OK && ret != Z_BUF_ERROR) {
      const std::string msg = zs.msg ? zs.msg : ("zlib error " + std::to_string(ret));
      inflateEnd(&zs);
      throw FileError(file, "CompressedData: bad zlib stream (" + msg + ")");
    }
  }
  inflateEnd(&zs);
  if (out_pos != n_out)
    throw FileError(file, "CompressedData: zlib data decompresses to " + std::to_string(out_pos) + " bytes, DimSize "
                              "and ElementType need " + std::to_string(n_out));
  if (zs.total_in < n_in)
    throw FileError(file, "CompressedDataSize: " + std::to_string(n_in - zs.total_in) +
                              " bytes left after the end of the zlib stream");
}

std::string read_file_bytes(const std::string& path, std::uint64_t max_bytes) {
  std::error_code ec;
  const auto size = fs::file_size(path, ec);
  if (ec) throw FileError(path, "cannot open: " + ec.message());
  if (size > max_bytes + (std::uint64_t{64} << 20))
    throw FileError(path, "file of " + std::to_string(size) + " bytes is larger than the read limit");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot open for reading");
  std::string bytes(size, '\0');
  in.read(bytes.data(), static_cast<std::streamsize>(size));
  if (static_cast<std::uint64_t>(in.gcount()) != size) throw FileError(path, "read failed (file shrank?)");
  return bytes;
}

// Temporary name + rename (io/atomic_file.h): a killed or failed write never leaves a half file
// under `path` nor replaces an existing one. `sync`: fsync before the rename.
void write_atomically(const std::string& path, const std::string& a, const std::string& b = {}, bool sync = true) {
  if (b.empty()) return io::write_text_atomic(path, a, sync);
  io::AtomicOutput out(path);
  out.out().write(a.data(), static_cast<std::streamsize>(a.size()));
  out.out().write(b.data(), static_cast<std::streamsize>(b.size()));
  out.commit();
}

// "<dir>/x.igs.mhd" -> "x" (PLUS names the pixel file after the header without .igs).
std::string data_stem(const fs::path& p) {
  std::string name = p.filename().string();
  for (const char* ext : {".igs.mhd", ".mhd", ".igs.mha", ".mha"})
    if (ends_with(name, ext)) return name.substr(0, name.size() - std::strlen(ext));
  return p.stem().string();
}

}  // namespace

int cv_type_of(const std::string& met, int channels) {
  if (channels < 1 || channels > 4) return -1;
  int depth = -1;
  if (met == "MET_UCHAR") depth = CV_8U;
  else if (met == "MET_CHAR") depth = CV_8S;
  else if (met == "MET_USHORT") depth = CV_16U;
  else if (met == "MET_SHORT") depth = CV_16S;
  else if (met == "MET_INT") depth = CV_32S;
  else if (met == "MET_FLOAT") depth = CV_32F;
  else if (met == "MET_DOUBLE") depth = CV_64F;
  return depth < 0 ? -1 : CV_MAKETYPE(depth, channels);
}

std::string met_type_of(int cv_type) {
  switch (CV_MAT_DEPTH(cv_type)) {
    case CV_8U: return "MET_UCHAR";
    case CV_8S: return "MET_CHAR";
    case CV_16U: return "MET_USHORT";
    case CV_16S: return "MET_SHORT";
    case CV_32S: return "MET_INT";
    case CV_32F: return "MET_FLOAT";
    case CV_64F: return "MET_DOUBLE";
    default: throw InvalidArgument("image type", "no MetaIO element type for OpenCV depth " +
                                                     std::to_string(CV_MAT_DEPTH(cv_type)));
  }
}

std::optional<Eigen::Matrix4d> Sequence::transform(std::size_t i, const std::string& name) const {
  if (i >= frames.size())
    throw InvalidArgument("frame", std::to_string(i) + " out of range (" + std::to_string(frames.size()) + " frames)");
  const auto it = frames[i].transforms.find(name);
  if (it == frames[i].transforms.end() || !it->second.valid) return std::nullopt;
  return it->second.matrix;
}

namespace detail {

std::size_t header_end(std::string_view bytes) {
  std::size_t pos = 0;
  while (pos < bytes.size()) {
    const std::size_t nl = bytes.find('\n', pos);
    if (nl == std::string_view::npos) return std::string_view::npos;  // a line not complete yet
    const std::string_view line = bytes.substr(pos, nl - pos);
    pos = nl + 1;
    const std::size_t eq = line.find('=');
    if (eq != std::string_view::npos && trim(line.substr(0, eq)) == "ElementDataFile") return pos;
  }
  return std::string_view::npos;
}

std::string zlib_name(const std::string& name, const DataLayout& d) {
  return name + (d.data_prefix.empty() ? "" : " (" + d.data_name + ")");
}

void swap_bytes(unsigned char* p, std::size_t n, std::size_t es) {
  if (es <= 1) return;
  for (std::size_t i = 0; i + es <= n; i += es) std::reverse(p + i, p + i + es);
}

Sequence parse_metadata(std::string_view bytes, std::uint64_t total_size, const std::string& name,
                        const ReadOptions& opt, const std::string& data_dir, DataLayout& d, bool cap_total) {
  // --- header lines up to and including ElementDataFile
  std::vector<std::pair<std::string, std::string>> entries;
  std::size_t pos = 0, data_offset = std::string::npos;
  std::string data_file;
  int line_no = 0;
  while (pos < bytes.size()) {
    std::size_t nl = bytes.find('\n', pos);
    const std::size_t end = nl == std::string::npos ? bytes.size() : nl;
    const std::string_view line(bytes.data() + pos, end - pos);
    ++line_no;
    pos = nl == std::string::npos ? bytes.size() : nl + 1;
    if (trim(line).empty()) continue;
    const std::size_t eq = line.find('=');
    if (eq == std::string::npos)
      throw FileError(name, "header line " + std::to_string(line_no) + ": expected 'Key = Value', got '" +
                                trim(line.substr(0, 60)) + "'");
    std::string key = trim(line.substr(0, eq)), value = trim(line.substr(eq + 1));
    if (key.empty()) throw FileError(name, "header line " + std::to_string(line_no) + ": empty key");
    if (key == "ElementDataFile") {
      data_file = value;
      data_offset = pos;
      break;
    }
    entries.emplace_back(std::move(key), std::move(value));
  }
  if (data_offset == std::string::npos)
    throw FileError(name, "ElementDataFile: missing (not a metafile, or the header is truncated)");

  // --- split into header keys and per-frame fields
  std::map<std::string, std::string> hdr;
  struct RawField {
    std::size_t frame;
    std::string field, key, value;
  };
  std::vector<RawField> frame_fields;
  std::set<std::pair<std::size_t, std::string>> seen;
  for (auto& [k, v] : entries) {
    if (k.rfind("Seq_Frame", 0) == 0) {
      std::size_t i = 9;
      while (i < k.size() && std::isdigit(static_cast<unsigned char>(k[i]))) ++i;
      if (i == 9 || i - 9 > 9 || i >= k.size() || k[i] != '_' || i + 1 >= k.size())
        throw FileError(name, k + ": malformed per-frame key (expected Seq_FrameNNNN_<Field>)");
      const std::size_t frame = std::stoul(k.substr(9, i - 9));
      std::string field = k.substr(i + 1);
      if (!seen.insert({frame, field}).second)
        throw FileError(name, k + ": duplicate field for frame " + std::to_string(frame));
      frame_fields.push_back({frame, std::move(field), k, std::move(v)});
      continue;
    }
    auto [it, inserted] = hdr.emplace(k, v);
    if (!inserted && it->second != v)
      throw FileError(name, k + ": given twice with different values ('" + it->second + "', '" + v + "')");
  }
  auto get = [&](const std::string& k) -> const std::string* {
    auto it = hdr.find(k);
    return it == hdr.end() ? nullptr : &it->second;
  };
  auto need = [&](const std::string& k) -> const std::string& {
    const std::string* v = get(k);
    if (!v) throw FileError(name, k + ": missing");
    return *v;
  };
  auto boolean = [&](const std::string& k, bool def) {
    const std::string* v = get(k);
    if (!v) return def;
    if (*v == "True" || *v == "true" || *v == "1") return true;
    if (*v == "False" || *v == "false" || *v == "0") return false;
    throw FileError(name, k + ": expected True or False, got '" + *v + "'");
  };

  if (const std::string* v = get("ObjectType"); v && *v != "Image")
    throw FileError(name, "ObjectType: expected Image, got '" + *v + "'");
  const std::vector<std::string> dim_tok = split_ws(need("DimSize"));
  long long ndims = static_cast<long long>(dim_tok.size());
  if (const std::string* v = get("NDims")) {
    if (!parse_int64(*v, ndims) || ndims < 2 || ndims > 3)
      throw FileError(name, "NDims: expected 2 or 3, got '" + *v + "'");
    if (static_cast<std::size_t>(ndims) != dim_tok.size())
      throw FileError(name, "DimSize: has " + std::to_string(dim_tok.size()) + " values but NDims = " + *v);
  }
  if (ndims < 2 || ndims > 3) throw FileError(name, "DimSize: expected 'width height [frames]'");
  long long dims[3] = {0, 0, 1};
  for (int i = 0; i < ndims; ++i)
    if (!parse_int64(dim_tok[i], dims[i]) || dims[i] < (i < 2 ? 1 : 0) || dims[i] > (1LL << 31))
      throw FileError(name, "DimSize: invalid value '" + dim_tok[i] + "'");
  long long channels = 1;
  if (const std::string* v = get("ElementNumberOfChannels"))
    if (!parse_int64(*v, channels) || channels < 1 || channels > 4)
      throw FileError(name, "ElementNumberOfChannels: expected 1..4, got '" + *v + "'");
  const std::string& met = need("ElementType");
  const int cv_type = cv_type_of(met, static_cast<int>(channels));
  if (cv_type < 0) throw FileError(name, "ElementType: unknown or unsupported element type '" + met + "'");
  if (!boolean("BinaryData", true)) throw FileError(name, "BinaryData: ASCII metafiles are not supported");
  const bool msb = boolean("BinaryDataByteOrderMSB", false) || boolean("ElementByteOrderMSB", false);
  const bool compressed = boolean("CompressedData", false);

  Sequence seq;
  seq.width = static_cast<int>(dims[0]);
  seq.height = static_cast<int>(dims[1]);
  const std::size_t n_frames = static_cast<std::size_t>(dims[2]);
  if (const std::string* v = get("ElementSpacing")) {
    const auto t = split_ws(*v);
    if (t.size() < 2 || t.size() > 3) throw FileError(name, "ElementSpacing: expected 2 or 3 numbers, got '" + *v + "'");
    for (std::size_t i = 0; i < t.size(); ++i)
      if (!parse_double(t[i], seq.spacing_mm[static_cast<int>(i)]) || seq.spacing_mm[static_cast<int>(i)] <= 0)
        throw FileError(name, "ElementSpacing: not a positive number: '" + t[i] + "'");
  }
  if (const std::string* v = get("UltrasoundImageOrientation")) seq.orientation = *v;
  if (const std::string* v = get("UltrasoundImageType")) seq.image_type = *v;
  for (const auto& [k, v] : hdr)
    if (!generated_keys().count(k)) seq.header[k] = v;
  // Keep the source's geometry keys too (written back when they fit a 3D header).
  for (const char* k : {"AnatomicalOrientation", "CenterOfRotation", "Offset", "TransformMatrix"})
    if (const std::string* v = get(k)) seq.header[k] = *v;

  // --- sizes, checked before any allocation
  const std::size_t es = elem_size(cv_type);
  // long double holds these products exactly enough to compare against the limit (no overflow).
  const long double total_ld = static_cast<long double>(dims[0]) * dims[1] * channels * es * dims[2];
  const long double frame_ld = static_cast<long double>(dims[0]) * dims[1] * channels * es;
  if ((cap_total && total_ld > static_cast<long double>(opt.max_data_bytes)) ||
      frame_ld > static_cast<long double>(opt.max_data_bytes))
    throw FileError(name, "DimSize: " + dim_tok[0] + " x " + dim_tok[1] + " x " + std::to_string(n_frames) + " " +
                              met + " claims more pixel data than the limit of " +
                              std::to_string(opt.max_data_bytes) + " bytes (MCSCAN_MAX_SEQUENCE_BYTES)");
  if (n_frames > opt.max_frames)
    throw FileError(name, "DimSize: " + std::to_string(n_frames) + " frames, more than the limit of " +
                              std::to_string(opt.max_frames));
  const std::size_t frame_bytes = static_cast<std::size_t>(dims[0]) * dims[1] * channels * es;
  const std::size_t total = frame_bytes * n_frames;

  // --- the bytes that hold the pixels (their size only: nothing is read here)
  std::size_t src_len = 0;
  d.data_name = name;
  d.data_prefix.clear();
  d.local = data_file == "LOCAL";
  d.data_offset = data_offset;
  if (d.local) {
    src_len = total_size >= data_offset ? static_cast<std::size_t>(total_size - data_offset) : 0;
  } else {
    if (data_file.empty() || data_file == "LIST" || data_file.find('%') != std::string::npos)
      throw FileError(name, "ElementDataFile: '" + data_file + "' is not supported (LOCAL or one file name)");
    if (data_dir.empty()) throw FileError(name, "ElementDataFile: external data file '" + data_file + "' not allowed here");
    d.data_name = (fs::path(data_dir) / data_file).string();
    d.data_prefix = "ElementDataFile " + d.data_name + ": ";
    const std::string& data_prefix = d.data_prefix;
    std::error_code ec;
    const auto size = fs::file_size(d.data_name, ec);
    if (ec) throw FileError(name, "ElementDataFile: cannot open '" + d.data_name + "': " + ec.message());
    if (!compressed && size < total)
      throw FileError(name, data_prefix + "truncated: DimSize and ElementType need " + std::to_string(total) +
                                     " bytes, the file has " + std::to_string(size));
    if (compressed && static_cast<long double>(size) * 1032.0L + 1024.0L < static_cast<long double>(total))
      throw FileError(name, data_prefix + "DimSize: claims " + std::to_string(total) + " bytes, more than " +
                                     std::to_string(size) + " bytes of zlib data can hold");
    if (cap_total && size > opt.max_data_bytes + (std::uint64_t{64} << 20))
      throw FileError(d.data_name, "file of " + std::to_string(size) + " bytes is larger than the read limit");
    src_len = static_cast<std::size_t>(size);
  }
  const std::string& data_prefix = d.data_prefix;

  std::size_t data_len = src_len;
  if (compressed) {
    if (const std::string* v = get("CompressedDataSize")) {
      long long cs = 0;
      if (!parse_int64(*v, cs) || cs < 0) throw FileError(name, "CompressedDataSize: invalid value '" + *v + "'");
      if (static_cast<std::size_t>(cs) > src_len)
        throw FileError(name, data_prefix + "truncated: CompressedDataSize = " + *v + " but only " + std::to_string(src_len) +
                                       " bytes of data follow");
      if (static_cast<std::size_t>(cs) < src_len)
        throw FileError(name, data_prefix + "CompressedDataSize: " + *v + " disagrees with the " + std::to_string(src_len) +
                                       " bytes of data present");
      data_len = static_cast<std::size_t>(cs);
    }
    // zlib cannot expand more than ~1032:1: reject impossible claims before allocating.
    if (static_cast<long double>(data_len) * 1032.0L + 1024.0L < static_cast<long double>(total))
      throw FileError(name, data_prefix + "DimSize: claims " + std::to_string(total) + " bytes, more than " +
                                     std::to_string(data_len) + " bytes of zlib data can hold");
  } else if (src_len != total) {
    // An external .raw written incrementally (SequenceWriter) may hold frames beyond the header's
    // count, the last one partial when the writer was killed mid-frame: the header decides.
    const bool trailing_frames = data_file != "LOCAL" && frame_bytes > 0 && src_len > total;
    if (src_len < total)
      throw FileError(name, data_prefix + "truncated: DimSize " + std::to_string(dims[0]) + " " + std::to_string(dims[1]) + " " +
                                     std::to_string(n_frames) + " (" + met + ") needs " + std::to_string(total) +
                                     " bytes of pixel data, found " + std::to_string(src_len));
    if (!trailing_frames)
      throw FileError(name, data_prefix + "DimSize: needs " + std::to_string(total) + " bytes of pixel data but " +
                                     std::to_string(src_len) + " are present");
    spdlog::warn("{}: {} frame(s) ({} bytes) in {} beyond DimSize ignored (header not rewritten after the last frames?)",
                 name, (src_len - total + frame_bytes - 1) / frame_bytes, src_len - total, data_file);
  }

  // --- frames: fields
  seq.frames.resize(n_frames);
  std::vector<bool> has_any(n_frames, false);
  std::map<std::pair<std::size_t, std::string>, bool> statuses;
  for (const RawField& f : frame_fields) {
    if (f.frame >= n_frames)
      throw FileError(name, f.key + ": frame " + std::to_string(f.frame) + " has no image (DimSize gives " +
                                std::to_string(n_frames) + " frames)");
    SequenceFrame& fr = seq.frames[f.frame];
    has_any[f.frame] = true;
    if (f.field == "Timestamp") {
      if (!parse_double(f.value, fr.timestamp_s))
        throw FileError(name, f.key + ": not a finite number: '" + f.value + "'");
    } else if (f.field == "ImageStatus") {
      fr.image_status = f.value;
    } else if (ends_with(f.field, "TransformStatus") && f.field.size() > 15) {
      const std::string t = f.field.substr(0, f.field.size() - 15);
      if (f.value != "OK" && f.value != "INVALID")
        throw FileError(name, f.key + ": expected OK or INVALID, got '" + f.value + "'");
      statuses[{f.frame, t}] = f.value == "OK";
    } else if (ends_with(f.field, "Transform") && f.field.size() > 9) {
      const std::string t = f.field.substr(0, f.field.size() - 9);
      try {
        fr.transforms[t].matrix = geometry::parse_matrix_row_major(f.value, f.key);
      } catch (const InvalidArgument& e) {
        throw FileError(name, e.what());
      }
    } else {
      fr.fields[f.field] = f.value;
    }
  }
  for (const auto& [ft, ok] : statuses) {
    auto it = seq.frames[ft.first].transforms.find(ft.second);
    if (it == seq.frames[ft.first].transforms.end())
      throw FileError(name, frame_prefix(ft.first) + ft.second + "TransformStatus: no matching " +
                                frame_prefix(ft.first) + ft.second + "Transform");
    it->second.valid = ok;
  }
  const bool any_fields = !frame_fields.empty();
  std::vector<std::size_t> gaps;
  for (std::size_t i = 0; i < n_frames; ++i) {
    if (has_any[i]) continue;
    seq.frames[i].has_fields = false;
    seq.frames[i].timestamp_s = std::numeric_limits<double>::quiet_NaN();
    if (any_fields) gaps.push_back(i);
  }
  if (!gaps.empty()) {
    std::string list;
    for (std::size_t i = 0; i < gaps.size() && i < 10; ++i) list += (i ? ", " : "") + std::to_string(gaps[i]);
    if (gaps.size() > 10) list += ", ...";
    if (opt.require_frame_fields)
      throw FileError(name, frame_prefix(gaps[0]) + "*: frame has an image but no per-frame fields (missing frames: " +
                                list + ")");
    spdlog::warn("{}: {} frame(s) have an image but no Seq_Frame fields (numbering gap): {}", name, gaps.size(), list);
  }

  d.cv_type = cv_type;
  d.elem_size = es;
  d.frame_bytes = frame_bytes;
  d.n_frames = n_frames;
  d.total = total;
  d.compressed = compressed;
  d.msb = msb;
  d.data_len = data_len;
  return seq;
}

}  // namespace detail

Sequence parse_sequence(const std::string& bytes, const std::string& name, const ReadOptions& opt,
                        const std::string& data_dir) {
  detail::DataLayout d;
  Sequence seq = detail::parse_metadata(bytes, bytes.size(), name, opt, data_dir, d);
  std::string external;
  const unsigned char* src = reinterpret_cast<const unsigned char*>(bytes.data()) + d.data_offset;
  if (!d.local) {
    if (opt.header_only && !d.compressed) return seq;
    external = read_file_bytes(d.data_name, opt.max_data_bytes);
    if (external.size() < (d.compressed ? d.data_len : d.total))
      throw FileError(name, d.data_prefix + "changed while being read (now " + std::to_string(external.size()) + " bytes)");
    src = reinterpret_cast<const unsigned char*>(external.data());
  }
  std::vector<unsigned char> inflated;
  const unsigned char* pix = src;
  if (d.compressed) {
    inflated.resize(d.total);
    inflate_exact(detail::zlib_name(name, d), src, d.data_len, inflated.data(), d.total);
    pix = inflated.data();
  }
  if (opt.header_only) return seq;
  for (std::size_t i = 0; i < d.n_frames; ++i) {
    cv::Mat m(seq.height, seq.width, d.cv_type);
    std::memcpy(m.data, pix + i * d.frame_bytes, d.frame_bytes);
    if (d.msb) detail::swap_bytes(m.data, d.frame_bytes, d.elem_size);
    seq.frames[i].image = m;
  }
  return seq;
}

Sequence read_sequence(const std::string& path) { return read_sequence(path, ReadOptions{}); }

Sequence read_sequence(const std::string& path, const ReadOptions& opt) {
  try {
    // One frame at a time from the file: the pixels are held once (not also as the file's bytes).
    // Every frame is kept: the whole file is capped (the streaming reader caps one frame).
    std::error_code ec;
    const auto size = fs::file_size(path, ec);
    if (!ec && size > opt.max_data_bytes + (std::uint64_t{64} << 20))
      throw FileError(path, "file of " + std::to_string(size) + " bytes is larger than the read limit");
    SequenceReader reader(path, opt);
    if (reader.pixel_bytes() > opt.max_data_bytes)
      throw FileError(path, "DimSize: " + std::to_string(reader.layout().width) + " x " +
                                std::to_string(reader.layout().height) + " x " + std::to_string(reader.frame_count()) +
                                " frames claims more pixel data than the limit of " + std::to_string(opt.max_data_bytes) +
                                " bytes (MCSCAN_MAX_SEQUENCE_BYTES; to read such a sweep frame by frame use "
                                "ultrasound::SequenceReader)");
    Sequence seq = reader.layout();
    if (opt.header_only) {
      reader.validate();
      return seq;
    }
    for (auto& f : seq.frames) reader.next(f.image);
    reader.finish();
    return seq;
  } catch (const std::bad_alloc&) {
    throw FileError(path, "out of memory reading the sequence (lower MCSCAN_MAX_SEQUENCE_BYTES, now " +
                              std::to_string(opt.max_data_bytes) + " bytes, to refuse such files early)");
  }
}

std::string format_header(const Sequence& seq, const std::string& data_file, long long compressed_size) {
  return format_header_impl(seq, frames_cv_type(seq), seq.frames, data_file, compressed_size);
}

namespace {

// The header and the pixel data (zlib or raw) as .mha (LOCAL) or .mhd + .raw / .zraw.
void write_sequence_files(const std::string& path, const Sequence& seq, int type, const std::string& data, bool compressed) {
  const long long csize = compressed ? static_cast<long long>(data.size()) : -1;
  const fs::path p(path);
  const std::string fname = p.filename().string();
  if (ends_with(fname, ".mhd")) {
    const std::string raw_name = data_stem(p) + (compressed ? ".zraw" : ".raw");
    write_atomically((p.parent_path() / raw_name).string(), data);
    write_atomically(path, format_header_impl(seq, type, seq.frames, raw_name, csize));
  } else if (ends_with(fname, ".mha")) {
    write_atomically(path, format_header_impl(seq, type, seq.frames, "LOCAL", csize), data);
  } else {
    throw InvalidArgument("path", "'" + path + "': expected .mha, .igs.mha, .mhd or .igs.mhd");
  }
}

}  // namespace

void write_sequence(const std::string& path, const Sequence& seq, const WriteOptions& opt) {
  validate_layout(seq);
  const int type = frames_cv_type(seq);
  const std::size_t frame_bytes = static_cast<std::size_t>(seq.width) * seq.height * CV_ELEM_SIZE(type);
  auto each_frame = [&](auto&& use) {
    for (const auto& f : seq.frames) {
      const cv::Mat m = f.image.isContinuous() ? f.image : f.image.clone();
      use(m.data, frame_bytes);
    }
  };
  std::string data;
  if (opt.compress) {  // deflated frame by frame on the thread budget (no copy of the whole sequence)
    DeflateOptions z;
    z.level = Z_BEST_SPEED;
    z.threads = opt.threads;
    DeflateStream stream(z);
    each_frame([&](const unsigned char* px, std::size_t n) { stream.append(px, n); });
    data = stream.finish();
  } else {
    data.reserve(frame_bytes * seq.frames.size());
    each_frame([&](const unsigned char* px, std::size_t n) { data.append(reinterpret_cast<const char*>(px), n); });
  }
  write_sequence_files(path, seq, type, data, opt.compress);
}

void write_compressed_sequence(const std::string& path, const Sequence& seq, int cv_type, const std::string& zlib) {
  validate_layout(seq);
  (void)met_type_of(cv_type);
  write_sequence_files(path, seq, cv_type, zlib, true);
}

// --- SequenceWriter

SequenceWriter::SequenceWriter(const std::string& mhd_path, const Sequence& layout, int cv_type, int flush_every)
    : path_(mhd_path), cv_type_(cv_type), flush_every_(flush_every) {
  if (!ends_with(mhd_path, ".mhd")) throw InvalidArgument("path", "'" + mhd_path + "': SequenceWriter writes .mhd + .raw");
  if (flush_every < 1) throw InvalidArgument("flush_every", "must be >= 1");
  validate_layout(layout);
  (void)met_type_of(cv_type);
  meta_ = layout;
  meta_.frames.clear();
  const fs::path p(mhd_path);
  raw_path_ = (p.parent_path() / (data_stem(p) + ".raw")).string();
  raw_ = std::fopen(raw_path_.c_str(), "wb");
  if (!raw_) throw FileError(raw_path_, std::string("cannot write: ") + std::strerror(errno));
  write_atomically(path_, format_header_impl(meta_, cv_type_, meta_.frames, fs::path(raw_path_).filename().string(), -1));
}

SequenceWriter::~SequenceWriter() {
  try {
    close();
  } catch (const std::exception& e) {
    spdlog::error("{}: closing the sequence failed: {}", path_, e.what());
  }
}

void SequenceWriter::append(const SequenceFrame& frame) {
  if (!raw_) throw InvariantError(path_ + ": append() after close()");
  const std::string what = "frame " + std::to_string(meta_.frames.size());
  if (frame.image.cols != meta_.width || frame.image.rows != meta_.height)
    throw InvalidArgument(what, "image must be " + std::to_string(meta_.width) + "x" + std::to_string(meta_.height));
  if (frame.image.type() != cv_type_) throw InvalidArgument(what, "image type differs from the writer's type");
  const cv::Mat m = frame.image.isContinuous() ? frame.image : frame.image.clone();
  const std::size_t n = m.total() * m.elemSize();
  if (std::fwrite(m.data, 1, n, raw_) != n) throw FileError(raw_path_, std::string("write failed: ") + std::strerror(errno));
  SequenceFrame meta = frame;
  meta.image = cv::Mat();
  meta_.frames.push_back(std::move(meta));
  if (++since_flush_ >= static_cast<std::size_t>(flush_every_)) flush();
}

void SequenceWriter::flush() {
  if (!raw_) return;
  // Pixels first, then the header that counts them: a kill between the two leaves frames beyond the
  // header's count, which the reader ignores.
  if (std::fflush(raw_) != 0) throw FileError(raw_path_, std::string("write failed: ") + std::strerror(errno));
  write_atomically(path_, format_header_impl(meta_, cv_type_, meta_.frames, fs::path(raw_path_).filename().string(), -1),
                   {}, /*sync=*/false);
  since_flush_ = 0;
}

void SequenceWriter::close() {
  if (!raw_) return;
  std::FILE* f = raw_;
  try {
    flush();
  } catch (...) {
    std::fclose(f);
    raw_ = nullptr;
    throw;
  }
  const bool synced = io::sync_fd(fileno(f));
  const int err = errno;
  raw_ = nullptr;
  if (std::fclose(f) != 0 || !synced)
    throw FileError(raw_path_, std::string("write failed: ") + std::strerror(synced ? errno : err));
  // The final header, durable.
  write_atomically(path_, format_header_impl(meta_, cv_type_, meta_.frames, fs::path(raw_path_).filename().string(), -1));
}

}  // namespace mcscan::ultrasound
