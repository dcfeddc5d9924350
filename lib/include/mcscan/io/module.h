#pragma once
// mcscan's modules: shared libraries built next to the executable (<build>/lib/mcscan/, installed
// in <prefix>/lib/mcscan/) and loaded with dlopen on first use, so that the libraries they link
// (FFmpeg for the codecs; roscpp, log4cxx, boost, rosbag_storage, OpenIGTLink for the hardware
// back-ends and the bag reader) cost nothing at start-up (docs/performance.md "Start-up").
// A module that implements mcscan interfaces calls mcscan code: the executables export the
// symbols it needs (cmake/mcscan_module_exports.cmake), so it resolves against them.
#include <string>

namespace mcscan::io {

/// Loads the module `file` ($`env_var` when set, else <exe>/../lib/mcscan/ then the build tree) once per
/// process (RTLD_NOW: a missing symbol fails here, not later) and returns what its extern "C"
/// function `entry` returns (the module's table). Throws FileError naming every path tried and
/// why it failed (missing, the dlerror) when none loads; the failure is remembered.
const void* load_module_entry(const std::string& file, const char* env_var, const char* entry);

}  // namespace mcscan::io
