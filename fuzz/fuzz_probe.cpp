// libFuzzer target: probe YAML (ultrasound::read_probe, reconstruction::read_probe_yaml) and marker
// YAML (tracking::read_marker_pattern). The first byte picks the reader.
#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const std::string path = fz::write_file("x.yaml", fz::as_view(data + 1, size - 1));
  try {
    switch (data[0] % 3) {
      case 0: (void)mcscan::ultrasound::read_probe(path); break;
      case 1: (void)mcscan::reconstruction::read_probe_yaml(path); break;
      default: (void)mcscan::tracking::read_marker_pattern(path); break;
    }
  } catch (const mcscan::Error&) {
  }
  return 0;
}
