#include "mcscan/live/supervisor.h"

#include <chrono>
#include <csignal>
#include <cmath>
#include <cstdio>

namespace mcscan::live {

std::atomic<int> g_stop_signal{0};

namespace {
extern "C" void on_stop_signal(int sig) { g_stop_signal = sig; }
using Handler = void (*)(int);
Handler g_previous[3] = {SIG_DFL, SIG_DFL, SIG_DFL};
constexpr int kSignals[3] = {SIGINT, SIGTERM, SIGHUP};
}  // namespace

StopSignals::StopSignals() {
  for (int i = 0; i < 3; ++i) g_previous[i] = std::signal(kSignals[i], on_stop_signal);
}
StopSignals::~StopSignals() {
  for (int i = 0; i < 3; ++i) std::signal(kSignals[i], g_previous[i] == SIG_ERR ? SIG_DFL : g_previous[i]);
}

double wall_now_s() {
  using namespace std::chrono;
  return duration<double>(steady_clock::now().time_since_epoch()).count();
}

std::string stop_requested_reason() {
  switch (g_stop_signal.load()) {
    case 0: return "";
    case SIGINT: return "interrupted (SIGINT)";
    case SIGTERM: return "interrupted (SIGTERM)";
    case SIGHUP: return "interrupted (SIGHUP)";
    default: return "interrupted (signal " + std::to_string(g_stop_signal.load()) + ")";
  }
}

std::string grab_with_timeout(StereoSource& camera, StereoFrame& frame, bool need_right, double timeout_s) {
  camera.set_stall_timeout(timeout_s);
  const double t0 = wall_now_s();
  if (!camera.grab(frame, need_right)) {
    const std::string why = camera.stop_reason();
    return "camera: " + (why.empty() ? std::string("the stream ended") : why);
  }
  const double waited = wall_now_s() - t0;
  if (camera.real_time() && waited > timeout_s) {
    char b[160];
    std::snprintf(b, sizeof b, "camera stalled: no frame for %.3f s (limit safety.camera_timeout_s = %.3f s)", waited, timeout_s);
    return b;
  }
  if (frame.left.empty()) return "the camera delivered an empty frame";
  return "";
}

std::string Supervisor::check_robot(const RobotState& s, double frame_t_s) const {
  char b[200];
  if (!s.valid) return "no valid robot measurement (measured_cp)";
  if (!s.base_from_ee.matrix().allFinite()) return "non-finite robot measurement (measured_cp)";
  const double age = wall_now_s() - s.received_wall_s;
  if (age > opt_.robot_watchdog_s) {
    std::snprintf(b, sizeof b, "robot watchdog: measured_cp is %.1f ms old (limit safety.watchdog_s = %.1f ms)", age * 1e3,
                  opt_.robot_watchdog_s * 1e3);
    return b;
  }
  const double skew = std::abs(s.t_s - frame_t_s);
  if (skew > opt_.max_measurement_skew_s) {
    std::snprintf(b, sizeof b, "robot measurement %.1f ms away from the camera frame (limit safety.max_measurement_skew_s = %.1f ms)",
                  skew * 1e3, opt_.max_measurement_skew_s * 1e3);
    return b;
  }
  return "";
}

std::string Supervisor::check_marker(bool found, double t_s) {
  if (found) {
    lost_since_s_ = -1.0;
    return "";
  }
  if (lost_since_s_ < 0) lost_since_s_ = t_s;
  if (t_s - lost_since_s_ > opt_.marker_lost_stop_s) {
    char b[160];
    std::snprintf(b, sizeof b, "marker lost for %.2f s (limit safety.marker_lost_stop_s = %.2f s)", t_s - lost_since_s_,
                  opt_.marker_lost_stop_s);
    return b;
  }
  return "";
}

std::string Supervisor::check_servo_error(double e) const {
  if (std::isfinite(e) && e <= opt_.max_servo_error_mm) return "";
  char b[160];
  std::snprintf(b, sizeof b, "tracking error %.3g mm out of bounds (limit safety.max_servo_error_mm = %.3g mm)", e, opt_.max_servo_error_mm);
  return b;
}

std::string Supervisor::check_faults(Robot& robot, UltrasoundSource& us) {
  if (std::string f = robot.stop_reason(); !f.empty()) return "robot: " + f;
  if (std::string f = us.stop_reason(); !f.empty()) return "ultrasound: " + f;
  return "";
}

}  // namespace mcscan::live
