#include "mcscan/io/atomic_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/io/media.h"

namespace fs = std::filesystem;

namespace mcscan::io {

std::string temporary_path_for(const std::string& path) {
  static std::atomic<unsigned> counter{0};
  const fs::path p(path);
  std::string name = ".";
  name.append(p.filename().string()).append(".tmp-").append(std::to_string(::getpid())).append("-").append(std::to_string(counter++));
  return (p.parent_path() / name).string();
}

bool sync_fd(int fd) { return ::fdatasync(fd) == 0 || errno == EINVAL || errno == EROFS; }  // EINVAL: pipes, special files

void commit_temporary(const std::string& tmp, const std::string& path) {
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw FileError(path, "cannot rename the finished file into place: " + ec.message());
  }
}

void write_text_atomic(const std::string& path, std::string_view text, bool sync) {
  const std::string tmp = temporary_path_for(path);
  std::FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) throw FileError(path, std::string("cannot write: ") + std::strerror(errno));
  const bool wrote = std::fwrite(text.data(), 1, text.size(), f) == text.size() && std::fflush(f) == 0 && (!sync || sync_fd(::fileno(f)));
  const int err = errno;
  const bool closed = std::fclose(f) == 0;
  if (!wrote || !closed) {
    const int close_err = errno;
    std::error_code ec;
    fs::remove(tmp, ec);
    throw FileError(path, std::string("cannot write: ") + std::strerror(wrote ? close_err : err));
  }
  commit_temporary(tmp, path);
}

void write_image_atomic(const std::string& path, const cv::Mat& image, bool sync) {
  std::vector<unsigned char> buf;
  const std::string ext = fs::path(path).extension().string();
  bool ok = false;
  try {
    ok = !image.empty() && encode_image(ext.empty() ? ".png" : ext, image, buf);
  } catch (const cv::Exception& e) {
    throw FileError(path, std::string("cannot encode the image: ") + e.what());
  }
  if (!ok) throw FileError(path, "cannot encode the image (unknown extension '" + ext + "'?)");
  write_bytes_atomic(path, std::string_view(reinterpret_cast<const char*>(buf.data()), buf.size()), sync);
}

AtomicOutput::AtomicOutput(std::string path) : path_(std::move(path)), tmp_(temporary_path_for(path_)) {
  out_.open(tmp_, std::ios::binary | std::ios::trunc);
  if (!out_) throw FileError(path_, std::string("cannot write: ") + std::strerror(errno));
}

AtomicOutput::~AtomicOutput() {
  if (committed_) return;
  out_.close();
  std::error_code ec;
  fs::remove(tmp_, ec);
}

void AtomicOutput::commit() {
  if (committed_) return;
  out_.flush();
  const bool ok = static_cast<bool>(out_);
  out_.close();
  if (!ok || out_.fail()) throw FileError(path_, "write failed (disk full?)");
  // ofstream has no fsync: reopen the finished temporary and sync it before the rename.
  const int fd = ::open(tmp_.c_str(), O_RDONLY);
  const bool synced = fd >= 0 && ::fsync(fd) == 0;
  if (fd >= 0) ::close(fd);
  if (!synced) throw FileError(path_, std::string("cannot sync: ") + std::strerror(errno));
  commit_temporary(tmp_, path_);
  committed_ = true;
}

}  // namespace mcscan::io
