#pragma once
// How many threads a parallel stage may use, so that `mcscan evaluate --jobs N` does not
// oversubscribe the machine (docs/performance.md "Evaluate").

namespace mcscan {

/// Threads a parallel stage of this process may use: MCSCAN_THREADS when set (a positive integer;
/// `mcscan evaluate --jobs N` sets it to cores / N for its children), else the CPUs this process
/// may run on (sched_getaffinity: `taskset -c 1` gives 1); at least 1, at most `max_threads`.
/// Throws InvalidArgument naming MCSCAN_THREADS when it is set to anything else.
int thread_budget(int max_threads);

}  // namespace mcscan
