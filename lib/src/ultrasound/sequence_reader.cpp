// Streaming sequence reader: the header is read up to ElementDataFile, then the pixels one frame
// at a time (seeks for raw data, one inflate stream for zlib data), so that NCC over a long sweep
// holds one frame, not the whole file (issue 15: a session peaked at 2.6 GB converting its sweep).
#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/sequence.h"
#include "sequence_detail.h"

namespace mcscan::ultrasound {
namespace fs = std::filesystem;

namespace {

constexpr std::size_t kChunk = std::size_t{1} << 20;  // header and zlib input read in 1 MiB chunks

// The metafile's bytes up to and including the ElementDataFile line (the whole file when it has
// none: the parser then says what is wrong).
std::string read_header(std::ifstream& in, const std::string& path, std::uint64_t file_size) {
  std::string buf;
  std::size_t scan_from = 0;
  while (static_cast<std::uint64_t>(buf.size()) < file_size) {
    const std::size_t old = buf.size();
    const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(kChunk, file_size - old));
    buf.resize(old + n);
    in.read(buf.data() + old, static_cast<std::streamsize>(n));
    if (static_cast<std::size_t>(in.gcount()) != n) throw FileError(path, "read failed (file shrank?)");
    const std::size_t end = detail::header_end(std::string_view(buf).substr(scan_from));
    if (end != std::string_view::npos) break;
    const std::size_t last_nl = buf.rfind('\n');
    if (last_nl != std::string::npos) scan_from = last_nl + 1;
  }
  return buf;
}

}  // namespace

struct SequenceReader::Impl {
  std::string path, zname;
  Sequence seq;
  detail::DataLayout d;
  std::ifstream data;        // the file holding the pixels
  std::uint64_t base = 0;    // offset of the pixels in it
  std::size_t next = 0;      // frame next() reads
  // zlib state
  z_stream zs{};
  bool z_open = false;
  std::vector<unsigned char> in_buf;
  std::size_t in_left = 0;  // compressed bytes not yet given to zlib

  ~Impl() {
    if (z_open) inflateEnd(&zs);
  }

  void start_stream() {
    if (z_open) inflateEnd(&zs);
    zs = z_stream{};
    if (inflateInit(&zs) != Z_OK) throw InvariantError("inflateInit failed");
    z_open = true;
    in_left = d.data_len;
    in_buf.resize(std::min(kChunk, std::max<std::size_t>(d.data_len, 1)));
    data.clear();
    data.seekg(static_cast<std::streamoff>(base));
  }

  void refill() {
    const std::size_t n = std::min(in_left, in_buf.size());
    data.read(reinterpret_cast<char*>(in_buf.data()), static_cast<std::streamsize>(n));
    if (static_cast<std::size_t>(data.gcount()) != n) throw FileError(zname, "read failed (file shrank?)");
    in_left -= n;
    zs.next_in = in_buf.data();
    zs.avail_in = static_cast<uInt>(n);
  }

  // Exactly n bytes out of the stream (the inflate_exact messages of sequence.cpp).
  void inflate_into(unsigned char* out, std::size_t n) {
    std::size_t done = 0;
    while (done < n) {
      if (zs.avail_in == 0 && in_left > 0) refill();
      const std::size_t room = std::min<std::size_t>(n - done, 1u << 30);
      zs.next_out = out + done;
      zs.avail_out = static_cast<uInt>(room);
      const int ret = inflate(&zs, Z_NO_FLUSH);
      done += room - zs.avail_out;
      if (ret == Z_STREAM_END && done < n)
        throw FileError(zname, "CompressedData: zlib data decompresses to " + std::to_string(zs.total_out) +
                                   " bytes, DimSize and ElementType need " + std::to_string(d.total));
      if (ret == Z_BUF_ERROR && zs.avail_in == 0 && in_left == 0)
        throw FileError(zname, "CompressedData: zlib stream is truncated (" + std::to_string(zs.total_out) + " of " +
                                   std::to_string(d.total) + " bytes decoded)");
      if (ret != Z_OK && ret != Z_BUF_ERROR && ret != Z_STREAM_END)
        throw FileError(zname, "CompressedData: bad zlib stream (" +
                                   std::string(zs.msg ? zs.msg : ("zlib error " + std::to_string(ret)).c_str()) + ")");
    }
  }

  void finish_stream() {
    while (true) {  // nothing more may come out, and the stream must end here
      if (zs.avail_in == 0 && in_left > 0) refill();
      unsigned char probe = 0;
      zs.next_out = &probe;
      zs.avail_out = 1;
      const int ret = inflate(&zs, Z_NO_FLUSH);
      if (zs.avail_out == 0)
        throw FileError(zname, "CompressedData: zlib data decompresses to more than the " + std::to_string(d.total) +
                                   " bytes DimSize and ElementType give");
      if (ret == Z_STREAM_END) break;
      if (ret == Z_BUF_ERROR && zs.avail_in == 0 && in_left == 0)
        throw FileError(zname, "CompressedData: zlib stream is truncated (" + std::to_string(zs.total_out) + " of " +
                                   std::to_string(d.total) + " bytes decoded)");
      if (ret != Z_OK && ret != Z_BUF_ERROR)
        throw FileError(zname, "CompressedData: bad zlib stream (" +
                                   std::string(zs.msg ? zs.msg : ("zlib error " + std::to_string(ret)).c_str()) + ")");
    }
    if (zs.total_in < d.data_len)
      throw FileError(zname, "CompressedDataSize: " + std::to_string(d.data_len - zs.total_in) +
                                 " bytes left after the end of the zlib stream");
  }
};

SequenceReader::SequenceReader(const std::string& path, const ReadOptions& opt) : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  m.path = path;
  std::error_code ec;
  const auto size = fs::file_size(path, ec);
  if (ec) throw FileError(path, "cannot open: " + ec.message());
  if (size > opt.max_data_bytes + (std::uint64_t{64} << 20))
    throw FileError(path, "file of " + std::to_string(size) + " bytes is larger than the read limit");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot open for reading");
  std::string dir = fs::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  {
    const std::string header = read_header(in, path, size);
    m.seq = detail::parse_metadata(header, size, path, opt, dir, m.d);
  }
  m.zname = detail::zlib_name(path, m.d);
  if (m.d.local) {
    m.data = std::move(in);
    m.base = m.d.data_offset;
  } else {
    m.data.open(m.d.data_name, std::ios::binary);
    if (!m.data) throw FileError(path, m.d.data_prefix + "cannot open for reading");
  }
  if (m.d.compressed) m.start_stream();
}

SequenceReader::~SequenceReader() = default;

const Sequence& SequenceReader::layout() const { return impl_->seq; }
std::size_t SequenceReader::frame_count() const { return impl_->d.n_frames; }
std::size_t SequenceReader::position() const { return impl_->next; }

bool SequenceReader::next(cv::Mat& image) {
  Impl& m = *impl_;
  if (m.next >= m.d.n_frames) return false;
  cv::Mat img(m.seq.height, m.seq.width, m.d.cv_type);
  if (m.d.compressed) {
    m.inflate_into(img.data, m.d.frame_bytes);
  } else {
    m.data.clear();
    m.data.seekg(static_cast<std::streamoff>(m.base + static_cast<std::uint64_t>(m.next) * m.d.frame_bytes));
    m.data.read(reinterpret_cast<char*>(img.data), static_cast<std::streamsize>(m.d.frame_bytes));
    if (static_cast<std::size_t>(m.data.gcount()) != m.d.frame_bytes)
      throw FileError(m.path, m.d.data_prefix + "truncated at frame " + std::to_string(m.next) + " (file shrank?)");
  }
  if (m.d.msb) detail::swap_bytes(img.data, m.d.frame_bytes, m.d.elem_size);
  image = img;
  ++m.next;
  return true;
}

void SequenceReader::rewind() {
  impl_->next = 0;
  if (impl_->d.compressed) impl_->start_stream();
}

cv::Mat SequenceReader::read(std::size_t i) {
  Impl& m = *impl_;
  if (i >= m.d.n_frames)
    throw InvalidArgument("frame", std::to_string(i) + " out of range (" + std::to_string(m.d.n_frames) + " frames)");
  if (!m.d.compressed || i < m.next) {
    if (m.d.compressed) rewind();
    else m.next = i;
  }
  cv::Mat img;
  while (m.next <= i) next(img);
  return img;
}

void SequenceReader::finish() {
  if (impl_->d.compressed && impl_->next == impl_->d.n_frames) impl_->finish_stream();
}

void SequenceReader::validate() {
  if (!impl_->d.compressed) return;  // raw data: its size was checked against the header
  cv::Mat img;
  while (next(img)) {
  }
  finish();
}

}  // namespace mcscan::ultrasound
