#include "mcscan/live/hardware_setup.h"

#include "mcscan/core/error.h"

namespace mcscan::live {

HardwareSetup make_hardware_setup(SessionConfig& cfg) {
  HardwareSetup h;
  if (cfg.robot == "sim" || cfg.camera == "sim" || cfg.ultrasound == "sim")
    throw InvalidArgument("robot", "the simulator's back-ends run together (robot, camera and ultrasound all 'sim'); "
                                   "serve the simulator with 'mcscan serve sim-dvrk' to mix it with real ones");
  throw InvalidArgument("robot", "'" + cfg.robot + "': no hardware back-end is built in this build");
}

}  // namespace mcscan::live
