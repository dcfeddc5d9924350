#include "mcscan/core/data_path.h"

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <vector>

#include "mcscan/core/error.h"

namespace fs = std::filesystem;

namespace mcscan {

namespace {

std::vector<fs::path> candidates() {
  std::vector<fs::path> c;
  if (const char* env = std::getenv("MCSCAN_DATA"); env && *env) c.emplace_back(env);
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) c.push_back(exe.parent_path().parent_path() / "share" / "mcscan");
#ifdef MCSCAN_DATASETS_DIR
  c.emplace_back(MCSCAN_DATASETS_DIR);
#endif
  return c;
}

std::string searched(const std::vector<fs::path>& c) {
  std::string s;
  for (const auto& p : c) s += (s.empty() ? "" : ", ") + p.string();
  return s;
}

}  // namespace

std::string data_dir() {
  const auto c = candidates();
  std::error_code ec;
  for (const auto& p : c)
    if (fs::is_directory(p, ec)) return p.string();
  throw FileError("datasets", "mcscan's data folder was not found (searched: " + searched(c) + "; set MCSCAN_DATA)");
}

std::string data_path(const std::string& relative) {
  const auto c = candidates();
  std::error_code ec;
  for (const auto& p : c)
    if (fs::exists(p / relative, ec)) return (p / relative).string();
  throw FileError(relative, "not found in mcscan's data folders (searched: " + searched(c) + "; set MCSCAN_DATA)");
}

}  // namespace mcscan
