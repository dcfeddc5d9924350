// Peak memory of NCC over a long sweep (docs/robustness.md "Streaming"): streaming
// (compute_ncc(path): one frame at a time) or in memory (read_sequence, then compute_ncc(seq)).
// Usage: bench_ncc_memory SEQUENCE [--in-memory]   (a long sweep: scripts/long-sweep)
// Prints frames, the NCC summary, the time and the peak RSS (getrusage).
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstring>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/ncc.h"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s SEQUENCE [--in-memory]\n", argv[0]);
    return 2;
  }
  const bool in_memory = argc > 2 && std::strcmp(argv[2], "--in-memory") == 0;
  namespace us = mcscan::ultrasound;
  try {
    us::NccOptions o;
    o.reference.kind = us::ReferenceSpec::Kind::Exhale;  // the session's reference
    const auto t0 = std::chrono::steady_clock::now();
    const us::NccResult r = in_memory ? us::compute_ncc(us::read_sequence(argv[1]), o) : us::compute_ncc(std::string(argv[1]), o);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    std::printf("%s: %s, %zu frames, NCC mean %.4f (reference %zu, %s), %.1f s, peak RSS %.1f MB\n", argv[1],
                in_memory ? "in memory" : "streaming", r.ncc.size(), r.summary.mean, r.reference_frame,
                r.reference_source.c_str(), s, ru.ru_maxrss / 1024.0);
  } catch (const mcscan::Error& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
  return 0;
}
