#pragma once
// A small persistent thread pool for splitting one image's rows into bands (renderer, probe
// overlay): the workers live as long as the pool, so a frame costs two wake-ups, not thread
// creation. Internal to the sim module.
#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace mcscan::sim::detail {

class RowPool {
 public:
  /// `threads` in total, the caller included: threads - 1 workers are started.
  explicit RowPool(int threads) {
    for (int i = 1; i < threads; ++i) workers_.emplace_back([this] { work(); });
  }
  ~RowPool() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    for (auto& w : workers_) w.join();
  }
  RowPool(const RowPool&) = delete;
  RowPool& operator=(const RowPool&) = delete;

  int threads() const { return static_cast<int>(workers_.size()) + 1; }

  /// Calls task(i) once for every i in [0, n), spread over the workers and the caller, and
  /// returns when all have finished; rethrows the first exception a task threw. Not reentrant.
  void run(int n, const std::function<void(int)>& task) {
    if (n <= 0) return;
    if (workers_.empty() || n == 1) {
      for (int i = 0; i < n; ++i) task(i);
      return;
    }
    {
      std::lock_guard<std::mutex> lock(mutex_);
      task_ = &task;
      n_ = n;
      next_.store(0);
      busy_ = static_cast<int>(workers_.size());
      error_ = nullptr;
      ++generation_;
    }
    wake_.notify_all();
    drain();
    std::unique_lock<std::mutex> lock(mutex_);
    done_.wait(lock, [this] { return busy_ == 0; });
    task_ = nullptr;
    if (error_) std::rethrow_exception(error_);
  }

  /// Splits rows [0, rows) into about `bands_per_thread` bands per thread (load balance: rows
  /// differ in cost) and calls band(first_row, end_row) for each.
  void run_rows(int rows, const std::function<void(int, int)>& band, int bands_per_thread = 4) {
    const int n = std::clamp(threads() == 1 ? 1 : threads() * bands_per_thread, 1, std::max(1, rows));
    run(n, [&](int i) { band(static_cast<int>(static_cast<long>(rows) * i / n), static_cast<int>(static_cast<long>(rows) * (i + 1) / n)); });
  }

 private:
  void drain() {
    for (int i = next_.fetch_add(1); i < n_; i = next_.fetch_add(1)) {
      try {
        (*task_)(i);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mutex_);
        if (!error_) error_ = std::current_exception();
      }
    }
  }
  void work() {
    std::uint64_t seen = 0;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
        if (stop_) return;
        seen = generation_;
      }
      drain();
      {
        std::lock_guard<std::mutex> lock(mutex_);
        --busy_;
      }
      done_.notify_one();
    }
  }

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(int)>* task_ = nullptr;
  int n_ = 0;
  std::atomic<int> next_{0};
  int busy_ = 0;
  std::uint64_t generation_ = 0;
  bool stop_ = false;
  std::exception_ptr error_;
};

}  // namespace mcscan::sim::detail
