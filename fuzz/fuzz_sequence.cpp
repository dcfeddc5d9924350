// libFuzzer target: the PLUS / Slicer sequence metafile readers. An input is parsed in memory
// (ultrasound::parse_sequence, LOCAL data) and also written as x.mha and read from the file by the
// streaming reader (read_sequence = SequenceReader): whatever the first accepts the second must
// read identically. An input "HEADER\n--RAW--\nDATA" is written as x.mhd + x.raw instead.
// Any exception other than mcscan::Error, any sanitizer report, or a huge allocation is a finding.
#include <cstddef>
#include <cstdint>
#include <optional>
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

bool same(const mcscan::ultrasound::Sequence& a, const mcscan::ultrasound::Sequence& b) {
  if (a.width != b.width || a.height != b.height || a.frames.size() != b.frames.size()) return false;
  for (std::size_t i = 0; i < a.frames.size(); ++i) {
    const auto &fa = a.frames[i], &fb = b.frames[i];
    if (fa.image.type() != fb.image.type() || fa.image.size() != fb.image.size()) return false;
    if (!fa.image.empty() && cv::norm(fa.image, fb.image, cv::NORM_INF) != 0) return false;
    if (!(fa.timestamp_s == fb.timestamp_s || (fa.timestamp_s != fa.timestamp_s && fb.timestamp_s != fb.timestamp_s)))
      return false;
  }
  return true;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  mcscan::ultrasound::ReadOptions opt;
  opt.max_data_bytes = std::uint64_t{64} << 20;  // well under -rss_limit_mb
  try {
    const std::size_t sep = bytes.find("\n--RAW--\n");
    if (sep == std::string::npos) {
      std::error_code ec;
      std::filesystem::remove(mcscan::fuzz::scratch() / "x.raw", ec);  // no stale external data
      std::optional<mcscan::ultrasound::Sequence> in_memory;
      try {
        in_memory = mcscan::ultrasound::parse_sequence(bytes, "fuzz.mha", opt);  // no external files
        check(*in_memory);
      } catch (const mcscan::Error&) {
      }
      const std::size_t edf = bytes.find("ElementDataFile");
      if (!in_memory && edf != std::string::npos && mcscan::fuzz::names_system_files(std::string_view(bytes).substr(edf, 300)))
        return 0;  // an external data file under /dev, /proc...
      std::optional<mcscan::ultrasound::Sequence> streamed;
      try {
        streamed = mcscan::ultrasound::read_sequence(mcscan::fuzz::write_file("x.mha", bytes), opt);
        check(*streamed);
      } catch (const mcscan::Error&) {
        if (in_memory) __builtin_trap();  // the file reader refuses what the parser accepts
        return 0;
      }
      if (in_memory && !same(*in_memory, *streamed)) __builtin_trap();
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
