// Bag or file: the dispatch every command uses; the bag reader itself is the module
// libmcscan_rosbag.so (ros_bag.cpp), loaded on the first bag; stand-ins in a build without rosbag.
#include <cstring>
#include <fstream>

#include "bag_api.h"
#include "mcscan/core/error.h"
#include "mcscan/io/module.h"
#include "mcscan/rosbag/bag.h"

namespace mcscan::rosbag {

bool is_bag(const std::string& path) {
  if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".bag") == 0) return true;
  std::ifstream in(path, std::ios::binary);
  char magic[13] = {};
  return in.read(magic, 13) && std::memcmp(magic, "#ROSBAG V2.0\n", 13) == 0;
}

#ifdef MCSCAN_HAVE_ROSBAG
namespace {
const detail::BagApi& bag_module() {
  return *static_cast<const detail::BagApi*>(
      io::load_module_entry(detail::kBagModule, detail::kBagModuleEnv, detail::kBagApiSymbol));
}
}  // namespace
bool bag_support() { return true; }
std::vector<std::pair<std::string, std::string>> bag_topics(const std::string& path) { return bag_module().bag_topics(path); }
std::unique_ptr<io::Recording> open_stereo_bag(const std::string& path, const StereoTopics& topics) {
  return bag_module().open_stereo_bag(path, topics);
}
ultrasound::Sequence read_ultrasound_bag(const std::string& path, const UltrasoundTopics& topics) {
  return bag_module().read_ultrasound_bag(path, topics);
}
#else
namespace {
[[noreturn]] void no_rosbag(const std::string& path) {
  throw FileError(path, "is a ROS bag, but this mcscan was built without rosbag (scripts/deps.sh installs librosbag-storage-dev; "
                        "then reconfigure)");
}
}  // namespace
bool bag_support() { return false; }
std::vector<std::pair<std::string, std::string>> bag_topics(const std::string& path) { no_rosbag(path); }
std::unique_ptr<io::Recording> open_stereo_bag(const std::string& path, const StereoTopics&) { no_rosbag(path); }
ultrasound::Sequence read_ultrasound_bag(const std::string& path, const UltrasoundTopics&) { no_rosbag(path); }
#endif

std::unique_ptr<io::Recording> open_stereo_input(const std::string& path, const StereoTopics& topics) {
  return is_bag(path) ? open_stereo_bag(path, topics) : io::open_recording(path);
}

ultrasound::Sequence read_ultrasound_input(const std::string& path, const UltrasoundTopics& topics) {
  return is_bag(path) ? read_ultrasound_bag(path, topics) : ultrasound::read_sequence(path);
}

}  // namespace mcscan::rosbag
