#include "mcscan/io/raw_avi.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "mcscan/core/error.h"

namespace mcscan::io {

namespace {

std::uint32_t u32(const unsigned char* p) { return p[0] | (p[1] << 8) | (p[2] << 16) | (std::uint32_t(p[3]) << 24); }
bool is(const unsigned char* p, const char* four) { return std::memcmp(p, four, 4) == 0; }

bool read_at(int fd, std::uint64_t off, void* buf, std::size_t n) {
  auto* b = static_cast<unsigned char*>(buf);
  while (n > 0) {
    const ssize_t got = ::pread(fd, b, n, static_cast<off_t>(off));
    if (got < 0 && errno == EINTR) continue;
    if (got <= 0) return false;
    b += got, off += static_cast<std::uint64_t>(got), n -= static_cast<std::size_t>(got);
  }
  return true;
}

// The parts of the headers that decide whether the stream is raw grey.
struct Headers {
  int streams = 0;
  bool video = false;
  std::uint32_t rate = 0, scale = 0;
  std::int32_t width = 0, height = 0;
  std::uint16_t bits = 0;
  std::uint32_t compression = 0;
};

class Parser {
 public:
  Parser(int fd, std::uint64_t file_size) : fd_(fd), file_size_(file_size) {}
  // Walks the chunks in [begin, end); false when the structure is broken or unexpected.
  bool walk(std::uint64_t begin, std::uint64_t end, Headers& h, std::vector<std::uint64_t>& frames,
            std::vector<std::uint32_t>& sizes, int depth) {
    if (end > file_size_ || depth > 4) return false;
    std::uint64_t off = begin;
    while (off + 8 <= end) {
      unsigned char hd[12];
      if (!read_at(fd_, off, hd, 8)) return false;
      const std::uint32_t size = u32(hd + 4);
      const std::uint64_t data = off + 8, next = data + size + (size & 1u);
      if (data + size > end) return false;  // a chunk past its parent: unfinished or damaged
      if (is(hd, "LIST")) {
        if (size < 4 || !read_at(fd_, data, hd + 8, 4)) return false;
        if (is(hd + 8, "strl")) ++h.streams;
        if (!walk(data + 4, data + size, h, frames, sizes, depth + 1)) return false;
      } else if (is(hd, "strh") && size >= 36) {
        unsigned char s[36];
        if (!read_at(fd_, data, s, 36)) return false;
        h.video = h.video || is(s, "vids");
        h.scale = u32(s + 20), h.rate = u32(s + 24);
      } else if (is(hd, "strf") && size >= 20) {
        unsigned char b[20];
        if (!read_at(fd_, data, b, 20)) return false;
        h.width = static_cast<std::int32_t>(u32(b + 4));
        h.height = static_cast<std::int32_t>(u32(b + 8));
        h.bits = static_cast<std::uint16_t>(b[14] | (b[15] << 8));
        h.compression = u32(b + 16);
      } else if (hd[0] == '0' && hd[1] == '0' && (is(hd, "00dc") || is(hd, "00db"))) {
        frames.push_back(data);
        sizes.push_back(size);
      }
      off = next;
    }
    return true;
  }

 private:
  int fd_;
  std::uint64_t file_size_;
};

}  // namespace

std::unique_ptr<RawGreyAvi> RawGreyAvi::open(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return nullptr;
  std::unique_ptr<RawGreyAvi> avi(new RawGreyAvi);
  avi->fd_ = fd;  // closed by the destructor on every return below
  avi->path_ = path;
  struct stat st {};
  if (::fstat(fd, &st) != 0) return nullptr;
  const auto file_size = static_cast<std::uint64_t>(st.st_size);
  Parser parser(fd, file_size);
  Headers h;
  std::vector<std::uint32_t> sizes;
  // RIFF 'AVI ' then, for files over 1 GB (OpenDML), RIFF 'AVIX' parts.
  std::uint64_t off = 0;
  for (int part = 0; off + 12 <= file_size; ++part) {
    unsigned char hd[12];
    if (!read_at(fd, off, hd, 12) || !is(hd, "RIFF") || !is(hd + 8, part == 0 ? "AVI " : "AVIX")) return nullptr;
    const std::uint64_t end = off + 8 + u32(hd + 4);
    if (!parser.walk(off + 12, end, h, avi->offsets_, sizes, 0)) return nullptr;
    off = end + (end & 1u);
  }
  constexpr std::uint32_t kY800 = 'Y' | ('8' << 8) | ('0' << 16) | (std::uint32_t('0') << 24);
  constexpr std::uint32_t kGrey = 'G' | ('R' << 8) | ('E' << 16) | (std::uint32_t('Y') << 24);
  if (h.streams != 1 || !h.video || h.bits != 8 || (h.compression != kY800 && h.compression != kGrey)) return nullptr;
  if (h.width <= 0 || h.height <= 0 || h.width > 65536 || h.height > 65536 || avi->offsets_.empty()) return nullptr;
  const std::uint64_t frame_bytes = std::uint64_t(h.width) * std::uint64_t(h.height);
  for (const std::uint32_t s : sizes)
    if (s != frame_bytes) return nullptr;  // padded rows or an empty (dropped) frame: the codec path decides
  avi->size_ = cv::Size(h.width, h.height);
  avi->fps_ = h.scale > 0 ? double(h.rate) / double(h.scale) : 0.0;
  ::posix_fadvise(fd, 0, 0, POSIX_FADV_SEQUENTIAL);
  return avi;
}

RawGreyAvi::~RawGreyAvi() {
  if (fd_ >= 0) ::close(fd_);
}

void RawGreyAvi::read(std::size_t i, cv::Mat& out) const {
  if (i >= offsets_.size())
    throw FileError(path_, "frame " + std::to_string(i) + " out of range (" + std::to_string(offsets_.size()) + " frames)");
  out.create(size_, CV_8UC1);  // reuses the buffer when the size matches
  if (!out.isContinuous()) out = cv::Mat(size_, CV_8UC1);
  if (!read_at(fd_, offsets_[i], out.data, out.total()))
    throw FileError(path_, "cannot read frame " + std::to_string(i) + " (" + std::strerror(errno ? errno : EIO) + ")");
}

}  // namespace mcscan::io
