// read_file (mcscan/core/file.h): a small file's bytes as they are; a missing file, a folder, a
// device or a file over the limit is a FileError naming the path and what the file was meant to be.
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"
#include <gtest/gtest.h>

namespace mcscan {
namespace {

namespace fs = std::filesystem;

// This module's tests link only core (mcscan_test.h brings Eigen): a scratch folder of their own.
struct Scratch {
  fs::path dir = fs::temp_directory_path() / ("mcscan-test-file-" + std::to_string(std::random_device{}()));
  Scratch() { fs::create_directories(dir); }
  ~Scratch() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  std::string write(const std::string& name, const std::string& bytes) const {
    std::ofstream(dir / name, std::ios::binary) << bytes;
    return (dir / name).string();
  }
};

std::string message_of(const std::string& path, const std::string& what, std::uintmax_t max_bytes = std::uintmax_t{64} << 20) {
  try {
    (void)read_file(path, what, max_bytes);
  } catch (const FileError& e) {
    return e.what();
  }
  return "";
}

TEST(ReadFile, ReturnsTheBytesOfARealFile) {
  // The PLUS device set of the spine phantom (real data, kept in the repo).
  const fs::path p = fs::path(MCSCAN_SOURCE_DIR) / "tests/data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml";
  const std::string bytes = read_file(p.string(), "the device set");
  std::ifstream in(p, std::ios::binary);
  EXPECT_EQ(bytes, std::string(std::istreambuf_iterator<char>(in), {}));
  EXPECT_NE(bytes.find("<PlusConfiguration"), std::string::npos);
}

TEST(ReadFile, KeepsBinaryBytesAndEmptyFiles) {
  const Scratch s;
  const std::string binary("a\0b\r\n\xff", 6);
  EXPECT_EQ(read_file(s.write("b.bin", binary), "a file"), binary);
  EXPECT_EQ(read_file(s.write("empty", ""), "a file"), "");
}

TEST(ReadFile, NamesThePathAndWhatTheFileWasFor) {
  const Scratch s;
  const std::string missing = (s.dir / "none.yaml").string(), folder = s.dir.string();
  EXPECT_EQ(message_of(missing, "the manifest"), missing + ": cannot open the manifest: no such file");
  EXPECT_EQ(message_of(folder, "the manifest"), folder + ": cannot open the manifest: not a regular file");
  EXPECT_EQ(message_of("/dev/zero", "a calibration file"), "/dev/zero: cannot open a calibration file: not a regular file");
  const std::string big = s.write("big", std::string(101, 'x'));
  EXPECT_EQ(message_of(big, "a calibration file", 100), big + ": is 101 bytes; a calibration file is at most 100 bytes");
  EXPECT_EQ(read_file(big, "a calibration file", 101).size(), 101u);
}

}  // namespace
}  // namespace mcscan
