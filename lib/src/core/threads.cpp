#include "mcscan/core/threads.h"

#include <sched.h>

#include <algorithm>
#include <cstdint>

#include "mcscan/core/limits.h"

namespace mcscan {

int thread_budget(int max_threads) {
  static constexpr Limit kThreads{"MCSCAN_THREADS", 0, "threads"};  // 0: not set
  std::uint64_t n = limit_value(kThreads);
  if (n == 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    n = sched_getaffinity(0, sizeof set, &set) == 0 ? static_cast<std::uint64_t>(CPU_COUNT(&set)) : 1;
  }
  return static_cast<int>(std::clamp<std::uint64_t>(n, 1, static_cast<std::uint64_t>(std::max(1, max_threads))));
}

}  // namespace mcscan
