// libFuzzer target: evaluation manifests (pipeline::parse_manifest: YAML, matrix expansion,
// validation), in memory.
#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/pipeline/evaluate.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  ::setenv("MCSCAN_MAX_EXPERIMENTS", "2000", 1);  // keep each input fast
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  if (fz::names_system_files(text)) return 0;
  try {
    (void)mcscan::pipeline::parse_manifest(text, fz::scratch().string(), "fuzz.yaml");
  } catch (const mcscan::Error&) {
  }
  return 0;
}
