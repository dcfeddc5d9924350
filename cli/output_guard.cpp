#include "output_guard.h"

#include <filesystem>

#include "mcscan/core/error.h"

namespace fs = std::filesystem;

namespace mcscan::cli {

namespace {

// Same file: both exist and are equivalent (hard or symbolic links included), or the same
// normalised path.
bool same_file(const std::string& a, const std::string& b) {
  std::error_code ec;
  if (fs::exists(a, ec) && fs::exists(b, ec)) return fs::equivalent(a, b, ec) && !ec;
  const fs::path ca = fs::weakly_canonical(fs::absolute(a, ec), ec), cb = fs::weakly_canonical(fs::absolute(b, ec), ec);
  return ca == cb;
}

}  // namespace

void guard_outputs(const std::vector<std::string>& inputs, std::initializer_list<NamedOutput> outputs) {
  for (auto it = outputs.begin(); it != outputs.end(); ++it) {
    const auto& [option, out] = *it;
    if (out.empty()) continue;
    for (const std::string& in : inputs)
      if (!in.empty() && same_file(out, in))
        throw InvalidArgument(option, "'" + out + "' is an input of this command (" + in +
                                          "); refusing to overwrite it: choose another output file");
    for (auto jt = outputs.begin(); jt != it; ++jt)
      if (!jt->second.empty() && same_file(out, jt->second))
        throw InvalidArgument(option, "'" + out + "' is also given as " + jt->first + ": choose two different files");
    std::error_code ec;
    if (fs::is_directory(out, ec))
      throw InvalidArgument(option, "'" + out + "' is a folder; give a file name");
  }
}

void prepare_output_folder(const char* option, const std::string& dir, bool overwrite,
                           std::initializer_list<const char*> markers) {
  if (dir.empty()) throw InvalidArgument(option, "output folder must be given");
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec))
    throw InvalidArgument(option, "'" + dir + "' exists and is not a folder");
  if (fs::exists(dir, ec) && !fs::is_empty(dir, ec)) {
    if (!overwrite)
      throw InvalidArgument(option, "folder '" + dir + "' is not empty (use --overwrite to replace its contents)");
    bool ours = false;
    std::string list;
    for (const char* m : markers) {
      ours = ours || fs::exists(fs::path(dir) / m, ec);
      list += (list.empty() ? "" : ", ") + std::string(m);
    }
    if (!ours)
      throw InvalidArgument(option, "folder '" + dir + "' is not empty and holds none of " + list +
                                        ": not an mcscan output, so --overwrite does not clear it");
    for (const auto& e : fs::directory_iterator(dir)) {
      fs::remove_all(e.path(), ec);
      if (ec) throw FileError(e.path().string(), "cannot remove (clearing for --overwrite): " + ec.message());
    }
  }
  fs::create_directories(dir, ec);
  if (ec) throw FileError(dir, "cannot create folder: " + ec.message());
}

void refuse_existing_file(const char* option, const std::string& path, bool overwrite,
                          const std::vector<std::string>& companions) {
  std::vector<std::string> all{path};
  all.insert(all.end(), companions.begin(), companions.end());
  std::error_code ec;
  for (const std::string& p : all) {
    if (!fs::exists(p, ec)) continue;
    if (fs::is_directory(p, ec)) throw InvalidArgument(option, "'" + p + "' is a folder; give a file name");
    if (!overwrite) throw InvalidArgument(option, "'" + p + "' exists (use --overwrite to replace it)");
  }
  if (overwrite)
    for (const std::string& p : all) fs::remove(p, ec);
}

}  // namespace mcscan::cli
