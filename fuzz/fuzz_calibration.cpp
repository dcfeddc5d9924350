// libFuzzer target: stereo calibrations (io::read_stereo_calibration, OpenCV YAML / XML) and the
// hand-eye calibration file (io::read_hand_eye). The first byte picks the reader.
#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/hand_eye.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const auto text = fz::as_view(data + 1, size - 1);
  try {
    switch (data[0] % 3) {
      case 0: {
        const auto c = mcscan::io::read_stereo_calibration(fz::write_file("c.yaml", text), cv::Size(640, 480));
        if (c.image_size.width <= 0 || c.image_size.height <= 0) __builtin_trap();
        break;
      }
      case 1: (void)mcscan::io::read_stereo_calibration(fz::write_file("c.xml", text), cv::Size(640, 480)); break;
      default: (void)mcscan::io::read_hand_eye(fz::write_file("hand_eye.yaml", text)); break;
    }
  } catch (const mcscan::Error&) {
  }
  return 0;
}
