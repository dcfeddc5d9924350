#pragma once
// One ROS 1 node per process, shared by the back-ends (and the served simulator): initialised on
// first use (no SIGINT handler: the session owns SIGINT), callbacks on a 2-thread AsyncSpinner.
#include <ros/ros.h>

#include <geometry_msgs/PoseStamped.h>

#include <Eigen/Geometry>
#include <string>

namespace mcscan::live::ros1 {

/// Initialises ROS (node `name`, anonymous) once and checks the master; throws HardwareError
/// naming ROS_MASTER_URI when no master answers within timeout_s.
ros::NodeHandle& node(const std::string& name = "mcscan", double timeout_s = 5.0);

/// Joins a namespace and a relative topic: ("/PSM1", "measured_cp") -> "/PSM1/measured_cp".
std::string topic(const std::string& ns, const std::string& name);

/// PoseStamped (metres) -> base_from_ee (mm). Returns false (and the reason) on non-finite values
/// or a quaternion whose norm is off by more than max_q_error; the quaternion is normalised.
bool pose_from_msg(const geometry_msgs::Pose& p, double max_q_error, Eigen::Isometry3d& out_mm,
                   std::string& why);
/// base_from_ee (mm) -> Pose (metres, unit quaternion). Throws InvalidArgument on non-finite input.
geometry_msgs::Pose msg_from_pose(const Eigen::Isometry3d& pose_mm);

inline double stamp_s(const ros::Time& t) { return t.toSec(); }

}  // namespace mcscan::live::ros1
