#pragma once
// Crash-consistent output: a file is written to a temporary name beside it, flushed, checked and
// renamed over the final name, so a reader never sees a half-written file and a failed write never
// replaces an existing one.
#include <fstream>
#include <opencv2/core.hpp>
#include <string>
#include <string_view>

namespace mcscan::io {

/// Writes `text` to `path` atomically. Throws FileError naming the path on any write error
/// (including a full disk).
/// `sync` (default) also fsyncs before the rename (survives a power loss, not only a killed process).
void write_text_atomic(const std::string& path, std::string_view text, bool sync = true);
/// The same for any bytes (an encoded image, a binary mesh...).
inline void write_bytes_atomic(const std::string& path, std::string_view bytes, bool sync = true) {
  write_text_atomic(path, bytes, sync);
}
/// Encodes `image` by the extension of `path` (.png, .jpg...) and writes it atomically.
/// Throws FileError when it cannot be encoded or written.
void write_image_atomic(const std::string& path, const cv::Mat& image, bool sync = true);

/// A temporary name beside `path` (same folder, so the rename is atomic), unique per process and call.
std::string temporary_path_for(const std::string& path);

/// Renames `tmp` over `path`. Throws FileError naming `path` on failure (and removes `tmp`).
void commit_temporary(const std::string& tmp, const std::string& path);

/// Writes `path` through a stream on a temporary file: `out() << ...; commit();`. commit() checks
/// every write (stream state, flush, fsync) and renames; without commit() (an exception) the
/// temporary is removed and an existing `path` is left as it was.
class AtomicOutput {
 public:
  explicit AtomicOutput(std::string path);
  ~AtomicOutput();
  AtomicOutput(const AtomicOutput&) = delete;
  AtomicOutput& operator=(const AtomicOutput&) = delete;
  std::ostream& out() { return out_; }
  void commit();
  const std::string& path() const { return path_; }

 private:
  std::string path_, tmp_;
  std::ofstream out_;
  bool committed_ = false;
};

/// fsyncs an open file descriptor's data; returns false (errno set) on failure.
bool sync_fd(int fd);

}  // namespace mcscan::io
