#include "mcscan/io/module.h"

#include <dlfcn.h>

#include <cstdlib>
#include <filesystem>
#include <map>
#include <mutex>
#include <vector>

#include "mcscan/core/error.h"

namespace fs = std::filesystem;

namespace mcscan::io {

namespace {

std::vector<std::string> candidates(const std::string& file, const char* env_var) {
  std::vector<std::string> c;
  if (const char* env = std::getenv(env_var); env && *env) return {env};  // the user's choice, alone
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) c.push_back((exe.parent_path().parent_path() / "lib" / "mcscan" / file).string());
#ifdef MCSCAN_MODULE_DIR
  c.push_back((fs::path(MCSCAN_MODULE_DIR) / file).string());
#endif
  return c;
}

struct Loaded {
  const void* table = nullptr;
  std::string failure;
};

Loaded load(const std::string& file, const char* env_var, const char* entry) {
  std::string tried;
  const auto note = [&](const std::string& path, const std::string& why) {
    tried += (tried.empty() ? "" : "; ") + path + " (" + why + ")";
  };
  for (const auto& path : candidates(file, env_var)) {
    std::error_code ec;
    if (!fs::exists(path, ec)) {
      note(path, "missing");
      continue;
    }
    void* h = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (!h) {
      const char* e = dlerror();
      note(path, e ? e : "dlopen failed");
      continue;
    }
    using Entry = const void* (*)();
    auto fn = reinterpret_cast<Entry>(dlsym(h, entry));
    if (!fn) {
      note(path, std::string("no ") + entry);
      continue;
    }
    return {fn(), ""};  // the module stays loaded for the life of the process
  }
  return {nullptr, "mcscan's module " + file + " was not found or could not be loaded (tried: " + tried + "; set " +
                       env_var + " to its path)"};
}

}  // namespace

const void* load_module_entry(const std::string& file, const char* env_var, const char* entry) {
  static std::mutex mu;
  static std::map<std::string, Loaded> loaded;
  std::lock_guard<std::mutex> lock(mu);
  auto it = loaded.find(file);
  if (it == loaded.end()) it = loaded.emplace(file, load(file, env_var, entry)).first;
  if (!it->second.table) throw FileError(file, it->second.failure);
  return it->second.table;
}

}  // namespace mcscan::io
