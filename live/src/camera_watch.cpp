#include "mcscan/live/camera_watch.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>

#include "mcscan/live/session_clock.h"

namespace mcscan::live {

CameraWatch::CameraWatch(Robot& robot, const StereoSource& camera, double hold_after_s)
    : robot_(robot), camera_(camera), hold_after_s_(hold_after_s), last_arrival_s_(session_now_s()) {
  worker_ = std::thread([this] { run(); });
}

CameraWatch::~CameraWatch() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    quit_ = true;
  }
  cv_.notify_all();
  worker_.join();
}

void CameraWatch::frame(double arrival_s) {
  std::lock_guard<std::mutex> lock(mu_);
  last_arrival_s_ = std::max(last_arrival_s_, arrival_s >= 0 ? arrival_s : session_now_s());
  held_ = false;
}

void CameraWatch::set_active(bool active) {
  std::lock_guard<std::mutex> lock(mu_);
  if (active && !active_) last_arrival_s_ = std::max(last_arrival_s_, session_now_s());  // the wait starts now
  active_ = active;
}

std::size_t CameraWatch::holds() const {
  std::lock_guard<std::mutex> lock(mu_);
  return holds_;
}

void CameraWatch::run() {
  std::unique_lock<std::mutex> lock(mu_);
  while (!quit_) {
    cv_.wait_for(lock, std::chrono::milliseconds(2));
    if (quit_ || !active_ || held_) continue;
    lock.unlock();
    const double source_s = camera_.last_arrival_s();  // a pair queued in the source counts
    lock.lock();
    const double late_s = session_now_s() - std::max(last_arrival_s_, source_s);
    if (late_s <= hold_after_s_) continue;
    held_ = true;
    const std::size_t n = ++holds_;
    lock.unlock();
    robot_.hold();
    if (n == 1 || n % 25 == 0)  // the count goes to metrics.json (camera_holds)
      spdlog::warn("camera: no frame for {:.0f} ms (safety.camera_hold_s {:.0f} ms): holding the arm until frames return ({} such holds)",
                   late_s * 1e3, hold_after_s_ * 1e3, n);
    lock.lock();
  }
}

}  // namespace mcscan::live
