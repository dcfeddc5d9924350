#pragma once
// OpenCV stereo calibration (mm) <-> the two sensor_msgs/CameraInfo of a ROS stereo camera
// (metres in the right P's Tx = -fx' * baseline).
#include <sensor_msgs/CameraInfo.h>

#include "mcscan/io/calibration.h"

namespace mcscan::live {

io::StereoCalibration calibration_from_camera_info(const sensor_msgs::CameraInfo& left,
                                                   const sensor_msgs::CameraInfo& right);
/// Needs the rectification (R1 R2 P1 P2); computes it on a copy when absent.
void camera_info_from_calibration(const io::StereoCalibration& calib, sensor_msgs::CameraInfo& left,
                                  sensor_msgs::CameraInfo& right);

}  // namespace mcscan::live
