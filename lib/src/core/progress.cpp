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
      start_s_(now_s()) {}

ProgressBar::~ProgressBar() {
  if (tty_ && last_total_ > 0 && !finished_) std::fputc('\n', stderr);
}

void ProgressBar::update(std::size_t done, std::size_t total, const std::string& extra) {
  last_done_ = done;
  last_total_ = total;
  const double t = now_s();
  const double frac = total ? static_cast<double>(done) / static_cast<double>(total) : 0.0;
  const double elapsed = t - start_s_;
  if (tty_) {
    if (t - last_print_s_ < 0.05 && done < total) return;
    last_print_s_ = t;
    constexpr int kWidth = 30;
    const int fill = static_cast<int>(frac * kWidth + 0.5);
    std::string bar(static_cast<std::size_t>(fill), '#');
    bar.resize(kWidth, '.');
    std::fprintf(stderr, "\r%s [%s] %zu/%zu %5.1fs %s\033[K", label_.c_str(), bar.c_str(), done,
                 total, elapsed, extra.c_str());
    std::fflush(stderr);
  } else {
    if (t - last_print_s_ < plain_every_s_ && done < total) return;
    if (done >= total && finished_) return;
    last_print_s_ = t;
    std::fprintf(stderr, "%s: %zu/%zu (%.0f%%) %.1fs %s\n", label_.c_str(), done, total,
                 100.0 * frac, elapsed, extra.c_str());
  }
  if (done >= total) finish();
}

void ProgressBar::finish() {
  if (finished_) return;
  finished_ = true;
  if (tty_ && last_total_ > 0) std::fputc('\n', stderr);
}

ProgressFn ProgressBar::fn() {
  return [this](std::size_t d, std::size_t n) { update(d, n); };
}

}  // namespace mcscan
