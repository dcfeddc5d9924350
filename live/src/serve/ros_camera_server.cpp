// The served endoscope: left/right sensor_msgs/Image (bgr8) + camera_info at the scene's frame
// rate, both eyes with the same stamp (the frame's wall-clock time).
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <algorithm>
#include <chrono>
#include <deque>
#include <cmath>
#include <thread>

#include "../backends/ros_camera_info.h"
#include "../backends/ros_node.h"
#include "served_world.h"

namespace mcscan::live::serve {
namespace {

sensor_msgs::Image to_msg(const cv::Mat& bgr, const ros::Time& stamp, const std::string& frame) {
  sensor_msgs::Image m;
  m.header.stamp = stamp;
  m.header.frame_id = frame;
  m.height = static_cast<std::uint32_t>(bgr.rows);
  m.width = static_cast<std::uint32_t>(bgr.cols);
  m.encoding = bgr.channels() == 1 ? "mono8" : "bgr8";
  m.step = static_cast<std::uint32_t>(bgr.cols * bgr.elemSize());
  m.data.resize(static_cast<std::size_t>(m.step) * m.height);
  for (int r = 0; r < bgr.rows; ++r) std::memcpy(&m.data[static_cast<std::size_t>(r) * m.step], bgr.ptr(r), m.step);
  return m;
}

class CameraPart : public Part {
 public:
  CameraPart(ServedWorld& w, const SimDvrkServeOptions& o) : w_(w), o_(o) {
    ros::NodeHandle& nh = ros1::node("sim_dvrk");
    left_pub_ = nh.advertise<sensor_msgs::Image>(ros1::topic(o.camera_ns, "left/image_raw"), 2);
    right_pub_ = nh.advertise<sensor_msgs::Image>(ros1::topic(o.camera_ns, "right/image_raw"), 2);
    left_info_pub_ = nh.advertise<sensor_msgs::CameraInfo>(ros1::topic(o.camera_ns, "left/camera_info"), 2, true);
    right_info_pub_ = nh.advertise<sensor_msgs::CameraInfo>(ros1::topic(o.camera_ns, "right/camera_info"), 2, true);
    camera_info_from_calibration(w.world.calibration(), left_info_, right_info_);
    left_info_.header.frame_id = "left";
    right_info_.header.frame_id = "right";
    left_info_.header.stamp = right_info_.header.stamp = ros::Time::now();
    left_info_pub_.publish(left_info_);  // latched: a late subscriber gets the calibration at once
    right_info_pub_.publish(right_info_);
  }

  void run(std::atomic<bool>& stop) override {
    const double fps = w_.world.fps(), period = 1.0 / fps;
    std::size_t k = 0, published = 0;
    bool stalled = false;
    std::vector<double> delays_ms;
    std::deque<double> render_s;  // the last renders' durations
    double lead = 0.02;           // render this long ahead of the stamp (max of the last 25 + 2 ms)
    while (!stop) {
      // Frame k depicts time start + k / fps and is published at that time: it is rendered ahead
      // (the probe at its pose `lead` earlier, <= 0.2 mm at the session's speeds), so the served
      // camera adds no delay of its own when the machine keeps up. A late frame skips ahead.
      const double due = w_.start_utc_s + static_cast<double>(k) / fps;
      const double wait = due - lead - wall_clock_s();
      if (wait > 0) std::this_thread::sleep_for(std::chrono::duration<double>(std::min(wait, 0.1)));
      if (wall_clock_s() < due - lead) continue;
      const auto behind = static_cast<std::size_t>((wall_clock_s() + lead - w_.start_utc_s) * fps);
      if (behind > k) k = behind;
      const double t = w_.start_utc_s + static_cast<double>(k) / fps;
      ++k;
      if (FaultState::active(w_.faults.stall_camera_until)) {
        if (!stalled) w_.say("camera stalled");
        stalled = true;
        continue;
      }
      stalled = false;
      StereoFrame f;
      const double r0 = wall_clock_s();
      w_.world.render_at(w_.t_frames(t), w_.cam_from_transducer(), f, true);
      render_s.push_back(wall_clock_s() - r0 + 0.003);  // + the copy into the messages
      if (render_s.size() > 25) render_s.pop_front();
      lead = std::min(period, *std::max_element(render_s.begin(), render_s.end()) + 0.002);
      ros::Time stamp;
      stamp.fromSec(t);
      left_info_.header.stamp = right_info_.header.stamp = stamp;
      const sensor_msgs::Image left = to_msg(f.left, stamp, "left"), right = to_msg(f.right, stamp, "right");
      const double early = t - wall_clock_s();
      if (early > 0) std::this_thread::sleep_for(std::chrono::duration<double>(early));
      left_pub_.publish(left);
      right_pub_.publish(right);
      left_info_pub_.publish(left_info_);
      right_info_pub_.publish(right_info_);
      delays_ms.push_back(1000.0 * (wall_clock_s() - t));
      ++published;
    }
    // The served camera's own delay (a render longer than the lead, serialisation): part of any
    // latency measured from its stamps; a loaded machine can exceed the frame period (frames skipped).
    std::sort(delays_ms.begin(), delays_ms.end());
    if (!delays_ms.empty())
      w_.say("camera: " + std::to_string(published) + " frames published, " + std::to_string(k - published) +
             " skipped or stalled; stamp -> publish p50 " + std::to_string(delays_ms[delays_ms.size() / 2]) + " ms, p99 " +
             std::to_string(delays_ms[delays_ms.size() * 99 / 100]) + " ms");
  }

 private:
  ServedWorld& w_;
  SimDvrkServeOptions o_;
  ros::Publisher left_pub_, right_pub_, left_info_pub_, right_info_pub_;
  sensor_msgs::CameraInfo left_info_, right_info_;
};

}  // namespace

std::unique_ptr<Part> make_camera_part(ServedWorld& w, const SimDvrkServeOptions& o) {
  return std::make_unique<CameraPart>(w, o);
}

}  // namespace mcscan::live::serve
