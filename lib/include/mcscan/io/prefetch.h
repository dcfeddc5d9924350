#pragma once
// Decoding overlapped with processing: a background thread reads the frames of a recording, in
// order, into a few reused buffers (a bounded queue), while the caller works on the previous
// ones. With two cores decode and estimation run in parallel; on one core the cost is a context
// switch per frame. Buffers are reused, so there is no allocation (and no page faults) per frame.
#include <condition_variable>
#include <cstddef>
#include <exception>
#include <mutex>
#include <opencv2/core.hpp>
#include <thread>
#include <vector>

#include "mcscan/io/recording.h"

namespace mcscan::io {

class FramePrefetcher {
 public:
  /// Reads frames [first, end) of `recording` (which must outlive this object and is used only
  /// by the reader thread until this object is destroyed). depth >= 2 buffers.
  FramePrefetcher(Recording& recording, std::size_t first, std::size_t end, std::size_t depth = 3);
  /// Stops the reader and waits for it.
  ~FramePrefetcher();
  FramePrefetcher(const FramePrefetcher&) = delete;
  FramePrefetcher& operator=(const FramePrefetcher&) = delete;

  /// The next frame pair, in order; false after the last one. The images stay valid until the
  /// next call. Rethrows what the reader threw (e.g. FileError for an undecodable frame).
  bool next(std::size_t& index, cv::Mat& left, cv::Mat& right);

 private:
  struct Slot {
    cv::Mat left, right;
    std::size_t index = 0;
  };
  void run();

  Recording& rec_;
  std::size_t first_, end_;
  std::vector<Slot> slots_;
  std::size_t produced_ = 0, consumed_ = 0;  // frames filled / handed out
  bool holding_ = false;                     // the caller holds slot (consumed_ - 1)
  bool stop_ = false;
  std::exception_ptr error_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::thread thread_;
};

}  // namespace mcscan::io
