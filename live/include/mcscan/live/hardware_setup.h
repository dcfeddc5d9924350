#pragma once
// The hardware back-ends a config names (dVRK over CRTK/ROS 1, ROS or capture-device cameras,
// PlusServer over OpenIGTLink) with the session inputs read from the user's files.
#include <memory>

#include "mcscan/live/backends.h"
#include "mcscan/live/servo_interpolator.h"
#include "mcscan/live/session.h"
#include "mcscan/live/session_inputs.h"

namespace mcscan::live {

struct HardwareSetup {
  SessionInputs inputs;
  std::unique_ptr<StereoSource> camera;
  std::unique_ptr<Robot> robot;
  std::unique_ptr<UltrasoundSource> ultrasound;
  std::unique_ptr<ServoInterpolator> interpolator;  // servo_rate_hz > 0: goals streamed to `robot` (destroyed first)
  Backends backends() const {
    return {camera.get(), interpolator ? static_cast<Robot*>(interpolator.get()) : robot.get(), ultrasound.get(), nullptr};
  }
};

/// Throws InvalidArgument naming the back-end this build does not have.
HardwareSetup make_hardware_setup(SessionConfig& config);

}  // namespace mcscan::live
