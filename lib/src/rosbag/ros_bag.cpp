// ROS 1 bags read with Debian's rosbag_storage: the module libmcscan_rosbag.so (its table at the
// end; bag_input.cpp loads it on the first bag, so rosbag_storage costs nothing at start-up). C++17: Debian's ROS 1 message headers need
// std::allocator<void>::rebind, removed in C++20 (this file includes only C++17-clean mcscan headers).
#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/TransformStamped.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <spdlog/spdlog.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>  // IMREAD_* flags only: decoding goes through the media module
#include <opencv2/imgproc.hpp>

#include "bag_api.h"
#include "mcscan/core/error.h"
#include "mcscan/io/ros_camera_info.h"
#include "mcscan/io/media.h"
#include "mcscan/rosbag/bag.h"

namespace mcscan::rosbag {
namespace {

const std::vector<std::string> kImageTypes = {"sensor_msgs/Image", "sensor_msgs/CompressedImage"};
const std::vector<std::string> kPoseTypes = {"geometry_msgs/PoseStamped", "geometry_msgs/TransformStamped"};

struct OpenBag {
  std::string path;
  std::unique_ptr<::rosbag::Bag> bag = std::make_unique<::rosbag::Bag>();
  std::map<std::string, std::string> types;  // topic -> message type
};

std::unique_ptr<OpenBag> open_bag(const std::string& path) {
  auto b = std::make_unique<OpenBag>();
  b->path = path;
  try {
    b->bag->open(path, ::rosbag::bagmode::Read);
    ::rosbag::View all(*b->bag);
    for (const auto* c : all.getConnections()) b->types[c->topic] = c->datatype;
  } catch (const ::rosbag::BagException& e) {
    throw FileError(path, std::string("cannot read as a ROS bag: ") + e.what());
  }
  return b;
}

std::string join(const std::vector<std::string>& v, const std::string& sep) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : sep) + x;
  return s;
}

std::string topic_list(const OpenBag& b) {
  if (b.types.empty()) return "none (the bag is empty)";
  std::vector<std::string> v;
  for (const auto& [t, type] : b.types) v.push_back(t + " (" + type + ")");
  return join(v, ", ");
}

void require_topic(const OpenBag& b, const std::string& topic, const std::string& option,
                   const std::vector<std::string>& types) {
  const auto it = b.types.find(topic);
  if (it == b.types.end())
    throw InvalidArgument(option, "topic '" + topic + "' is not in " + b.path + "; its topics: " + topic_list(b));
  if (std::find(types.begin(), types.end(), it->second) == types.end())
    throw InvalidArgument(option, "topic '" + topic + "' in " + b.path + " carries " + it->second + ", expected " +
                                      join(types, " or "));
}

// MessageInstance is copyable but not assignable: held by pointer so that the vectors sort.
using Message = std::shared_ptr<const ::rosbag::MessageInstance>;
struct Stamped {
  double t;
  Message m;
  std::int64_t ns = 0;  // the same stamp in whole nanoseconds (a double of epoch seconds holds only 0.24 us)
};

ros::Time stamp_of(const ros::Time& header_stamp, const ::rosbag::MessageInstance& m) {
  // An unset header stamp (0): the time the recorder received the message.
  return header_stamp.isZero() ? m.getTime() : header_stamp;
}
double seconds(const ros::Time& header_stamp, const ::rosbag::MessageInstance& m) { return stamp_of(header_stamp, m).toSec(); }
Stamped stamped(const ros::Time& header_stamp, const ::rosbag::MessageInstance& m, Message held) {
  const ros::Time t = stamp_of(header_stamp, m);
  return {t.toSec(), std::move(held), static_cast<std::int64_t>(t.toNSec())};
}

// The messages of `topic` sorted by header stamp.
std::vector<Stamped> stamped_images(const OpenBag& b, const std::string& topic) {
  std::vector<Stamped> out;
  ::rosbag::View view(*b.bag, ::rosbag::TopicQuery(topic));
  for (const ::rosbag::MessageInstance& m : view) {
    const auto held = std::make_shared<const ::rosbag::MessageInstance>(m);
    if (auto im = m.instantiate<sensor_msgs::Image>()) out.push_back(stamped(im->header.stamp, m, held));
    else if (auto c = m.instantiate<sensor_msgs::CompressedImage>()) out.push_back(stamped(c->header.stamp, m, held));
  }
  std::stable_sort(out.begin(), out.end(), [](const Stamped& a, const Stamped& c) { return a.t < c.t; });
  if (out.empty()) throw FileError(b.path, "topic '" + topic + "' has no image message");
  return out;
}

cv::Mat image_to_mat(const sensor_msgs::Image& m, const std::string& what) {
  int type;
  if (m.encoding == "bgr8" || m.encoding == "rgb8") type = CV_8UC3;
  else if (m.encoding == "mono8" || m.encoding == "8UC1") type = CV_8UC1;
  else if (m.encoding == "bgra8" || m.encoding == "rgba8") type = CV_8UC4;
  else throw FileError(what, "image encoding '" + m.encoding + "' (expected mono8, bgr8, rgb8, bgra8 or rgba8)");
  const cv::Mat view(static_cast<int>(m.height), static_cast<int>(m.width), type, const_cast<std::uint8_t*>(m.data.data()),
                     m.step);
  if (m.width == 0 || m.height == 0 || m.step < m.width * view.elemSize() ||
      m.data.size() < static_cast<std::size_t>(m.step) * m.height)
    throw FileError(what, "image data of " + std::to_string(m.data.size()) + " bytes does not hold " + std::to_string(m.width) +
                              "x" + std::to_string(m.height) + " " + m.encoding + " with step " + std::to_string(m.step));
  cv::Mat out;
  if (m.encoding == "rgb8") cv::cvtColor(view, out, cv::COLOR_RGB2BGR);
  else if (m.encoding == "bgra8") cv::cvtColor(view, out, cv::COLOR_BGRA2BGR);
  else if (m.encoding == "rgba8") cv::cvtColor(view, out, cv::COLOR_RGBA2BGR);
  else out = view.clone();
  return out;
}

// 8-bit grey or BGR.
cv::Mat decode(const ::rosbag::MessageInstance& m, const std::string& what) {
  if (auto im = m.instantiate<sensor_msgs::Image>()) return image_to_mat(*im, what);
  if (auto c = m.instantiate<sensor_msgs::CompressedImage>()) {
    const std::vector<unsigned char> buf(c->data.begin(), c->data.end());
    cv::Mat out = buf.empty() ? cv::Mat() : io::decode_image(buf, cv::IMREAD_UNCHANGED);
    if (out.empty()) throw FileError(what, "cannot decode the compressed image (format '" + c->format + "')");
    if (out.depth() != CV_8U) throw FileError(what, "compressed image is not 8-bit (format '" + c->format + "')");
    if (out.channels() == 4) cv::cvtColor(out, out, cv::COLOR_BGRA2BGR);
    return out;
  }
  throw FileError(what, "message is not a sensor_msgs/Image or CompressedImage");
}

io::RosCameraInfo to_info(const sensor_msgs::CameraInfo& ci, const std::string& what) {
  io::RosCameraInfo r;
  r.path = what;
  r.camera_name = ci.header.frame_id;
  r.distortion_model = ci.distortion_model;
  r.image_size = cv::Size(static_cast<int>(ci.width), static_cast<int>(ci.height));
  auto mat = [](const auto& a, int rows, int cols) {
    cv::Mat m(rows, cols, CV_64F);
    for (int i = 0; i < rows * cols; ++i) m.at<double>(i / cols, i % cols) = a[static_cast<std::size_t>(i)];
    return m;
  };
  r.K = mat(ci.K, 3, 3);
  r.R = mat(ci.R, 3, 3);
  r.P = mat(ci.P, 3, 4);
  r.D = ci.D.empty() ? cv::Mat::zeros(1, 5, CV_64F) : mat(ci.D, 1, static_cast<int>(ci.D.size()));
  return r;
}

std::string info_topic_for(const std::string& image_topic) {
  const auto slash = image_topic.rfind('/');
  return (slash == std::string::npos ? std::string() : image_topic.substr(0, slash)) + "/camera_info";
}

sensor_msgs::CameraInfo first_info(const OpenBag& b, const std::string& topic) {
  ::rosbag::View view(*b.bag, ::rosbag::TopicQuery(topic));
  for (const ::rosbag::MessageInstance& m : view)
    if (auto ci = m.instantiate<sensor_msgs::CameraInfo>()) return *ci;
  throw FileError(b.path, "topic '" + topic + "' has no camera_info message");
}

double median_interval(const std::vector<Stamped>& v) {
  std::vector<double> d;
  for (std::size_t i = 1; i < v.size(); ++i) d.push_back(v[i].t - v[i - 1].t);
  if (d.empty()) return 0;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
  return d[d.size() / 2];
}

class BagRecording : public io::Recording {
 public:
  BagRecording(const std::string& path, const StereoTopics& t) : bag_(open_bag(path)) {
    require_topic(*bag_, t.left, t.left_option, kImageTypes);
    require_topic(*bag_, t.right, t.right_option, kImageTypes);
    source_ = path + " (" + t.left + ", " + t.right + ")";
    const auto left = stamped_images(*bag_, t.left), right = stamped_images(*bag_, t.right);
    const double dt = median_interval(left);
    const double tol = t.max_pair_gap_s > 0 ? t.max_pair_gap_s : 0.25 * dt;
    // Each left image with the right one nearest in stamp, within the tolerance, in order.
    std::size_t j = 0;
    for (const auto& l : left) {
      while (j + 1 < right.size() && std::abs(right[j + 1].t - l.t) <= std::abs(right[j].t - l.t)) ++j;
      if (j < right.size() && std::abs(right[j].t - l.t) <= tol) {
        pairs_.push_back({l.m, right[j].m});
        t_.push_back(l.t);
        ns_.push_back(l.ns);
        ++j;
      }
    }
    if (pairs_.size() < 2)
      throw FileError(path, "only " + std::to_string(pairs_.size()) + " stereo pair(s) on " + t.left + " / " + t.right +
                                " within " + std::to_string(tol) + " s of each other (need 2; set the pairing tolerance)");
    if (pairs_.size() < left.size() || pairs_.size() < right.size())
      spdlog::warn("{}: {} stereo pairs from {} left and {} right images (stamps {:.4f} s apart at most)", path, pairs_.size(),
                   left.size(), right.size(), tol);
    // From the whole-nanosecond stamps, rounded to 1 uHz: a bag stamped at 25 Hz replays at exactly
    // 25 Hz, as its recording folder does (24.99999999 had made learn_s 6.5 s 162 frames, not 163).
    fps_ = static_cast<double>(pairs_.size() - 1) * 1e9 / static_cast<double>(ns_.back() - ns_.front());
    fps_ = std::round(fps_ * 1e6) / 1e6;
    std::size_t gaps = 0;
    for (std::size_t i = 1; i < t_.size(); ++i) gaps += t_[i] - t_[i - 1] > 1.5 * dt;
    if (gaps > 0) spdlog::warn("{}: {} gaps of more than 1.5 frame intervals in the stereo stream", path, gaps);

    cv::Mat l0, r0;
    read_pair(0, l0, r0);
    if (!t.calibration_files.empty()) {
      calib_ = io::read_stereo_calibration(t.calibration_files, l0.size());
    } else {
      const std::string li = t.left_info.empty() ? info_topic_for(t.left) : t.left_info;
      const std::string ri = t.right_info.empty() ? info_topic_for(t.right) : t.right_info;
      require_topic(*bag_, li, t.info_option, {"sensor_msgs/CameraInfo"});
      require_topic(*bag_, ri, t.info_option, {"sensor_msgs/CameraInfo"});
      calib_ = io::stereo_from_camera_info(to_info(first_info(*bag_, li), path + ":" + li),
                                           to_info(first_info(*bag_, ri), path + ":" + ri));
    }
    calib_.validate();
    if (l0.size() != calib_.image_size || r0.size() != calib_.image_size)
      throw FileError(path, "images are " + std::to_string(l0.cols) + "x" + std::to_string(l0.rows) + " but the calibration is " +
                                std::to_string(calib_.image_size.width) + "x" + std::to_string(calib_.image_size.height));
  }

  std::size_t frame_count() const override { return pairs_.size(); }
  double fps() const override { return fps_; }
  const io::StereoCalibration& calibration() const override { return calib_; }
  void read(std::size_t i, cv::Mat& left, cv::Mat& right) override {
    if (i >= pairs_.size()) throw FileError(source_, "frame " + std::to_string(i) + " out of range");
    read_pair(i, left, right);
    if (want_grey_) {
      if (left.channels() == 3) cv::cvtColor(left, left, cv::COLOR_BGR2GRAY);
      if (right.channels() == 3) cv::cvtColor(right, right, cv::COLOR_BGR2GRAY);
    }
    if (left.size() != calib_.image_size || right.size() != calib_.image_size)
      throw FileError(source_, "frame " + std::to_string(i) + " is not " + std::to_string(calib_.image_size.width) + "x" +
                                   std::to_string(calib_.image_size.height));
  }
  void set_grey(bool grey) override { want_grey_ = grey; }
  const std::string& source() const override { return source_; }
  std::optional<std::string> ground_truth_path() const override { return std::nullopt; }

 private:
  bool want_grey_ = false;
  void read_pair(std::size_t i, cv::Mat& left, cv::Mat& right) {
    const std::string what = source_ + " frame " + std::to_string(i);
    try {
      left = decode(*pairs_[i].first, what + " left");
      right = decode(*pairs_[i].second, what + " right");
    } catch (const ::rosbag::BagException& e) {
      throw FileError(bag_->path, "cannot read frame " + std::to_string(i) + ": " + e.what());
    }
  }

  std::unique_ptr<OpenBag> bag_;
  std::vector<std::pair<Message, Message>> pairs_;
  std::vector<double> t_;
  std::vector<std::int64_t> ns_;
  double fps_ = 0;
  io::StereoCalibration calib_;
  std::string source_;
};

struct StampedPose {
  double t;
  Eigen::Matrix4d m;
};

Eigen::Matrix4d to_matrix(const Eigen::Quaterniond& q, const Eigen::Vector3d& p_m) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = q.normalized().toRotationMatrix();
  m.topRightCorner<3, 1>() = 1000.0 * p_m;  // ROS metres -> mm
  return m;
}

std::vector<StampedPose> read_poses(const OpenBag& b, const std::string& topic) {
  std::vector<StampedPose> out;
  ::rosbag::View view(*b.bag, ::rosbag::TopicQuery(topic));
  for (const ::rosbag::MessageInstance& m : view) {
    if (auto p = m.instantiate<geometry_msgs::PoseStamped>()) {
      const auto& q = p->pose.orientation;
      const auto& x = p->pose.position;
      out.push_back({seconds(p->header.stamp, m), to_matrix({q.w, q.x, q.y, q.z}, {x.x, x.y, x.z})});
    } else if (auto tr = m.instantiate<geometry_msgs::TransformStamped>()) {
      const auto& q = tr->transform.rotation;
      const auto& x = tr->transform.translation;
      out.push_back({seconds(tr->header.stamp, m), to_matrix({q.w, q.x, q.y, q.z}, {x.x, x.y, x.z})});
    }
  }
  std::stable_sort(out.begin(), out.end(), [](const StampedPose& a, const StampedPose& c) { return a.t < c.t; });
  if (out.empty()) throw FileError(b.path, "topic '" + topic + "' has no pose message");
  return out;
}

}  // namespace

std::vector<std::pair<std::string, std::string>> bag_topics(const std::string& path) {
  const auto b = open_bag(path);
  return {b->types.begin(), b->types.end()};
}

std::unique_ptr<io::Recording> open_stereo_bag(const std::string& path, const StereoTopics& topics) {
  return std::make_unique<BagRecording>(path, topics);
}

ultrasound::Sequence read_ultrasound_bag(const std::string& path, const UltrasoundTopics& t) {
  const auto b = open_bag(path);
  require_topic(*b, t.image, t.image_option, kImageTypes);
  if (!t.pose.empty()) require_topic(*b, t.pose, t.pose_option, kPoseTypes);
  const auto images = stamped_images(*b, t.image);
  const auto poses = t.pose.empty() ? std::vector<StampedPose>() : read_poses(*b, t.pose);
  ultrasound::Sequence seq;
  seq.spacing_mm = {t.spacing_mm_x, t.spacing_mm_y, 1.0};
  std::size_t j = 0, unmatched = 0;
  for (std::size_t i = 0; i < images.size(); ++i) {
    ultrasound::SequenceFrame f;
    try {
      f.image = decode(*images[i].m, path + ":" + t.image + " message " + std::to_string(i));
    } catch (const ::rosbag::BagException& e) {
      throw FileError(path, "cannot read image " + std::to_string(i) + ": " + e.what());
    }
    if (f.image.channels() == 3) cv::cvtColor(f.image, f.image, cv::COLOR_BGR2GRAY);
    if (i == 0) {
      seq.width = f.image.cols;
      seq.height = f.image.rows;
    } else if (f.image.cols != seq.width || f.image.rows != seq.height) {
      throw FileError(path, t.image + " message " + std::to_string(i) + " is " + std::to_string(f.image.cols) + "x" +
                                std::to_string(f.image.rows) + ", the first is " + std::to_string(seq.width) + "x" +
                                std::to_string(seq.height));
    }
    f.timestamp_s = images[i].t;
    if (!poses.empty()) {
      while (j + 1 < poses.size() && std::abs(poses[j + 1].t - f.timestamp_s) <= std::abs(poses[j].t - f.timestamp_s)) ++j;
      ultrasound::FrameTransform ft;
      ft.matrix = poses[j].m;
      ft.valid = std::abs(poses[j].t - f.timestamp_s) <= t.max_pose_gap_s;
      unmatched += !ft.valid;
      f.transforms[t.pose_name] = ft;
    }
    seq.frames.push_back(std::move(f));
  }
  if (unmatched > 0)
    spdlog::warn("{}: {} of {} images have no pose on {} within {} s (their {} is INVALID)", path, unmatched, images.size(),
                 t.pose, t.max_pose_gap_s, t.pose_name);
  return seq;
}

}  // namespace mcscan::rosbag

// The module's entry (hidden visibility for everything else): the functions above, which the
// executable's bag_topics / open_stereo_bag / read_ultrasound_bag forward to.
extern "C" __attribute__((visibility("default"))) const void* mcscan_rosbag_api() {
  static const mcscan::rosbag::detail::BagApi api{&mcscan::rosbag::bag_topics, &mcscan::rosbag::open_stereo_bag,
                                                  &mcscan::rosbag::read_ultrasound_bag};
  return &api;
}
