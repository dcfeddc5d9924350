// The hardware module's entry (libmcscan_hw.so, live/CMakeLists.txt): the table of its back-ends
// and served-simulator parts (backends/hw_api.h). Everything else in the module is hidden.
#include "../src/backends/hw_api.h"
#include "../src/serve/served_world.h"

namespace mcscan::live {
#ifdef MCSCAN_HAVE_ROS1
std::unique_ptr<Robot> make_crtk_robot_impl(const CrtkOptions& o);
std::unique_ptr<StereoSource> make_ros_stereo_impl(const RosCameraOptions& o);
#endif
#ifdef MCSCAN_HAVE_IGTL
std::unique_ptr<UltrasoundSource> make_igtl_ultrasound_impl(const IgtlOptions& o);
#endif
}  // namespace mcscan::live

extern "C" __attribute__((visibility("default"))) const void* mcscan_hw_api() {
  using namespace mcscan::live;
  static const HwApi api = [] {
    HwApi a{};
#ifdef MCSCAN_HAVE_ROS1
    a.crtk_robot = &make_crtk_robot_impl;
    a.ros_stereo = &make_ros_stereo_impl;
    a.arm_part = &serve::make_arm_part;
    a.camera_part = &serve::make_camera_part;
    a.fault_topic_part = &serve::make_fault_topic_part;
#endif
#ifdef MCSCAN_HAVE_IGTL
    a.igtl_ultrasound = &make_igtl_ultrasound_impl;
    a.igtl_part = &serve::make_igtl_part;
#endif
    return a;
  }();
  return &api;
}
