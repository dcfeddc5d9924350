#include "mcscan/io/prefetch.h"

#include <algorithm>

#include "mcscan/core/error.h"

namespace mcscan::io {

FramePrefetcher::FramePrefetcher(Recording& recording, std::size_t first, std::size_t end, std::size_t depth)
    : rec_(recording), first_(first), end_(std::max(first, end)), slots_(std::max<std::size_t>(2, depth)) {
  thread_ = std::thread([this] { run(); });
}

FramePrefetcher::~FramePrefetcher() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void FramePrefetcher::run() {
  const std::size_t n = end_ - first_;
  for (std::size_t k = 0; k < n; ++k) {
    Slot* slot = nullptr;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      // A slot is free when it is neither queued nor held by the caller.
      cv_.wait(lock, [&] { return stop_ || produced_ - consumed_ + (holding_ ? 1 : 0) < slots_.size(); });
      if (stop_) return;
      slot = &slots_[k % slots_.size()];
    }
    try {
      slot->index = first_ + k;
      rec_.read(slot->index, slot->left, slot->right);  // decodes into the slot's buffers
    } catch (...) {
      std::lock_guard<std::mutex> lock(mutex_);
      error_ = std::current_exception();
      cv_.notify_all();
      return;
    }
    {
      std::lock_guard<std::mutex> lock(mutex_);
      ++produced_;
    }
    cv_.notify_all();
  }
}

bool FramePrefetcher::next(std::size_t& index, cv::Mat& left, cv::Mat& right) {
  std::unique_lock<std::mutex> lock(mutex_);
  if (holding_) holding_ = false;  // the caller is done with the previous slot
  cv_.notify_all();
  if (consumed_ == end_ - first_) return false;
  cv_.wait(lock, [&] { return produced_ > consumed_ || error_; });
  if (produced_ == consumed_ && error_) std::rethrow_exception(error_);
  const Slot& s = slots_[consumed_ % slots_.size()];
  ++consumed_;
  holding_ = true;
  index = s.index;
  left = s.left;  // shares the buffer (no copy)
  right = s.right;
  return true;
}

}  // namespace mcscan::io
