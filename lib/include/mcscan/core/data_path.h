#pragma once
// Where mcscan's own data files live (probes, markers, dVRK kinematics, breathing traces): the
// `datasets/` folder of the source tree, or `share/mcscan/` of an installation. Never ../shared.
#include <string>

namespace mcscan {

/// The data folder, first match of: $MCSCAN_DATA; <executable>/../share/mcscan; the source tree's
/// datasets/ (compiled in). Throws FileError when none exists.
std::string data_dir();

/// `data_dir()/relative` (e.g. "probes/linear_intraop.yaml"). Throws FileError naming the file
/// and the folders searched when it does not exist.
std::string data_path(const std::string& relative);

}  // namespace mcscan
