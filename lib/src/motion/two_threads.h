#pragma once
// The second thread of the motion estimator (internal): a FIFO of jobs and one-shot events
// between the two threads of a frame. Waits spin briefly before sleeping when the process may
// run on two CPUs or more (a sleeping thread takes tens of microseconds to wake, a few per cent
// of a 3 ms frame at every hand-over); on one CPU they never spin (the other thread could not
// run meanwhile). Wait totals are kept for the thread report (MotionEstimator::thread_times).
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>

namespace mcscan::motion::detail {

/// True when this thread may run on two CPUs or more (sched_getaffinity).
bool may_spin();
/// CPU seconds of the calling thread / of a running std::thread.
double thread_cpu_s();
double thread_cpu_s(std::thread& t);

/// Spins (with a pause) up to ~spin_us while ready() is false; returns ready().
bool spin_until(const std::function<bool()>& ready, bool spin);

/// Set once per frame by one thread, waited for by the other; fail() passes an exception on.
class Event {
 public:
  void reset();
  void set() { finish(1, nullptr); }
  void fail(std::exception_ptr e) { finish(2, std::move(e)); }
  bool done() const { return state_.load(std::memory_order_acquire) != 0; }
  /// Returns once set (rethrows what fail() passed); adds the blocked wall time to `waited_s`.
  void wait(bool spin, double& waited_s);

 private:
  void finish(int state, std::exception_ptr e);
  std::atomic<int> state_{0};  // 0 pending, 1 set, 2 failed
  std::exception_ptr error_;
  std::mutex mutex_;
  std::condition_variable cv_;
};

/// One worker thread running the posted jobs in order. A job that throws does not stop the
/// queue (later jobs run; the first exception is rethrown by the next wait()).
class Helper {
 public:
  explicit Helper(bool spin);
  ~Helper();  // jobs not started are dropped
  Helper(const Helper&) = delete;
  Helper& operator=(const Helper&) = delete;

  /// Queues a job; returns its ticket.
  std::uint64_t post(std::function<void()> job);
  /// Returns when the job of `ticket` and all before it have run; rethrows a job's exception.
  void wait(std::uint64_t ticket);
  void wait_all() { wait(posted_); }
  /// wait_all, exceptions swallowed (cleaning up after an error).
  void drain() noexcept;
  /// Runs body(0..n-1) on the calling thread and, when it has no job meanwhile, on the worker
  /// (each takes the next index left); returns when all have run; rethrows the first exception.
  void share(int n, const std::function<void(int)>& body);

  bool spin() const { return spin_; }
  double idle_s() const { return idle_s_.load(std::memory_order_relaxed); }  // no job and no shared band
  double waited_s() const { return waited_s_; }                               // wait() blocked (caller)
  double cpu_s();                                                             // the worker's CPU
  double& event_wait_s() { return event_wait_s_; }  // the worker's Event waits (its jobs add them)

 private:
  void loop();
  bool run_shared();  // one index of the shared work, if any is left (worker and caller)
  bool has_shared() const { return shared_ready_.load(std::memory_order_acquire); }
  const bool spin_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> jobs_;
  std::atomic<std::uint64_t> queued_{0}, done_{0};
  std::uint64_t posted_ = 0;  // the caller's count
  bool stop_ = false;
  std::exception_ptr error_;
  const std::function<void(int)>* shared_ = nullptr;  // guarded by mutex_
  int shared_n_ = 0, shared_next_ = 0;
  std::atomic<int> shared_done_{0};
  std::atomic<bool> shared_ready_{false};  // indices left
  std::exception_ptr shared_error_;
  std::atomic<double> idle_s_{0};
  double waited_s_ = 0, event_wait_s_ = 0;
  std::thread thread_;  // last: started when the rest is ready
};

}  // namespace mcscan::motion::detail
