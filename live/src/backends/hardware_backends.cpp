// Option checks and the factories of the hardware back-ends; a back-end whose middleware was not
// found at configure time throws a clear error instead. The ROS 1 and OpenIGTLink back-ends are
// in the hardware module (libmcscan_hw.so, hw_api.h), loaded by the first of them.
#include "mcscan/live/hardware_backends.h"

#include <cmath>

#include "hw_api.h"
#include "mcscan/io/module.h"

namespace mcscan::live {

const HwApi& hw_api() {
  try {
    return *static_cast<const HwApi*>(io::load_module_entry(kHwModule, kHwModuleEnv, kHwApiSymbol));
  } catch (const FileError& e) {
    throw HardwareError(std::string("the hardware back-ends (ROS 1, OpenIGTLink) cannot be used: ") + e.what());
  }
}

namespace {
[[noreturn, maybe_unused]] void not_built(const std::string& name, const std::string& what) {
  throw HardwareError("back-end '" + name + "' is not in this build (" + what +
                      " was not found at configure time: scripts/deps.sh installs it; then reconfigure)");
}
void positive(double v, const char* field) {
  if (!(std::isfinite(v) && v > 0)) throw InvalidArgument(field, "must be > 0, got " + std::to_string(v));
}
}  // namespace

bool hardware_backend_built(const std::string& name) {
#ifdef MCSCAN_HAVE_ROS1
  if (name == "crtk" || name == "ros") return true;
#endif
#ifdef MCSCAN_HAVE_IGTL
  if (name == "igtl") return true;
#endif
  return name == "capture" || name == "replay";
}

void CrtkOptions::validate() const {
  if (arm.empty() || arm[0] != '/') throw InvalidArgument("arm", "ROS namespace starting with '/', got '" + arm + "'");
  positive(watchdog_s, "watchdog_s");
  if (watchdog_s > 1.0) throw InvalidArgument("watchdog_s", "at most 1 s (the arm would move on stale data), got " + std::to_string(watchdog_s));
  positive(connect_timeout_s, "connect_timeout_s");
  positive(max_quaternion_error, "max_quaternion_error");
}

void RosCameraOptions::validate() const {
  for (const auto* t : {&left_image, &right_image, &left_info, &right_info})
    if (t->empty()) throw InvalidArgument("camera topics", "empty topic name");
  positive(fps, "fps");
  positive(sync_tolerance_s, "sync_tolerance_s");
  positive(timeout_s, "timeout_s");
  positive(connect_timeout_s, "connect_timeout_s");
}

void CaptureOptions::validate() const {
  if (gstreamer.empty() && left.empty()) throw InvalidArgument("left", "a device, a video file or a GStreamer pipeline is needed");
  if (!gstreamer.empty() && (!left.empty() || !right.empty()))
    throw InvalidArgument("gstreamer", "give either a pipeline or devices, not both");
  if (side_by_side && !right.empty()) throw InvalidArgument("side_by_side", "one device only (right must be empty)");
  if (calibration_file.empty()) throw InvalidArgument("calibration_file", "a stereo calibration file is needed");
  positive(fps, "fps");
}

void IgtlOptions::validate() const {
  if (host.empty()) throw InvalidArgument("host", "empty");
  if (port <= 0 || port > 65535) throw InvalidArgument("port", "1..65535, got " + std::to_string(port));
  if (device.empty()) throw InvalidArgument("device", "empty IMAGE device name");
  positive(connect_timeout_s, "connect_timeout_s");
  positive(timeout_s, "timeout_s");
}

IgtlOptions parse_igtl_address(const std::string& s) {
  IgtlOptions o;
  const auto colon = s.rfind(':');
  if (colon == std::string::npos) {
    if (!s.empty()) o.host = s;
    return o;
  }
  o.host = s.substr(0, colon);
  const std::string p = s.substr(colon + 1);
  if (p.empty() || p.find_first_not_of("0123456789") != std::string::npos || p.size() > 5)
    throw InvalidArgument("ultrasound address", "expected host:port, got '" + s + "'");
  o.port = std::stoi(p);
  o.validate();
  return o;
}

std::unique_ptr<Robot> make_crtk_robot(const CrtkOptions& o) {
  o.validate();
#ifdef MCSCAN_HAVE_ROS1
  return hw_api().crtk_robot(o);
#else
  not_built("crtk", "ROS 1 (roscpp)");
#endif
}

std::unique_ptr<StereoSource> make_ros_stereo(const RosCameraOptions& o) {
  o.validate();
#ifdef MCSCAN_HAVE_ROS1
  return hw_api().ros_stereo(o);
#else
  not_built("ros", "ROS 1 (roscpp)");
#endif
}

std::unique_ptr<UltrasoundSource> make_igtl_ultrasound(const IgtlOptions& o) {
  o.validate();
#ifdef MCSCAN_HAVE_IGTL
  return hw_api().igtl_ultrasound(o);
#else
  not_built("igtl", "OpenIGTLink");
#endif
}

}  // namespace mcscan::live
