// libFuzzer target: contours JSON (reconstruction::read_contours_json).
#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/reconstruction/segmentation.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    const auto c = mcscan::reconstruction::read_contours_json(fz::write_file("c.contours.json", fz::as_view(data, size)));
    for (const auto& f : c.frames)
      if (f.found && f.points_px.size() < 3) __builtin_trap();
  } catch (const mcscan::Error&) {
  }
  return 0;
}
