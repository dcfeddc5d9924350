#pragma once
// servo_cp goals interpolated between camera frames: the session sends one goal per frame
// (25 Hz), which a dVRK follows in jerky steps; this wrapper streams the way there to the arm at
// `rate_hz` on the wall clock, reaching each goal one frame period after it was given.
#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>

#include "mcscan/live/backends.h"

namespace mcscan::live {

class ServoInterpolator : public Robot {
 public:
  /// `rate_hz` in (0, 1000], `frame_period_s` > 0 (InvalidArgument naming the field).
  ServoInterpolator(Robot& inner, double rate_hz, double frame_period_s);
  ~ServoInterpolator() override;  // stops the stream (no hold: the session sends it)

  std::string name() const override { return inner_.name() + " (servo_cp at " + std::to_string(static_cast<int>(rate_hz_)) + " Hz)"; }
  RobotState measured_cp() override { return inner_.measured_cp(); }
  RobotState measured_cp_near(double t_s) override { return inner_.measured_cp_near(t_s); }
  std::string not_ready_reason() const override { return inner_.not_ready_reason(); }
  std::string stop_reason() const override { return inner_.stop_reason(); }
  /// The new goal; the stream moves from where it is now to it over one frame period.
  void servo_cp(const Eigen::Isometry3d& base_from_ee_goal) override;
  /// Stops streaming and holds.
  void hold() override;
  std::size_t commands_sent() const { return sent_; }

 private:
  void run();
  Robot& inner_;
  double rate_hz_, period_s_;
  std::mutex m_;
  std::condition_variable cv_;
  bool active_ = false, quit_ = false;
  Eigen::Isometry3d from_ = Eigen::Isometry3d::Identity(), to_ = Eigen::Isometry3d::Identity(), last_ = Eigen::Isometry3d::Identity();
  double t_from_ = 0.0;
  std::atomic<std::size_t> sent_{0};
  std::thread worker_;
};

}  // namespace mcscan::live
