#pragma once
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

namespace mcscan {

/// Progress callback passed into long library work: (done, total). Never required; may be empty.
using ProgressFn = std::function<void(std::size_t done, std::size_t total)>;

inline void report(const ProgressFn& fn, std::size_t done, std::size_t total) {
  if (fn) fn(done, total);
}

/// Terminal progress of one named phase ("2/3 writing"): a live bar when stderr is a terminal,
/// otherwise a plain line every `plain_every_s` seconds (and at the end), so logs of batch jobs
/// stay readable. A background ticker keeps the elapsed time moving (and the plain lines coming)
/// while the work sends no update, so no phase is silent; `total` 0 means "unknown" (elapsed
/// time only, e.g. a file being written). A phase that ends within 2 s prints nothing.
class ProgressBar {
 public:
  explicit ProgressBar(std::string label, double plain_every_s = 5.0);
  ~ProgressBar();
  ProgressBar(const ProgressBar&) = delete;
  ProgressBar& operator=(const ProgressBar&) = delete;

  void update(std::size_t done, std::size_t total, const std::string& extra = {});
  void finish();
  /// A callback bound to this bar.
  ProgressFn fn();

 private:
  void print_locked(double t, bool final);
  void tick();

  std::string label_;
  double plain_every_s_;
  bool tty_;
  bool finished_ = false;
  bool started_ = false;  // an update (or the ticker) printed something
  double start_s_;
  double last_print_s_ = -1e9;
  std::size_t last_done_ = 0, last_total_ = 0;
  std::string extra_;
  std::mutex mutex_;
  std::condition_variable wake_;
  bool stop_ = false;
  std::thread ticker_;
};

}  // namespace mcscan
