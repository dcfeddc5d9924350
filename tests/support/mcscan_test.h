#pragma once
// Shared test helpers: where the shared data is, scratch folders, gmock pose matchers.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <utility>

#include "mcscan/geometry/transforms.h"

namespace mcscan::test {

/// ../shared (or $MCSCAN_SHARED): only optional, larger checks may read it, and must skip when
/// it is absent (a user's clone has no ../shared).
inline std::filesystem::path shared_dir() {
  if (const char* env = std::getenv("MCSCAN_SHARED"); env && *env) return env;
  return MCSCAN_SHARED_DEFAULT;
}
/// The repository's copies of the real data in ../shared (sources and licences beside each):
/// "data/plus/X" -> tests/data/plus/X, "data/breathing/X" -> datasets/breathing/X,
/// "data/dvrk/X" -> datasets/dvrk/X. The suite needs nothing outside the clone.
inline std::filesystem::path shared(const std::string& rel) {
  const std::filesystem::path src = MCSCAN_SOURCE_DIR;
  for (const auto& [prefix, dir] : {std::pair<std::string, std::string>{"data/plus", "tests/data/plus"},
                                    {"data/breathing", "datasets/breathing"},
                                    {"data/dvrk", "datasets/dvrk"}})
    if (rel.rfind(prefix, 0) == 0) return src / dir / rel.substr(prefix.size() + (rel.size() > prefix.size() ? 1 : 0));
  return shared_dir() / rel;
}
inline std::filesystem::path source_dir() { return MCSCAN_SOURCE_DIR; }

/// The mcscan executable (set by CTest; falls back to the build tree).
inline std::string mcscan_bin() {
  if (const char* env = std::getenv("MCSCAN_BIN"); env && *env) return env;
  return std::string(MCSCAN_BINARY_DIR) + "/bin/mcscan";
}

/// The bytes of a file ("" when it cannot be read).
inline std::string slurp(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}
/// Writes `text` as the whole file.
inline void spit(const std::filesystem::path& p, const std::string& text) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f << text;
}

/// Runs a shell command; its exit code, or 128 + the signal that ended it.
inline int shell(const std::string& command) {
  const int status = std::system(command.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

/// A fresh scratch folder, removed at destruction.
class TempDir {
 public:
  TempDir() {
    std::random_device rd;
    path_ = std::filesystem::temp_directory_path() /
            ("mcscan-test-" + std::to_string(rd()) + "-" + std::to_string(rd()));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    if (const char* keep = std::getenv("MCSCAN_KEEP_TEMP"); keep && *keep) return;  // debugging: keep the files
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& rel) const { return path_ / rel; }

 private:
  std::filesystem::path path_;
};

/// Matches an Eigen::Isometry3d within a rotation (rad) and translation (mm) tolerance.
MATCHER_P3(IsNearPose, expected, rot_tol_rad, trans_tol_mm,
           "is within " + ::testing::PrintToString(rot_tol_rad) + " rad and " +
               ::testing::PrintToString(trans_tol_mm) + " mm of the expected pose") {
  const double r = geometry::rotation_error_rad(arg, expected);
  const double t = geometry::translation_error_mm(arg, expected);
  *result_listener << "rotation error " << r << " rad, translation error " << t << " mm";
  return r <= rot_tol_rad && t <= trans_tol_mm;
}

/// Matches an Eigen vector within an L2 tolerance.
MATCHER_P2(IsNearVector, expected, tol, "is within " + ::testing::PrintToString(tol) + " of expected") {
  const double d = (arg - expected).norm();
  *result_listener << "distance " << d;
  return d <= tol;
}

}  // namespace mcscan::test
