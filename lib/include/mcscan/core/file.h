#pragma once
// Small whole files (manifests, calibrations, transforms, device sets, kinematics) read in one go.
#include <cstdint>
#include <string>

namespace mcscan {

/// The bytes of the regular file `path`, as they are. `what` names it in the errors ("the
/// manifest"): a FileError when it is missing, not a regular file (a folder, a device),
/// unreadable, or larger than `max_bytes`.
std::string read_file(const std::string& path, const std::string& what, std::uintmax_t max_bytes = std::uintmax_t{64} << 20);

}  // namespace mcscan
