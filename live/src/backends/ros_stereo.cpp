// The ROS stereo back-end: left/right sensor_msgs/Image paired by header stamp, calibration from
// the two camera_info (or an OpenCV file).
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdio>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <opencv2/imgproc.hpp>

#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/session_clock.h"
#include "ros_camera_info.h"
#include "ros_node.h"

namespace mcscan::live {

namespace {

using Clock = std::chrono::steady_clock;

struct Stamped {
  double t = 0;  // UTC
  cv::Mat image;
  double arrival_s = -1;  // session clock: when this side (for a pair: both sides) had arrived
};

cv::Mat to_mat(const sensor_msgs::Image& m, std::string& why) {
  int type;
  if (m.encoding == "bgr8" || m.encoding == "rgb8") type = CV_8UC3;
  else if (m.encoding == "mono8") type = CV_8UC1;
  else if (m.encoding == "bgra8" || m.encoding == "rgba8") type = CV_8UC4;
  else {
    why = "encoding '" + m.encoding + "' (expected bgr8, rgb8, bgra8, rgba8 or mono8)";
    return {};
  }
  const cv::Mat view(static_cast<int>(m.height), static_cast<int>(m.width), type,
                     const_cast<std::uint8_t*>(m.data.data()), m.step);
  if (m.data.size() < static_cast<std::size_t>(m.step) * m.height || m.step < m.width * view.elemSize()) {
    why = "data size " + std::to_string(m.data.size()) + " does not match " + std::to_string(m.width) + "x" +
          std::to_string(m.height) + " step " + std::to_string(m.step);
    return {};
  }
  cv::Mat out;
  if (m.encoding == "rgb8") cv::cvtColor(view, out, cv::COLOR_RGB2BGR);
  else if (m.encoding == "bgra8") cv::cvtColor(view, out, cv::COLOR_BGRA2BGR);
  else if (m.encoding == "rgba8") cv::cvtColor(view, out, cv::COLOR_RGBA2BGR);
  else out = view.clone();
  return out;
}

class RosStereo : public StereoSource {
 public:
  explicit RosStereo(const RosCameraOptions& o) : o_(o) {
    ros::NodeHandle& nh = ros1::node("mcscan", o.connect_timeout_s);
    const auto hints = ros::TransportHints().tcpNoDelay();
    left_sub_ = nh.subscribe<sensor_msgs::Image>(o.left_image, 4, [this](const sensor_msgs::Image::ConstPtr& m) { on_image(*m, true); }, {}, hints);
    right_sub_ = nh.subscribe<sensor_msgs::Image>(o.right_image, 4, [this](const sensor_msgs::Image::ConstPtr& m) { on_image(*m, false); }, {}, hints);
    if (!o.calibration_file.empty()) {
      calib_ = io::read_stereo_calibration(o.calibration_file);
    } else {
      auto l = ros::topic::waitForMessage<sensor_msgs::CameraInfo>(o.left_info, nh, ros::Duration(o.connect_timeout_s));
      auto r = ros::topic::waitForMessage<sensor_msgs::CameraInfo>(o.right_info, nh, ros::Duration(o.connect_timeout_s));
      if (!l || !r)
        throw HardwareError("no camera_info on " + std::string(!l ? o.left_info : o.right_info) + " within " +
                            std::to_string(o.connect_timeout_s) + " s (give a calibration file instead: calibration_file)");
      calib_ = calibration_from_camera_info(*l, *r);
    }
    calib_.validate();
    // The first pair: from here on a gap longer than timeout_s is a stall.
    std::unique_lock<std::mutex> lock(mu_);
    if (!cv_.wait_for(lock, std::chrono::duration<double>(o.connect_timeout_s), [&] { return !pairs_.empty() || !stop_.empty(); }))
      throw HardwareError("no synchronised stereo pair on " + o.left_image + " / " + o.right_image + " within " +
                          std::to_string(o.connect_timeout_s) + " s (is the endoscope publishing? stamps of both eyes within " +
                          std::to_string(o.sync_tolerance_s) + " s?)");
    if (!stop_.empty()) throw HardwareError(stop_);
  }

  const io::StereoCalibration& calibration() const override { return calib_; }
  double fps() const override { return o_.fps; }
  void set_stall_timeout(double timeout_s) override {
    std::lock_guard<std::mutex> lock(mu_);
    o_.timeout_s = timeout_s;
  }

  bool grab(StereoFrame& f, bool /*need_right*/) override {
    std::unique_lock<std::mutex> lock(mu_);
    if (!stop_.empty()) return false;
    // A stall is measured from the last pair's arrival, not from this call.
    const auto deadline = last_pair_ + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(o_.timeout_s));
    if (!cv_.wait_until(lock, deadline, [&] { return !pairs_.empty() || !stop_.empty(); })) {
      char b[64];
      std::snprintf(b, sizeof b, "%.3f", std::chrono::duration<double>(Clock::now() - last_pair_).count());
      stop_ = "no synchronised stereo pair on " + o_.left_image + " / " + o_.right_image + " for " + b + " s (limit " +
              std::to_string(o_.timeout_s) + " s): the camera stalled or stopped";
      return false;
    }
    if (!stop_.empty()) return false;
    auto [l, r] = std::move(pairs_.front());
    pairs_.pop_front();
    if (l.image.size() != calib_.image_size) {
      stop_ = "image " + std::to_string(l.image.cols) + "x" + std::to_string(l.image.rows) + " on " + o_.left_image +
              " does not match the calibration's " + std::to_string(calib_.image_size.width) + "x" +
              std::to_string(calib_.image_size.height);
      return false;
    }
    f.index = index_++;
    f.t_s = to_session_s(l.t);
    f.arrival_s = l.arrival_s;
    f.left = l.image;
    f.right = r.image;  // delivered even when not needed: it is already decoded
    return true;
  }

  std::string stop_reason() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return stop_;
  }

  double last_arrival_s() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return last_arrival_s_;
  }

 private:
  void on_image(const sensor_msgs::Image& m, bool left) {
    std::string why;
    cv::Mat img = to_mat(m, why);
    std::lock_guard<std::mutex> lock(mu_);
    if (img.empty()) {
      if (stop_.empty()) stop_ = (left ? o_.left_image : o_.right_image) + ": " + why;
      cv_.notify_all();
      return;
    }
    auto& mine = left ? left_ : right_;
    mine.push_back({m.header.stamp.toSec(), img});
    if (mine.size() > 8) mine.pop_front();
    match();
  }

  // Pairs the oldest frames whose stamps agree; a frame older than the other side's oldest by
  // more than the tolerance has no partner and is dropped.
  void match() {
    while (!left_.empty() && !right_.empty()) {
      const double d = left_.front().t - right_.front().t;
      if (std::abs(d) <= o_.sync_tolerance_s) {
        pairs_.emplace_back(std::move(left_.front()), std::move(right_.front()));
        pairs_.back().first.arrival_s = last_arrival_s_ = session_now_s();
        last_pair_ = Clock::now();
        left_.pop_front();
        right_.pop_front();
        if (pairs_.size() > 1) {  // live: the session gets the newest pair, never a queued old one
          pairs_.pop_front();
          ++dropped_;
        }
        cv_.notify_all();
      } else if (d < 0) {
        left_.pop_front();
      } else {
        right_.pop_front();
      }
    }
  }

  RosCameraOptions o_;
  io::StereoCalibration calib_;
  ros::Subscriber left_sub_, right_sub_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Stamped> left_, right_;
  std::deque<std::pair<Stamped, Stamped>> pairs_;
  std::size_t index_ = 0, dropped_ = 0;
  Clock::time_point last_pair_ = Clock::now();  // arrival of the newest pair (under mu_)
  double last_arrival_s_ = -1;                  // the same on the session clock
  std::string stop_;
};

}  // namespace

// camera_info -> OpenCV stereo calibration. ROS: P_right(0,3) = Tx = -fx' * B (metres); with the
// rectifying rotations R_l, R_r: p_right = R_r^T (R_l p_left + (Tx/fx', 0, 0)).
io::StereoCalibration calibration_from_camera_info(const sensor_msgs::CameraInfo& l, const sensor_msgs::CameraInfo& r) {
  auto mat = [](const auto& a, int rows, int cols) {
    cv::Mat m(rows, cols, CV_64F);
    for (int i = 0; i < rows * cols; ++i) m.at<double>(i / cols, i % cols) = a[i];
    return m;
  };
  auto dist = [](const std::vector<double>& d) {
    cv::Mat m(1, static_cast<int>(d.size()), CV_64F);
    for (std::size_t i = 0; i < d.size(); ++i) m.at<double>(0, static_cast<int>(i)) = d[i];
    return d.empty() ? cv::Mat::zeros(1, 5, CV_64F) : m;
  };
  for (const auto* ci : {&l, &r})
    if (!ci->distortion_model.empty() && ci->distortion_model != "plumb_bob" && ci->distortion_model != "rational_polynomial")
      throw HardwareError("camera_info distortion_model '" + ci->distortion_model + "' (expected plumb_bob or rational_polynomial)");
  if (l.width != r.width || l.height != r.height || l.width == 0)
    throw HardwareError("camera_info sizes differ or are zero: left " + std::to_string(l.width) + "x" + std::to_string(l.height) +
                        ", right " + std::to_string(r.width) + "x" + std::to_string(r.height));
  io::StereoCalibration c;
  c.image_size = cv::Size(static_cast<int>(l.width), static_cast<int>(l.height));
  c.M1 = mat(l.K, 3, 3);
  c.M2 = mat(r.K, 3, 3);
  c.D1 = dist(l.D);
  c.D2 = dist(r.D);
  c.R1 = mat(l.R, 3, 3);
  c.R2 = mat(r.R, 3, 3);
  c.P1 = mat(l.P, 3, 4);
  c.P2 = mat(r.P, 3, 4);
  const double fx = c.P2.at<double>(0, 0);
  if (!(fx > 0)) throw HardwareError("right camera_info P has fx = " + std::to_string(fx));
  const double tx_mm = 1000.0 * c.P2.at<double>(0, 3) / fx;  // = -baseline (mm)
  c.P1.at<double>(0, 3) *= 1000.0;
  c.P2.at<double>(0, 3) *= 1000.0;  // OpenCV's P2 carries Tx in the calibration's unit (mm)
  const cv::Mat t = (cv::Mat_<double>(3, 1) << tx_mm, 0.0, 0.0);
  c.R = c.R2.t() * c.R1;
  c.T = c.R2.t() * t;
  // Q as cv::stereoRectify's (CALIB_ZERO_DISPARITY).
  const double cx = c.P1.at<double>(0, 2), cy = c.P1.at<double>(1, 2), cx2 = c.P2.at<double>(0, 2);
  c.Q = (cv::Mat_<double>(4, 4) << 1, 0, 0, -cx, 0, 1, 0, -cy, 0, 0, 0, c.P1.at<double>(0, 0), 0, 0, -1.0 / tx_mm,
         (cx - cx2) / tx_mm);
  return c;
}

void camera_info_from_calibration(const io::StereoCalibration& calib, sensor_msgs::CameraInfo& l, sensor_msgs::CameraInfo& r) {
  io::StereoCalibration c = calib;
  if (!c.has_rectification()) c.compute_rectification();
  auto put = [](const cv::Mat& m, auto& a) {
    for (int i = 0; i < m.rows * m.cols; ++i) a[i] = m.at<double>(i / m.cols, i % m.cols);
  };
  auto fill = [&](sensor_msgs::CameraInfo& ci, const cv::Mat& k, const cv::Mat& d, const cv::Mat& rr, cv::Mat p) {
    ci.width = static_cast<std::uint32_t>(c.image_size.width);
    ci.height = static_cast<std::uint32_t>(c.image_size.height);
    ci.distortion_model = d.total() > 5 ? "rational_polynomial" : "plumb_bob";
    ci.D.assign(d.begin<double>(), d.end<double>());
    put(k, ci.K);
    put(rr, ci.R);
    p = p.clone();
    p.at<double>(0, 3) /= 1000.0;  // mm -> m
    p.at<double>(1, 3) /= 1000.0;
    put(p, ci.P);
  };
  fill(l, c.M1, c.D1, c.R1, c.P1);
  fill(r, c.M2, c.D2, c.R2, c.P2);
}

std::unique_ptr<StereoSource> make_ros_stereo_impl(const RosCameraOptions& o) { return std::make_unique<RosStereo>(o); }

}  // namespace mcscan::live
