// The test bags, written with the rosbag C++ API (C++17: Debian's ROS 1 message headers).
#include <geometry_msgs/PoseStamped.h>
#include <rosbag/bag.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <std_msgs/String.h>

#include <Eigen/Geometry>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "bag_writer.h"

namespace mcscan::test {
namespace {

// ROS camera_info of one eye (REP 104: P's Tx = -fx' * baseline in metres), from the OpenCV
// calibration's rectification (mm). Written here independently of the reader under test.
sensor_msgs::CameraInfo info_of(const io::StereoCalibration& c, int eye, const std::string& frame) {
  sensor_msgs::CameraInfo ci;
  ci.header.frame_id = frame;
  ci.width = static_cast<std::uint32_t>(c.image_size.width);
  ci.height = static_cast<std::uint32_t>(c.image_size.height);
  const cv::Mat& K = eye == 0 ? c.M1 : c.M2;
  const cv::Mat& D = eye == 0 ? c.D1 : c.D2;
  const cv::Mat& R = eye == 0 ? c.R1 : c.R2;
  cv::Mat P = (eye == 0 ? c.P1 : c.P2).clone();
  P.at<double>(0, 3) /= 1000.0;
  P.at<double>(1, 3) /= 1000.0;
  ci.distortion_model = D.total() > 5 ? "rational_polynomial" : "plumb_bob";
  for (int i = 0; i < 9; ++i) ci.K[i] = K.at<double>(i / 3, i % 3), ci.R[i] = R.at<double>(i / 3, i % 3);
  for (int i = 0; i < 12; ++i) ci.P[i] = P.at<double>(i / 4, i % 4);
  for (std::size_t i = 0; i < D.total(); ++i) ci.D.push_back(D.at<double>(static_cast<int>(i)));
  return ci;
}

template <class Msg>
void fill_image(Msg& m, const cv::Mat& bgr_or_grey, const std::string& encoding, const ros::Time& t, const std::string& frame);

template <>
void fill_image(sensor_msgs::Image& m, const cv::Mat& img, const std::string& encoding, const ros::Time& t, const std::string& frame) {
  cv::Mat out = img;
  if (encoding == "rgb8") cv::cvtColor(img, out, cv::COLOR_BGR2RGB);
  if (encoding == "mono8" && img.channels() == 3) cv::cvtColor(img, out, cv::COLOR_BGR2GRAY);
  m.header.stamp = t;
  m.header.frame_id = frame;
  m.encoding = encoding;
  m.width = static_cast<std::uint32_t>(out.cols);
  m.height = static_cast<std::uint32_t>(out.rows);
  m.step = static_cast<std::uint32_t>(out.cols * out.elemSize());
  m.data.resize(static_cast<std::size_t>(m.step) * m.height);
  for (int r = 0; r < out.rows; ++r) std::memcpy(&m.data[static_cast<std::size_t>(r) * m.step], out.ptr(r), m.step);
}

template <>
void fill_image(sensor_msgs::CompressedImage& m, const cv::Mat& img, const std::string&, const ros::Time& t, const std::string& frame) {
  m.header.stamp = t;
  m.header.frame_id = frame;
  m.format = img.channels() == 3 ? "bgr8; png compressed bgr8" : "mono8; png compressed";
  cv::imencode(".png", img, m.data);
}

template <class Msg>
void write_images(rosbag::Bag& bag, io::Recording& rec, const StereoBagOptions& o) {
  const auto& c = rec.calibration();
  io::StereoCalibration cr = c;
  if (!cr.has_rectification()) cr.compute_rectification();
  const sensor_msgs::CameraInfo li = info_of(cr, 0, "left"), ri = info_of(cr, 1, "right");
  cv::Mat l, r;
  std_msgs::String note;
  note.data = "unrelated topic";
  for (std::size_t i = 0; i < rec.frame_count() + static_cast<std::size_t>(o.extra_right_frames); ++i) {
    const bool have_left = i < rec.frame_count();
    if (have_left) rec.read(i, l, r);
    const ros::Time tl(o.t0_s + static_cast<double>(i) / rec.fps()), tr(tl.toSec() + o.right_delay_s);
    Msg lm, rm;
    if (have_left) fill_image(lm, l, o.encoding, tl, "left");
    fill_image(rm, r, o.encoding, tr, "right");
    sensor_msgs::CameraInfo lci = li, rci = ri;
    lci.header.stamp = tl;
    rci.header.stamp = tr;
    // Receive times a little after the stamps, right first: the bag's order is not the stamps'.
    const ros::Time recv(tl.toSec() + 0.01);
    if (o.right_first) bag.write(o.right, recv, rm);
    if (have_left) bag.write(o.left, recv, lm);
    if (!o.right_first) bag.write(o.right, recv, rm);
    bag.write(o.left_info, recv, lci);
    bag.write(o.right_info, recv, rci);
    bag.write("/rosout_note", recv, note);
    for (int k = 0; k < 4 && !o.arm_pose.empty(); ++k) {  // 100 Hz, the tool drifting 1 mm/s in x
      const double t = tl.toSec() + 0.01 * k;
      geometry_msgs::PoseStamped p;
      p.header.stamp = ros::Time(t);
      p.header.frame_id = "PSM1_base";
      p.pose.position.x = 0.001 * (t - o.t0_s);
      p.pose.position.y = 0.02;
      p.pose.position.z = -0.1;
      p.pose.orientation.w = 1.0;
      bag.write(o.arm_pose, ros::Time(t + 0.001), p);
    }
  }
}

}  // namespace

void write_stereo_bag(const std::string& path, io::Recording& rec, const StereoBagOptions& o) {
  rosbag::Bag bag;
  bag.open(path, rosbag::bagmode::Write);
  bag.setCompression(rosbag::compression::LZ4);
  if (o.compressed) write_images<sensor_msgs::CompressedImage>(bag, rec, o);
  else write_images<sensor_msgs::Image>(bag, rec, o);
  bag.close();
}

void write_ultrasound_bag(const std::string& path, const ultrasound::Sequence& seq, const std::string& transform,
                          const std::string& image_topic, const std::string& pose_topic, double t0_s) {
  rosbag::Bag bag;
  bag.open(path, rosbag::bagmode::Write);
  for (const auto& f : seq.frames) {
    const ros::Time t(t0_s + f.timestamp_s);
    sensor_msgs::Image im;
    fill_image(im, f.image, "mono8", t, "us");
    bag.write(image_topic, t, im);
    const auto it = f.transforms.find(transform);
    if (it == f.transforms.end() || !it->second.valid) continue;
    const Eigen::Matrix4d& m = it->second.matrix;
    const Eigen::Quaterniond q(Eigen::Matrix3d(m.topLeftCorner<3, 3>()));
    geometry_msgs::PoseStamped p;
    p.header.stamp = ros::Time(t.toSec() + 0.001);  // tracker stamps are not the image's
    p.header.frame_id = "camera";
    p.pose.position.x = m(0, 3) / 1000.0;
    p.pose.position.y = m(1, 3) / 1000.0;
    p.pose.position.z = m(2, 3) / 1000.0;
    p.pose.orientation.w = q.w();
    p.pose.orientation.x = q.x();
    p.pose.orientation.y = q.y();
    p.pose.orientation.z = q.z();
    bag.write(pose_topic, p.header.stamp, p);
  }
  bag.close();
}

}  // namespace mcscan::test
