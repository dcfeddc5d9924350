#include "two_threads.h"

#include <chrono>
#include <pthread.h>
#include <sched.h>
#include <time.h>

#include <utility>

namespace mcscan::motion::detail {

namespace {
using Clock = std::chrono::steady_clock;
constexpr auto kSpin = std::chrono::microseconds(150);  // ~5 % of a two-core frame

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }
inline void pause() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  asm volatile("yield");
#endif
}
double cpu_of(clockid_t id) {
  timespec ts{};
  if (clock_gettime(id, &ts) != 0) return 0;
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}
}  // namespace

bool may_spin() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) != 0) return false;
  return CPU_COUNT(&set) >= 2;
}

double thread_cpu_s() { return cpu_of(CLOCK_THREAD_CPUTIME_ID); }
double thread_cpu_s(std::thread& t) {
  clockid_t id;
  if (!t.joinable() || pthread_getcpuclockid(t.native_handle(), &id) != 0) return 0;
  return cpu_of(id);
}

bool spin_until(const std::function<bool()>& ready, bool spin) {
  if (ready()) return true;
  if (!spin) return false;
  const auto end = Clock::now() + kSpin;
  for (;;) {
    for (int i = 0; i < 64; ++i) {
      pause();
      if (ready()) return true;
    }
    if (Clock::now() > end) return ready();
  }
}

void Event::reset() {
  std::lock_guard<std::mutex> lock(mutex_);
  state_.store(0, std::memory_order_relaxed);
  error_ = nullptr;
}

void Event::finish(int state, std::exception_ptr e) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (state_.load(std::memory_order_relaxed) != 0) return;  // the first outcome stays
    error_ = std::move(e);
    state_.store(state, std::memory_order_release);
  }
  cv_.notify_all();
}

void Event::wait(bool spin, double& waited_s) {
  if (!done()) {
    const auto t0 = Clock::now();
    if (!spin_until([this] { return done(); }, spin)) {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait(lock, [this] { return done(); });
    }
    waited_s += seconds_since(t0);
  }
  if (state_.load(std::memory_order_acquire) == 2) {
    std::lock_guard<std::mutex> lock(mutex_);
    std::rethrow_exception(error_);
  }
}

Helper::Helper(bool spin) : spin_(spin), thread_([this] { loop(); }) {}

Helper::~Helper() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

std::uint64_t Helper::post(std::function<void()> job) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    jobs_.push_back(std::move(job));
    queued_.store(++posted_, std::memory_order_release);
  }
  cv_.notify_all();
  return posted_;
}

void Helper::wait(std::uint64_t ticket) {
  auto ready = [&] { return done_.load(std::memory_order_acquire) >= ticket; };
  if (!ready()) {
    const auto t0 = Clock::now();
    if (!spin_until(ready, spin_)) {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait(lock, ready);
    }
    waited_s_ += seconds_since(t0);
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (error_) std::rethrow_exception(std::exchange(error_, nullptr));
}

void Helper::drain() noexcept {
  try {
    wait_all();
  } catch (...) {
  }
}

double Helper::cpu_s() { return thread_cpu_s(thread_); }

void Helper::loop() {
  std::uint64_t taken = 0;
  for (;;) {
    std::function<void()> job;
    {
      const auto t0 = Clock::now();
      spin_until([&] { return queued_.load(std::memory_order_acquire) > taken; }, spin_);
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
      if (stop_) return;
      job = std::move(jobs_.front());
      jobs_.pop_front();
      ++taken;
      idle_s_.store(idle_s_.load(std::memory_order_relaxed) + seconds_since(t0), std::memory_order_relaxed);
    }
    try {
      job();
    } catch (...) {
      std::lock_guard<std::mutex> lock(mutex_);
      if (!error_) error_ = std::current_exception();
    }
    {
      std::lock_guard<std::mutex> lock(mutex_);
      done_.store(taken, std::memory_order_release);
    }
    cv_.notify_all();
  }
}

}  // namespace mcscan::motion::detail
