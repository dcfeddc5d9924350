#include "mcscan/core/progress.h"

#include <unistd.h>

#include <chrono>
#include <cstdio>

namespace mcscan {
namespace {
double now_s() {
  using namespace std::chrono;
  return duration<double>(steady_clock::now().time_since_epoch()).count();
}
}  // namespace

ProgressBar::ProgressBar(std::string label, double plain_every_s)
    : label_(std::move(label)), plain_every_s_(plain_every_s), tty_(isatty(STDERR_FILENO) != 0),
      start_s_(now_s()) {
  ticker_ = std::thread([this] { tick(); });
}

ProgressBar::~ProgressBar() {
  finish();
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  if (ticker_.joinable()) ticker_.join();
}

// The ticker: after 2 s without a line, keep one coming (every 0.5 s on a terminal, every
// plain_every_s otherwise) with the last counts and the elapsed time.
void ProgressBar::tick() {
  std::unique_lock lock(mutex_);
  const double every = tty_ ? 0.5 : plain_every_s_;
  while (!stop_) {
    wake_.wait_for(lock, std::chrono::duration<double>(tty_ ? 0.5 : std::min(1.0, every)));
    if (stop_ || finished_) continue;
    const double t = now_s();
    if (t - start_s_ < 2.0 || t - last_print_s_ < every) continue;
    print_locked(t, false);
  }
}

void ProgressBar::print_locked(double t, bool final) {
  last_print_s_ = t;
  started_ = true;
  const double elapsed = t - start_s_;
  const bool known = last_total_ > 0;
  const double frac = known ? static_cast<double>(last_done_) / static_cast<double>(last_total_) : 0.0;
  if (tty_) {
    std::string counts;
    if (known) {
      constexpr int kWidth = 30;
      std::string bar(static_cast<std::size_t>(frac * kWidth + 0.5), '#');
      bar.resize(kWidth, '.');
      counts = "[" + bar + "] " + std::to_string(last_done_) + "/" + std::to_string(last_total_);
    }
    std::fprintf(stderr, "\r%s %s %5.1fs %s\033[K%s", label_.c_str(), counts.c_str(), elapsed, extra_.c_str(),
                 final ? "\n" : "");
    std::fflush(stderr);
  } else if (known) {
    std::fprintf(stderr, "%s: %zu/%zu (%.0f%%) %.1fs %s\n", label_.c_str(), last_done_, last_total_, 100.0 * frac,
                 elapsed, extra_.c_str());
  } else {
    std::fprintf(stderr, "%s: %.1fs%s %s\n", label_.c_str(), elapsed, final ? " done" : "", extra_.c_str());
  }
}

void ProgressBar::update(std::size_t done, std::size_t total, const std::string& extra) {
  std::lock_guard lock(mutex_);
  if (finished_) return;
  last_done_ = done;
  last_total_ = total;
  extra_ = extra;
  const double t = now_s();
  const bool end = total > 0 && done >= total;
  // A phase shorter than 2 s stays silent (the ticker's rule too): only slow steps show progress.
  const bool early = !started_ && t - start_s_ < 2.0;
  if (end && early) {
    finished_ = true;
    return;
  }
  if (!end && (early || t - last_print_s_ < (tty_ ? 0.05 : plain_every_s_))) return;
  print_locked(t, end);
  if (end) finished_ = true;
}

void ProgressBar::finish() {
  std::lock_guard lock(mutex_);
  if (finished_) return;
  finished_ = true;
  // A phase that printed anything ends with its final line (count, or elapsed time).
  if (started_ || now_s() - start_s_ >= 2.0) print_locked(now_s(), true);
}

ProgressFn ProgressBar::fn() {
  return [this](std::size_t d, std::size_t n) { update(d, n); };
}

}  // namespace mcscan
