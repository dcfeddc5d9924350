#pragma once
// zlib compression of a sequence's pixel data on several threads, as one ordinary zlib stream
// (any inflater reads it: PLUS, ITK, 3D Slicer).
#include <cstddef>
#include <memory>
#include <string>

namespace mcscan::ultrasound {

struct DeflateOptions {
  int level = 1;                        // zlib level (1 = Z_BEST_SPEED, as PLUS writes sequences)
  int threads = 0;                      // 0: thread_budget (MCSCAN_THREADS or the CPUs this process may use)
  std::size_t block_bytes = 1u << 20;   // input block one thread deflates (bytes); the output depends on it

  /// Throws InvalidArgument naming the field (level 0..9, threads >= 0, block_bytes >= 64 KiB).
  void validate() const;
};

/// A zlib stream built while its input arrives: each full block is deflated on a worker thread
/// (thread budget >= 2) while the caller produces the next; finish() deflates what is left and
/// joins the blocks. The same bytes as deflate_parallel on the whole input.
class DeflateStream {
 public:
  explicit DeflateStream(const DeflateOptions& opt = {});
  ~DeflateStream();  // stops the workers (an unfinished stream is discarded)
  DeflateStream(const DeflateStream&) = delete;
  DeflateStream& operator=(const DeflateStream&) = delete;

  void append(const unsigned char* data, std::size_t n);
  /// The zlib stream of everything appended; the stream is spent afterwards.
  std::string finish();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// pigz's method: the input in blocks, each deflated raw with the 32 KiB before it as dictionary
/// and ended on a byte boundary, joined under one zlib header with the Adler-32 of the whole.
/// The bytes depend on the level and block size only, never on the thread count.
std::string deflate_parallel(const unsigned char* data, std::size_t n, const DeflateOptions& opt = {});

}  // namespace mcscan::ultrasound
