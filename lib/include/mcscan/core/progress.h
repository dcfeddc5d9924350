#pragma once
#include <cstddef>
#include <functional>
#include <string>

namespace mcscan {

/// Progress callback passed into long library work: (done, total). Never required; may be empty.
using ProgressFn = std::function<void(std::size_t done, std::size_t total)>;

inline void report(const ProgressFn& fn, std::size_t done, std::size_t total) {
  if (fn) fn(done, total);
}

/// Terminal progress: a live bar when stderr is a terminal, otherwise a plain line every
/// `plain_every_s` seconds (and at the end), so logs of batch jobs stay readable.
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
  std::string label_;
  double plain_every_s_;
  bool tty_;
  bool finished_ = false;
  double start_s_;
  double last_print_s_ = -1e9;
  std::size_t last_done_ = 0, last_total_ = 0;
};

}  // namespace mcscan
