#pragma once
// What the served simulator's parts share: the world (its robot under `mu`), the wall clock of
// the start, and the fault switches.
#include <atomic>
#include <cstdio>
#include <mutex>
#include <string>

#include "mcscan/live/serve.h"
#include "mcscan/live/session_clock.h"
#include "mcscan/live/sim_backends.h"

namespace mcscan::live::serve {

struct FaultState {
  // Each is "active until" a wall-clock time (UTC s); 0 = off, +inf = until cleared.
  std::atomic<double> drop_measured_until{0}, close_igtl_until{0}, stall_camera_until{0};
  std::atomic<bool> disable_arm{false};
  static bool active(const std::atomic<double>& until) { return wall_clock_s() < until.load(); }
};

struct ServedWorld {
  explicit ServedWorld(SimWorld& w) : world(w) {}
  SimWorld& world;
  std::mutex mu;             // guards world.psm() (stepped by the arm thread)
  double start_utc_s = 0;    // wall clock of frame 0
  FaultState faults;
  std::mutex out_mu;

  double t_frames(double utc_s) const { return (utc_s - start_utc_s) * world.fps(); }
  Eigen::Isometry3d cam_from_transducer() {
    std::lock_guard<std::mutex> lock(mu);
    return world.cam_from_transducer_true();
  }
  /// One line on stdout, "sim-dvrk: <UTC s> <event>" (the tests and a user read events there).
  void say(const std::string& line) {
    std::lock_guard<std::mutex> lock(out_mu);
    std::printf("sim-dvrk: %.6f %s\n", wall_clock_s(), line.c_str());
    std::fflush(stdout);
  }
  /// Applies a fault (or "clear") now.
  void apply(const Fault& f);
};

// The parts, each a loop until `stop`; each started only when built (serve_sim_dvrk).
class Part {
 public:
  virtual ~Part() = default;
  virtual void run(std::atomic<bool>& stop) = 0;
};
std::unique_ptr<Part> make_arm_part(ServedWorld& w, const SimDvrkServeOptions& o);     // ROS 1
std::unique_ptr<Part> make_camera_part(ServedWorld& w, const SimDvrkServeOptions& o);  // ROS 1
std::unique_ptr<Part> make_fault_topic_part(ServedWorld& w);                           // ROS 1
std::unique_ptr<Part> make_igtl_part(ServedWorld& w, const SimDvrkServeOptions& o);    // OpenIGTLink

}  // namespace mcscan::live::serve
