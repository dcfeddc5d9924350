#pragma once
// The process's allocator policy (a process decision: executables call it, the library does not).

namespace mcscan {

/// Freed memory stays in the process for reuse: blocks up to 8 MB come from the heap and the heap
/// is trimmed only above 64 MB. OpenCV's Farneback allocates its pyramids on every call; with
/// glibc's default thresholds they went back to the kernel after each call and were faulted in
/// again (120k page faults, 0.8 s of kernel time for 300 frames of fit-motion; docs/performance.md).
void keep_freed_memory();

}  // namespace mcscan
