#include "ros_node.h"

#include <cmath>
#include <cstdlib>
#include <memory>
#include <mutex>

#include "mcscan/live/hardware_backends.h"

namespace mcscan::live::ros1 {

namespace {
// Never destroyed: roscpp's own statics may be gone by then. Instead, an exit handler registered
// after ros::init (so it runs before those statics are destroyed) stops the spinner and ROS.
ros::NodeHandle* g_nh = nullptr;
ros::AsyncSpinner* g_spinner = nullptr;
void shutdown_at_exit() {
  if (g_spinner) g_spinner->stop();
  ros::shutdown();
}
}  // namespace

ros::NodeHandle& node(const std::string& name, double timeout_s) {
  static std::mutex mu;
  std::lock_guard<std::mutex> lock(mu);
  if (g_nh) return *g_nh;
  const char* uri = std::getenv("ROS_MASTER_URI");
  const std::string where = uri ? std::string("ROS_MASTER_URI=") + uri : "ROS_MASTER_URI unset (http://localhost:11311)";
  if (!ros::isInitialized()) {
    ros::M_string remap;
    ros::init(remap, name, ros::init_options::NoSigintHandler | ros::init_options::AnonymousName |
                                ros::init_options::NoRosout);
  }
  const ros::WallTime until = ros::WallTime::now() + ros::WallDuration(timeout_s);
  while (!ros::master::check()) {
    if (ros::WallTime::now() > until)
      throw HardwareError("no ROS master answers at " + where + " (start one: roscore, or rosmaster --core)");
    ros::WallDuration(0.1).sleep();
  }
  g_nh = new ros::NodeHandle();
  g_spinner = new ros::AsyncSpinner(2);
  g_spinner->start();
  std::atexit(shutdown_at_exit);
  return *g_nh;
}

std::string topic(const std::string& ns, const std::string& name) {
  std::string n = ns;
  while (!n.empty() && n.back() == '/') n.pop_back();
  return n + "/" + name;
}

bool pose_from_msg(const geometry_msgs::Pose& p, double max_q_error, Eigen::Isometry3d& out, std::string& why) {
  const double v[7] = {p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                       p.orientation.z, p.orientation.w};
  for (double x : v)
    if (!std::isfinite(x)) {
      why = "non-finite value";
      return false;
    }
  Eigen::Quaterniond q(p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z);
  const double n = q.norm();
  if (std::abs(n - 1.0) > max_q_error) {
    why = "quaternion norm " + std::to_string(n) + " (expected 1)";
    return false;
  }
  q.normalize();
  out.setIdentity();
  out.linear() = q.toRotationMatrix();
  out.translation() = 1000.0 * Eigen::Vector3d(p.position.x, p.position.y, p.position.z);  // m -> mm
  return true;
}

geometry_msgs::Pose msg_from_pose(const Eigen::Isometry3d& t) {
  if (!t.matrix().allFinite()) throw InvalidArgument("servo_cp", "non-finite goal");
  Eigen::Quaterniond q(t.linear());
  q.normalize();
  geometry_msgs::Pose p;
  p.position.x = t.translation().x() / 1000.0;  // mm -> m
  p.position.y = t.translation().y() / 1000.0;
  p.position.z = t.translation().z() / 1000.0;
  p.orientation.x = q.x();
  p.orientation.y = q.y();
  p.orientation.z = q.z();
  p.orientation.w = q.w();
  return p;
}

}  // namespace mcscan::live::ros1
