#pragma once
// The short simulated session the live tests run: profile 1 (3 s cycles), the minimum learning,
// one stabilisation cycle, a short scan; and the same on a real breathing trace.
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

/// The short session on a person's breathing: the real LAC ExtMarker trace (~6.6 s breaths)
/// drives the profile-2 phantom (seed 1) along `axis`, a scan across the tumour (40 mm).
inline live::SessionConfig lac_trace_session_config(const std::filesystem::path& out, sim::Axis axis = sim::Axis::Z) {
  live::SessionConfig c = short_session_config(out, 40.0);
  c.scene.profile = 2;
  c.scene.seed = 1;
  c.scene.axis = axis;
  c.scene.motion_trace = "breathing/201205101522-LAC-1-N-138-6.csv";
  c.learn_s = 12.0;
  return c;
}

}  // namespace mcscan::test
