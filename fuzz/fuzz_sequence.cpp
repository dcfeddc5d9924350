// libFuzzer target: the PLUS / Slicer sequence metafile parser (ultrasound::parse_sequence).
// Any exception other than mcscan::Error, any sanitizer report, or a huge allocation is a finding.
#include <spdlog/spdlog.h>

#include <cstddef>
#include <cstdint>
#include <string>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/sequence.h"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  spdlog::set_level(spdlog::level::off);  // gap / trailing-frame warnings would flood the log
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  mcscan::ultrasound::ReadOptions opt;
  opt.max_data_bytes = std::uint64_t{64} << 20;  // well under -rss_limit_mb
  try {
    const auto seq = mcscan::ultrasound::parse_sequence(bytes, "fuzz.mha", opt);  // no external files
    // Whatever parses must be self-consistent.
    for (const auto& f : seq.frames)
      if (f.image.cols != seq.width || f.image.rows != seq.height) __builtin_trap();
  } catch (const mcscan::Error&) {
    // expected: malformed input is reported as FileError
  }
  return 0;
}
