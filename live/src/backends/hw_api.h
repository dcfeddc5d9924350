#pragma once
// The table of the hardware module (libmcscan_hw.so: the ros_*.cpp and igtl_*.cpp back-ends and
// served-simulator parts with roscpp and OpenIGTLink; entry in live/hw_module/entry.cpp), loaded
// by hardware_backends.cpp on the first hardware back-end (mcscan/io/module.h), so that ROS and
// OpenIGTLink cost nothing at start-up. Module and executable are built from the same sources
// with the same compiler: C++ types cross. An entry is null when its middleware is not built.
#include <memory>

#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/serve.h"

namespace mcscan::live {

namespace serve {
class Part;
struct ServedWorld;
}  // namespace serve

struct HwApi {
  // ROS 1
  std::unique_ptr<Robot> (*crtk_robot)(const CrtkOptions&);
  std::unique_ptr<StereoSource> (*ros_stereo)(const RosCameraOptions&);
  std::unique_ptr<serve::Part> (*arm_part)(serve::ServedWorld&, const SimDvrkServeOptions&);
  std::unique_ptr<serve::Part> (*camera_part)(serve::ServedWorld&, const SimDvrkServeOptions&);
  std::unique_ptr<serve::Part> (*fault_topic_part)(serve::ServedWorld&);
  // OpenIGTLink
  std::unique_ptr<UltrasoundSource> (*igtl_ultrasound)(const IgtlOptions&);
  std::unique_ptr<serve::Part> (*igtl_part)(serve::ServedWorld&, const SimDvrkServeOptions&);
};

inline constexpr const char* kHwModule = "libmcscan_hw.so";
inline constexpr const char* kHwModuleEnv = "MCSCAN_HW_MODULE";
inline constexpr const char* kHwApiSymbol = "mcscan_hw_api";

/// The module's table (loaded on first use); throws HardwareError naming the module paths tried
/// and the dlerror when it cannot be loaded.
const HwApi& hw_api();

}  // namespace mcscan::live
