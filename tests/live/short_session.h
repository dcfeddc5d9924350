#pragma once
// The short simulated session the live tests run: profile 1 (3 s cycles), the minimum learning,
// one stabilisation cycle, a short scan.
#include <filesystem>

#include "mcscan/live/session.h"

namespace mcscan::test {

inline live::SessionConfig short_session_config(const std::filesystem::path& out, double max_scan_length_mm = 8.0) {
  live::SessionConfig c;
  c.scene.profile = 1;
  c.scene.seed = 3;
  c.learn_s = 6.5;
  c.stabilise_cycles = 1.0;
  c.max_scan_length_mm = max_scan_length_mm;
  c.scan_speed_mm_s = 6.0;
  c.approach_s = 1.0;
  c.settle_s = 0.6;
  c.save_stereo_video = false;
  c.out_dir = out.string();
  return c;
}

}  // namespace mcscan::test
