#include "mcscan/live/session_clock.h"

namespace mcscan::live {

double session_epoch_s() {
  static const double epoch = wall_clock_s();
  return epoch;
}

}  // namespace mcscan::live
