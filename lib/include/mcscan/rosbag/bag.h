#pragma once
// ROS 1 bags (rosbag format 2.0) as mcscan inputs, as dVRK users record their experiments: a
// stereo recording from two sensor_msgs/Image (or CompressedImage) topics paired by header stamp,
// with the calibration from their sensor_msgs/CameraInfo topics (or a calibration file), and a
// tracked ultrasound sequence from an image topic plus a pose topic (geometry_msgs/PoseStamped or
// TransformStamped, metres -> mm). Built when Debian's librosbag-storage-dev is found; otherwise
// opening a bag throws a FileError saying so. This header has no ROS include (C++20-clean).
// docs/formats.md "ROS bags".
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "mcscan/io/recording.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::rosbag {

/// Topics of a stereo camera in a bag. Defaults: the dVRK's stereo endoscope namespace.
struct StereoTopics {
  std::string left = "/jhu_daVinci/left/image_raw";
  std::string right = "/jhu_daVinci/right/image_raw";
  /// camera_info topics; empty: the image topic's namespace + "/camera_info" (ROS convention).
  std::string left_info, right_info;
  /// Calibration file(s) instead of the camera_info topics: one OpenCV file, or a ROS
  /// camera_info YAML pair (left, right), as io::read_stereo_calibration reads them.
  std::vector<std::string> calibration_files;
  /// Pairing tolerance of the left and right header stamps (s); <= 0: a quarter of the median
  /// left frame interval.
  double max_pair_gap_s = 0;
  /// Option names for messages (the CLI's, e.g. "--left").
  std::string left_option = "--left", right_option = "--right", info_option = "--camera-info";
};

/// Topics of a tracked ultrasound probe in a bag.
struct UltrasoundTopics {
  std::string image = "/ultrasound/image_raw";
  std::string pose;  // PoseStamped or TransformStamped; empty: images only
  /// Per-frame transform name the pose is stored under (e.g. MarkerToCamera, ProbeToTracker).
  std::string pose_name = "MarkerToCamera";
  double spacing_mm_x = 1.0, spacing_mm_y = 1.0;  // ElementSpacing of the sequence
  /// A pose is matched to an image when their stamps differ by at most this much (s).
  double max_pose_gap_s = 0.05;
  std::string image_option = "--image", pose_option = "--pose";
};

/// True when this mcscan was built with rosbag support.
bool bag_support();
/// True for a file named *.bag or starting with "#ROSBAG V2.0".
bool is_bag(const std::string& path);
/// (topic, message type) of every connection in the bag, sorted by topic.
std::vector<std::pair<std::string, std::string>> bag_topics(const std::string& path);

/// The stereo pairs of a bag as a Recording (fps from the stamps). Throws InvalidArgument naming
/// the option and the topic (and listing the bag's topics) when a topic is missing or of another
/// type; FileError for an unreadable bag or message.
std::unique_ptr<io::Recording> open_stereo_bag(const std::string& path, const StereoTopics& topics);
/// Every image of the topic (mono8 as is, colour to grey) with its stamp and, when a pose topic is
/// given, the nearest pose within max_pose_gap_s (frames without one get an INVALID transform).
ultrasound::Sequence read_ultrasound_bag(const std::string& path, const UltrasoundTopics& topics);

/// A recording folder / user recording (io::open_recording) or a bag (open_stereo_bag).
std::unique_ptr<io::Recording> open_stereo_input(const std::string& path, const StereoTopics& topics = {});
/// A sequence file (ultrasound::read_sequence) or a bag (read_ultrasound_bag).
ultrasound::Sequence read_ultrasound_input(const std::string& path, const UltrasoundTopics& topics = {});

}  // namespace mcscan::rosbag
