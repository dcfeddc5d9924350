#include "mcscan/ultrasound/deflate.h"

#include <zlib.h>

#include <algorithm>
#include <condition_variable>
#include <deque>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"

namespace mcscan::ultrasound {
namespace {

constexpr std::size_t kWindow = 32768;  // deflate's window: the dictionary a block may refer back into

// One block of input with the window before it, and once deflated its raw bytes (ending on a
// byte boundary; the last one final) and the Adler-32 of its input.
struct Block {
  std::vector<unsigned char> dictionary, input;
  bool last = false;
  std::string bytes;
  uLong adler = 1;
  std::size_t size = 0;  // input bytes
};

void deflate_block(Block& b, int level) {
  z_stream zs{};
  if (deflateInit2(&zs, level, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY) != Z_OK) throw InvariantError("deflateInit2 failed");
  if (!b.dictionary.empty() && deflateSetDictionary(&zs, b.dictionary.data(), static_cast<uInt>(b.dictionary.size())) != Z_OK) {
    deflateEnd(&zs);
    throw InvariantError("deflateSetDictionary failed");
  }
  b.size = b.input.size();
  b.adler = adler32(1, b.input.data(), static_cast<uInt>(b.size));
  b.bytes.resize(deflateBound(&zs, static_cast<uLong>(b.input.size())) + 64);  // + the sync flush's empty stored block
  zs.next_in = b.input.data();
  zs.avail_in = static_cast<uInt>(b.input.size());
  int ret = Z_OK;
  do {
    if (zs.total_out == b.bytes.size()) b.bytes.resize(b.bytes.size() * 2);
    zs.next_out = reinterpret_cast<unsigned char*>(b.bytes.data()) + zs.total_out;
    zs.avail_out = static_cast<uInt>(b.bytes.size() - zs.total_out);
    ret = deflate(&zs, b.last ? Z_FINISH : Z_SYNC_FLUSH);
    if (ret == Z_STREAM_ERROR) break;
  } while (b.last ? ret != Z_STREAM_END : (zs.avail_out == 0 || zs.avail_in > 0));
  b.bytes.resize(zs.total_out);
  deflateEnd(&zs);
  if (ret == Z_STREAM_ERROR) throw InvariantError("deflate failed");
  std::vector<unsigned char>().swap(b.input);  // only the output is kept
  std::vector<unsigned char>().swap(b.dictionary);
}

// RFC 1950 header: deflate, 32 KiB window, the level's FLEVEL, FCHECK so that the pair is a multiple of 31.
std::string zlib_header(int level) {
  const unsigned cmf = 0x78;
  unsigned flg = (level < 2 ? 0u : level < 6 ? 1u : level == 6 ? 2u : 3u) << 6;
  flg += 31 - (cmf * 256 + flg) % 31;
  return std::string{static_cast<char>(cmf), static_cast<char>(flg)};
}

}  // namespace

void DeflateOptions::validate() const {
  if (level < 0 || level > 9) throw InvalidArgument("level", "must be a zlib level 0..9 (got " + std::to_string(level) + ")");
  if (threads < 0) throw InvalidArgument("threads", "must be >= 0 (0: the thread budget)");
  if (block_bytes < (64u << 10) || block_bytes > (1u << 30)) throw InvalidArgument("block_bytes", "must be 64 KiB..1 GiB");
}

struct DeflateStream::Impl {
  DeflateOptions opt;
  std::deque<Block> blocks;  // stable addresses: workers fill blocks while more are appended
  std::size_t queued = 0;    // blocks handed out to be deflated (in order)
  std::size_t done = 0;
  std::size_t next = 0;      // the next block to deflate, shared by the workers and finish()
  std::exception_ptr failure;
  bool stopping = false;
  std::mutex m;
  std::condition_variable work, finished;
  std::vector<std::thread> workers;

  // Deflates queued blocks until none is waiting; `lock` is held on entry and exit.
  void drain(std::unique_lock<std::mutex>& lock) {
    while (next < queued && !stopping) {
      Block& b = blocks[next++];
      lock.unlock();
      std::exception_ptr e;
      try {
        deflate_block(b, opt.level);
      } catch (...) {
        e = std::current_exception();
      }
      lock.lock();
      if (e && !failure) failure = e;
      ++done;
      finished.notify_all();
    }
  }

  void run() {
    std::unique_lock lock(m);
    while (!stopping) {
      drain(lock);
      if (!stopping) work.wait(lock);
    }
  }
};

DeflateStream::DeflateStream(const DeflateOptions& opt) : impl_(std::make_unique<Impl>()) {
  opt.validate();
  impl_->opt = opt;
  const int threads = opt.threads > 0 ? opt.threads : thread_budget(8);
  for (int t = 1; t < threads; ++t) impl_->workers.emplace_back([this] { impl_->run(); });
  impl_->blocks.emplace_back();
  impl_->blocks.back().input.reserve(opt.block_bytes);
}

DeflateStream::~DeflateStream() {
  {
    std::lock_guard lock(impl_->m);
    impl_->stopping = true;
  }
  impl_->work.notify_all();
  for (auto& t : impl_->workers) t.join();
}

void DeflateStream::append(const unsigned char* data, std::size_t n) {
  Impl& s = *impl_;
  while (n > 0) {
    Block& cur = s.blocks.back();
    const std::size_t take = std::min(n, s.opt.block_bytes - cur.input.size());
    cur.input.insert(cur.input.end(), data, data + take);
    data += take, n -= take;
    if (cur.input.size() < s.opt.block_bytes) break;
    // Full: the next block starts with this one's last 32 KiB as its dictionary.
    Block next;
    next.dictionary.assign(cur.input.end() - static_cast<std::ptrdiff_t>(kWindow), cur.input.end());
    next.input.reserve(s.opt.block_bytes);
    {
      std::lock_guard lock(s.m);
      s.blocks.push_back(std::move(next));
      ++s.queued;  // the full block, now second to last
    }
    s.work.notify_one();
    if (s.workers.empty()) {  // one thread: deflate it now (memory stays one block)
      std::unique_lock lock(s.m);
      s.drain(lock);
    }
  }
}

std::string DeflateStream::finish() {
  Impl& s = *impl_;
  std::unique_lock lock(s.m);
  s.blocks.back().last = true;
  ++s.queued;
  s.work.notify_all();
  s.drain(lock);  // this thread helps with what is left
  s.finished.wait(lock, [&] { return s.done == s.queued; });
  if (s.failure) std::rethrow_exception(s.failure);
  std::size_t total = 6;
  for (const Block& b : s.blocks) total += b.bytes.size();
  std::string out = zlib_header(s.opt.level);
  out.reserve(total);
  uLong adler = 1;
  for (const Block& b : s.blocks) {
    out += b.bytes;
    adler = adler32_combine(adler, b.adler, static_cast<z_off_t>(b.size));
  }
  for (int shift = 24; shift >= 0; shift -= 8) out += static_cast<char>((adler >> shift) & 0xff);  // big-endian
  return out;
}

std::string deflate_parallel(const unsigned char* data, std::size_t n, const DeflateOptions& opt) {
  DeflateStream s(opt);
  s.append(data, n);
  return s.finish();
}

}  // namespace mcscan::ultrasound
