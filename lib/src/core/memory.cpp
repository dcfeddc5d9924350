#include "mcscan/core/memory.h"

#include <malloc.h>

namespace mcscan {

void keep_freed_memory() {
  mallopt(M_MMAP_THRESHOLD, 8 << 20);
  mallopt(M_TRIM_THRESHOLD, 64 << 20);
}

}  // namespace mcscan
