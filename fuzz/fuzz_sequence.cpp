// libFuzzer target: the PLUS / Slicer sequence metafile parser (ultrasound::parse_sequence), with
// LOCAL data, or a .mhd header with its external .raw: an input "HEADER\n--RAW--\nDATA" is written
// as x.mhd + x.raw and read with read_sequence.
// Any exception other than mcscan::Error, any sanitizer report, or a huge allocation is a finding.
#include <cstddef>
#include <cstdint>
#include <string>

#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/ultrasound/sequence.h"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  mcscan::fuzz::quiet();  // gap / trailing-frame warnings would flood the log
  return 0;
}

namespace {
void check(const mcscan::ultrasound::Sequence& seq) {  // whatever parses must be self-consistent
  for (const auto& f : seq.frames)
    if (f.image.cols != seq.width || f.image.rows != seq.height) __builtin_trap();
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  mcscan::ultrasound::ReadOptions opt;
  opt.max_data_bytes = std::uint64_t{64} << 20;  // well under -rss_limit_mb
  try {
    const std::size_t sep = bytes.find("\n--RAW--\n");
    if (sep == std::string::npos) {
      check(mcscan::ultrasound::parse_sequence(bytes, "fuzz.mha", opt));  // no external files
    } else {
      const std::string header = bytes.substr(0, sep + 1);
      if (mcscan::fuzz::names_system_files(header)) return 0;
      mcscan::fuzz::write_file("x.raw", std::string_view(bytes).substr(sep + 9));
      check(mcscan::ultrasound::read_sequence(mcscan::fuzz::write_file("x.mhd", header), opt));
    }
  } catch (const mcscan::Error&) {
    // expected: malformed input is reported as FileError
  }
  return 0;
}
