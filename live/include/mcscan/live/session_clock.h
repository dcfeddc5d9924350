#pragma once
// The session clock of the hardware back-ends: seconds since this process's epoch (its first
// use), on the wall clock (UTC) -- the clock ROS header stamps and PlusServer's OpenIGTLink
// timestamps are on, so camera, robot and ultrasound times compare directly.
#include <chrono>

namespace mcscan::live {

/// Wall-clock (UTC) seconds since 1970.
inline double wall_clock_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}
/// The epoch of the session clock (UTC seconds), fixed at its first call. Not inline: one epoch
/// per process, also for the hardware module (libmcscan_hw.so) that calls it.
double session_epoch_s();
/// A UTC stamp on the session clock.
inline double to_session_s(double utc_s) { return utc_s - session_epoch_s(); }
inline double session_now_s() { return to_session_s(wall_clock_s()); }

}  // namespace mcscan::live
