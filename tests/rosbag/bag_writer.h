#pragma once
// Writes the test bags with the rosbag C++ API (ros_bag_writer.cpp, C++17 as ROS 1 needs): what a
// dVRK user's `rosbag record` of the stereo endoscope and a tracked probe holds.
#include <string>

#include "mcscan/io/recording.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::test {

struct StereoBagOptions {
  std::string left = "/jhu_daVinci/left/image_raw", right = "/jhu_daVinci/right/image_raw";
  std::string left_info = "/jhu_daVinci/left/camera_info", right_info = "/jhu_daVinci/right/camera_info";
  double t0_s = 1700000000.0;     // header stamps t0 + i / fps
  double right_delay_s = 0.002;   // the right eye's stamp lags (paired by stamp within a tolerance)
  bool right_first = true;        // write each right image before its left one (bag order != stamp order)
  bool compressed = false;        // sensor_msgs/CompressedImage (PNG) instead of Image
  std::string encoding = "bgr8";  // bgr8 or rgb8 (colour), mono8 (grey recordings)
  int extra_right_frames = 0;     // unpaired right images after the end
  std::string arm_pose = "/PSM1/measured_cp";  // the arm's PoseStamped at 100 Hz, as a dVRK bag has it ("" = none)
};
/// Every frame of `rec` as left/right images, camera_info once per frame, the arm's poses and an
/// unrelated topic (a reader of the stereo topics skips the rest).
void write_stereo_bag(const std::string& path, io::Recording& rec, const StereoBagOptions& o = {});

/// The images of `seq` on `image_topic` (mono8) and its `transform` on `pose_topic`
/// (geometry_msgs/PoseStamped, metres), stamped with the sequence's timestamps + t0_s.
void write_ultrasound_bag(const std::string& path, const ultrasound::Sequence& seq, const std::string& transform,
                          const std::string& image_topic, const std::string& pose_topic, double t0_s = 1700000000.0);

}  // namespace mcscan::test
