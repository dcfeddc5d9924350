#pragma once
// The table of the bag reader module (libmcscan_rosbag.so: ros_bag.cpp with Debian's
// rosbag_storage), loaded by bag_input.cpp on first use (mcscan/io/module.h). Module and
// executable are built from the same sources with the same compiler: C++ types cross.
#include "mcscan/rosbag/bag.h"

namespace mcscan::rosbag::detail {

struct BagApi {
  std::vector<std::pair<std::string, std::string>> (*bag_topics)(const std::string& path);
  std::unique_ptr<io::Recording> (*open_stereo_bag)(const std::string& path, const StereoTopics& topics);
  ultrasound::Sequence (*read_ultrasound_bag)(const std::string& path, const UltrasoundTopics& topics);
};

inline constexpr const char* kBagModule = "libmcscan_rosbag.so";
inline constexpr const char* kBagModuleEnv = "MCSCAN_ROSBAG_MODULE";
inline constexpr const char* kBagApiSymbol = "mcscan_rosbag_api";

}  // namespace mcscan::rosbag::detail
