#include "mcscan/core/file.h"

#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan {

std::string read_file(const std::string& path, const std::string& what, std::uintmax_t max_bytes) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw FileError(path, "cannot open " + what + ": no such file");
  if (!fs::is_regular_file(st)) throw FileError(path, "cannot open " + what + ": not a regular file");
  const std::uintmax_t size = fs::file_size(path, ec);
  if (ec) throw FileError(path, "cannot open " + what + ": " + ec.message());
  if (size > max_bytes)
    throw FileError(path, "is " + std::to_string(size) + " bytes; " + what + " is at most " + std::to_string(max_bytes) + " bytes");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot open " + what);
  std::ostringstream s;
  s << in.rdbuf();
  if (in.bad()) throw FileError(path, "cannot read " + what);
  return s.str();
}

}  // namespace mcscan
