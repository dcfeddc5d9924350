#pragma once
// Holds the arm while the camera is late. The control loop is blocked in grab() then, so a thread
// of its own watches the wall clock: once no frame has arrived for `hold_after_s`, it sends one
// hold; the next frame re-arms it and the next servo_cp resumes (a late frame is not a stop: the
// session stops only after safety.camera_timeout_s). Only for hardware arms, whose hold() may be
// called from another thread.
#include <condition_variable>
#include <cstddef>
#include <mutex>
#include <thread>

#include "mcscan/live/backends.h"

namespace mcscan::live {

class CameraWatch {
 public:
  /// `hold_after_s` on the wall clock after the newest frame's arrival (the source's own, when
  /// it reports one, else the control loop's).
  CameraWatch(Robot& robot, const StereoSource& camera, double hold_after_s);
  ~CameraWatch();
  CameraWatch(const CameraWatch&) = delete;
  CameraWatch& operator=(const CameraWatch&) = delete;

  /// The loop has a frame (arrived at `arrival_s`, session clock; < 0: now): re-armed.
  void frame(double arrival_s);
  /// Holds are sent only while the arm is being commanded.
  void set_active(bool active);
  /// Holds sent so far.
  std::size_t holds() const;

 private:
  void run();

  Robot& robot_;
  const StereoSource& camera_;
  double hold_after_s_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  double last_arrival_s_ = -1;
  bool active_ = false, held_ = false, quit_ = false;
  std::size_t holds_ = 0;
  std::thread worker_;
};

}  // namespace mcscan::live
