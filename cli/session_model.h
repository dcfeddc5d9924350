#pragma once
// A session's learned breathing model (mcscan live's model.json), for the commands that undo the
// breathing motion of a sweep (mesh --model, reconstruct-volume --model).
#include <string>

#include "mcscan/control/visual_servo.h"

namespace mcscan::cli {

/// The breathing model and its principal direction. Throws FileError naming the file and key.
control::CompensationModel read_session_model(const std::string& path);

}  // namespace mcscan::cli
