#include "mcscan/live/servo_interpolator.h"

#include <chrono>
#include <cmath>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"

namespace mcscan::live {

ServoInterpolator::ServoInterpolator(Robot& inner, double rate_hz, double frame_period_s)
    : inner_(inner), rate_hz_(rate_hz), period_s_(frame_period_s) {
  if (!(std::isfinite(rate_hz) && rate_hz > 0 && rate_hz <= 1000)) throw InvalidArgument("servo_rate_hz", "must be in (0, 1000] Hz");
  if (!(std::isfinite(frame_period_s) && frame_period_s > 0)) throw InvalidArgument("frame_period_s", "must be > 0");
  worker_ = std::thread([this] { run(); });
}

ServoInterpolator::~ServoInterpolator() {
  {
    std::lock_guard<std::mutex> l(m_);
    quit_ = true;
  }
  cv_.notify_all();
  worker_.join();
}

void ServoInterpolator::servo_cp(const Eigen::Isometry3d& goal) {
  std::lock_guard<std::mutex> l(m_);
  from_ = active_ ? last_ : goal;  // the first goal is sent as it is (the safety filter limited it)
  to_ = goal;
  t_from_ = wall_now_s();
  if (!active_) {
    last_ = goal;
    inner_.servo_cp(goal);
    ++sent_;
  }
  active_ = true;
  cv_.notify_all();
}

void ServoInterpolator::hold() {
  std::lock_guard<std::mutex> l(m_);
  active_ = false;
  inner_.hold();
}

void ServoInterpolator::run() {
  const auto step = std::chrono::duration<double>(1.0 / rate_hz_);
  auto next = std::chrono::steady_clock::now();
  std::unique_lock<std::mutex> l(m_);
  while (!quit_) {
    if (!active_) {
      cv_.wait(l, [this] { return quit_ || active_; });
      next = std::chrono::steady_clock::now();
      continue;
    }
    next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(step);
    if (cv_.wait_until(l, next, [this] { return quit_; })) break;
    if (!active_) continue;
    const double s = std::min(1.0, (wall_now_s() - t_from_) / period_s_);
    const Eigen::Isometry3d cmd = geometry::interpolate(from_, to_, s);
    if (!cmd.matrix().allFinite()) continue;  // never: both ends passed the safety filter
    last_ = cmd;
    inner_.servo_cp(cmd);
    ++sent_;
  }
}

}  // namespace mcscan::live
