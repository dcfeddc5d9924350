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

namespace {
// Until ready(): spins first (when allowed), then sleeps on cv; adds the time blocked to waited_s.
void block_until(const std::function<bool()>& ready, bool spin, std::mutex& m, std::condition_variable& cv,
                 double& waited_s) {
  if (ready()) return;
  const auto t0 = Clock::now();
  if (!spin_until(ready, spin)) {
    std::unique_lock<std::mutex> lock(m);
    cv.wait(lock, ready);
  }
  waited_s += seconds_since(t0);
}
}  // namespace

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
  block_until([this] { return done(); }, spin, mutex_, cv_, waited_s);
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
  block_until([&] { return done_.load(std::memory_order_acquire) >= ticket; }, spin_, mutex_, cv_, waited_s_);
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

bool Helper::run_shared() {
  const std::function<void(int)>* body = nullptr;
  int i = 0;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!shared_ || shared_next_ >= shared_n_) return false;
    body = shared_;
    i = shared_next_++;
    if (shared_next_ == shared_n_) shared_ready_.store(false, std::memory_order_release);
  }
  try {
    (*body)(i);
  } catch (...) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!shared_error_) shared_error_ = std::current_exception();
  }
  shared_done_.fetch_add(1, std::memory_order_acq_rel);  // the caller waits for all before `body` goes
  cv_.notify_all();
  return true;
}

void Helper::share(int n, const std::function<void(int)>& body) {
  if (n <= 0) return;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    shared_ = &body;
    shared_n_ = n;
    shared_next_ = 0;
    shared_done_.store(0, std::memory_order_relaxed);
    shared_ready_.store(true, std::memory_order_release);
  }
  cv_.notify_all();
  while (run_shared()) {
  }
  block_until([&] { return shared_done_.load(std::memory_order_acquire) >= n; }, spin_, mutex_, cv_, waited_s_);
  std::exception_ptr e;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    shared_ = nullptr;
    e = std::exchange(shared_error_, nullptr);
  }
  if (e) std::rethrow_exception(e);
}

void Helper::loop() {
  std::uint64_t taken = 0;
  for (;;) {
    std::function<void()> job;
    {
      const auto t0 = Clock::now();
      auto ready = [&] { return queued_.load(std::memory_order_acquire) > taken || has_shared(); };
      double shared_s = 0;  // time in the caller's shared bands (work, not idle)
      std::unique_lock<std::mutex> lock(mutex_);
      for (;;) {  // shared work of the caller first (it waits for it), then the next job
        lock.unlock();
        spin_until(ready, spin_);
        const auto s0 = Clock::now();
        bool ran = false;
        while (run_shared()) ran = true;
        if (ran) shared_s += seconds_since(s0);
        lock.lock();
        cv_.wait(lock, [&] { return stop_ || !jobs_.empty() || (shared_ && shared_next_ < shared_n_); });
        if (stop_ || !jobs_.empty()) break;
      }
      if (stop_) return;
      job = std::move(jobs_.front());
      jobs_.pop_front();
      ++taken;
      idle_s_.store(idle_s_.load(std::memory_order_relaxed) + seconds_since(t0) - shared_s, std::memory_order_relaxed);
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
