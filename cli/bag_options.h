#pragma once
// The options that read a ROS bag by topic (docs/formats.md "ROS bags"), the same in every command
// that takes a stereo recording (--left --right --camera-info --pair-tolerance) or an ultrasound
// sequence (--image-topic --pose-topic --spacing --pose-tolerance). Ignored for other inputs.
#include <CLI/CLI.hpp>
#include <memory>

#include "mcscan/core/error.h"
#include "mcscan/rosbag/bag.h"

namespace mcscan::cli {

struct BagStereoOptions {
  rosbag::StereoTopics topics;
  std::vector<std::string> camera_info;  // one or two topics (left, right)
  /// The topics with --camera-info applied (one topic: the left, the right from its namespace).
  rosbag::StereoTopics resolved() const {
    rosbag::StereoTopics t = topics;
    if (camera_info.size() > 2) throw InvalidArgument("--camera-info", "expected one or two topics (left, right)");
    if (!camera_info.empty()) t.left_info = camera_info[0];
    if (camera_info.size() == 2) t.right_info = camera_info[1];
    return t;
  }
};

inline void add_bag_stereo_options(CLI::App& app, BagStereoOptions& o) {
  const std::string g = "ROS bag input";
  app.add_option("--left", o.topics.left, "Bag: left image topic (sensor_msgs/Image or CompressedImage)")
      ->capture_default_str()->group(g);
  app.add_option("--right", o.topics.right, "Bag: right image topic")->capture_default_str()->group(g);
  app.add_option("--camera-info", o.camera_info,
                 "Bag: camera_info topics LEFT[,RIGHT] (default: each image topic's namespace + /camera_info)")
      ->delimiter(',')->expected(1, 2)->group(g);
  app.add_option("--pair-tolerance", o.topics.max_pair_gap_s,
                 "Bag: largest left/right header stamp difference of a stereo pair, s (default: a quarter frame)")
      ->check(CLI::PositiveNumber)->group(g);
}

struct BagUltrasoundOptions {
  rosbag::UltrasoundTopics topics;
  std::vector<double> spacing;
  rosbag::UltrasoundTopics resolved() const {
    rosbag::UltrasoundTopics t = topics;
    if (spacing.size() == 2) {
      t.spacing_mm_x = spacing[0];
      t.spacing_mm_y = spacing[1];
    }
    return t;
  }
};

inline void add_bag_ultrasound_options(CLI::App& app, BagUltrasoundOptions& o) {
  const std::string g = "ROS bag input";
  app.add_option("--image-topic", o.topics.image, "Bag: ultrasound image topic (sensor_msgs/Image, mono8 or colour)")
      ->capture_default_str()->group(g);
  app.add_option("--pose-topic", o.topics.pose,
                 "Bag: probe pose topic (geometry_msgs/PoseStamped or TransformStamped, m), matched by stamp")->group(g);
  app.add_option("--spacing", o.spacing, "Bag: pixel size SX,SY (mm) of the images (default 1,1)")
      ->delimiter(',')->expected(2)->check(CLI::PositiveNumber)->group(g);
  app.add_option("--pose-tolerance", o.topics.max_pose_gap_s, "Bag: largest image/pose stamp difference, s")
      ->capture_default_str()->check(CLI::PositiveNumber)->group(g);
}

}  // namespace mcscan::cli
