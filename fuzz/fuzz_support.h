#pragma once
// Shared by the libFuzzer targets: a scratch folder per process (in $MCSCAN_FUZZ_TMP, else
// /dev/shm or /tmp) where an input is written under the file name a reader expects.
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>

namespace mcscan::fuzz {

inline const std::filesystem::path& scratch() {
  static const std::filesystem::path dir = [] {
    std::filesystem::path base = "/tmp";
    if (const char* e = std::getenv("MCSCAN_FUZZ_TMP"); e && *e) base = e;
    else if (std::filesystem::is_directory("/dev/shm")) base = "/dev/shm";
    const auto d = base / ("mcscan-fuzz-" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(scratch(), ec);
    });
    return d;
  }();
  return dir;
}

inline std::string write_file(const std::string& name, std::string_view bytes) {
  const auto p = scratch() / name;
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  return p.string();
}

inline std::string_view as_view(const std::uint8_t* data, std::size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

/// Inputs that name devices or system files are skipped: a reader may legitimately block on
/// /dev/stdin or read /proc forever; such paths are not what is being fuzzed.
inline bool names_system_files(std::string_view s) {
  for (const char* bad : {"/dev", "/proc", "/sys", "..", "~"})
    if (s.find(bad) != std::string_view::npos) return true;
  return false;
}

inline void quiet() { spdlog::set_level(spdlog::level::off); }

}  // namespace mcscan::fuzz
