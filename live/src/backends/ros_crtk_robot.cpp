// The CRTK robot back-end (dVRK 2.x PSM over ROS 1): subscribes measured_cp, setpoint_cp,
// operating_state; publishes servo_cp (unless dry-run) and hold. Safety on the wire: a watchdog
// thread holds the arm and records a stop reason as soon as measured_cp is older than the watchdog
// (time of arrival, wall clock), non-finite, or the arm leaves ENABLED; the destructor holds
// (when a goal was ever sent).
#include <crtk_msgs/operating_state.h>
#include <spdlog/spdlog.h>
#include <std_msgs/Empty.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <thread>

#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/session_clock.h"
#include "ros_node.h"

namespace mcscan::live {
namespace {

using Clock = std::chrono::steady_clock;

class CrtkRobot : public Robot {
 public:
  explicit CrtkRobot(const CrtkOptions& o) : o_(o) {
    ros::NodeHandle& nh = ros1::node("mcscan", o.connect_timeout_s);
    const auto hints = ros::TransportHints().tcpNoDelay();
    measured_sub_ = nh.subscribe(ros1::topic(o.arm, "measured_cp"), 10, &CrtkRobot::on_measured, this, hints);
    state_sub_ = nh.subscribe(ros1::topic(o.arm, "operating_state"), 10, &CrtkRobot::on_state, this, hints);
    servo_pub_ = nh.advertise<geometry_msgs::PoseStamped>(ros1::topic(o.arm, "servo_cp"), 10);
    hold_pub_ = nh.advertise<std_msgs::Empty>(ros1::topic(o.arm, "hold"), 10);
    wait_connected();
    watchdog_ = std::thread([this] { watch(); });
  }

  ~CrtkRobot() override {
    // Every exit path of a session that drove the arm ends with a hold; one that never sent a
    // goal (refused to start: arm not ready) publishes nothing at all.
    if (servo_count_ > 0) hold();
    {
      std::lock_guard<std::mutex> lock(mu_);
      quit_ = true;
    }
    cv_.notify_all();
    if (watchdog_.joinable()) watchdog_.join();
    // Give the hold time to leave the socket before the publisher is destroyed.
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }

  std::string name() const override { return "crtk" + o_.arm + (o_.dry_run ? " (dry run)" : ""); }

  RobotState measured_cp() override {
    check_watchdog();
    std::lock_guard<std::mutex> lock(mu_);
    RobotState s;
    s.base_from_ee = measured_;
    s.t_s = to_session_s(measured_stamp_s_);
    s.valid = have_measured_ && stop_.empty();
    // Its arrival on the wall clock (wall_now_s's steady clock): the session's watchdog.
    s.received_wall_s = std::chrono::duration<double>(measured_arrival_.time_since_epoch()).count();
    return s;
  }

  void servo_cp(const Eigen::Isometry3d& goal) override {
    check_watchdog();
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!stop_.empty()) return;  // stopped: the hold stands
    }
    if (!goal.matrix().allFinite()) {
      stop("servo_cp goal is not finite");
      return;
    }
    geometry_msgs::PoseStamped m;
    m.header.stamp = ros::Time::now();
    m.pose = ros1::msg_from_pose(goal);
    if (!o_.dry_run) servo_pub_.publish(m);
    ++servo_count_;
  }

  void hold() override {
    std_msgs::Empty e;
    hold_pub_.publish(e);
  }

  std::string not_ready_reason() const override {
    std::lock_guard<std::mutex> lock(mu_);
    if (!stop_.empty()) return stop_;
    if (state_ != "ENABLED")
      return "arm " + o_.arm + " is " + (state_.empty() ? "in no state" : state_) +
             ", not ENABLED (enable it from the dVRK console, or publish 'enable' on " +
             ros1::topic(o_.arm, "state_command") + ")";
    if (o_.require_homed && !homed_) return "arm " + o_.arm + " is ENABLED but not homed (home it from the dVRK console)";
    if (!o_.dry_run && servo_pub_.getNumSubscribers() == 0)
      return "nobody subscribes to " + ros1::topic(o_.arm, "servo_cp") + " (is the dVRK console running?)";
    return "";
  }

  std::string stop_reason() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return stop_;
  }

 private:
  void on_measured(const geometry_msgs::PoseStamped::ConstPtr& m) {
    Eigen::Isometry3d p;
    std::string why;
    if (!ros1::pose_from_msg(m->pose, o_.max_quaternion_error, p, why)) {
      stop("measured_cp rejected: " + why);
      return;
    }
    std::lock_guard<std::mutex> lock(mu_);
    measured_ = p;
    measured_stamp_s_ = m->header.stamp.isZero() ? wall_clock_s() : ros1::stamp_s(m->header.stamp);
    measured_arrival_ = Clock::now();
    have_measured_ = true;
  }

  void on_state(const crtk_msgs::operating_state::ConstPtr& m) {
    bool lost = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      lost = state_ == "ENABLED" && m->state != "ENABLED";
      state_ = m->state;
      homed_ = m->is_homed;
      have_state_ = true;
    }
    if (lost) stop("arm " + o_.arm + " left ENABLED (now " + m->state + ")");
  }

  void wait_connected() {
    const auto until = Clock::now() + std::chrono::duration<double>(o_.connect_timeout_s);
    for (;;) {
      bool ok;
      {
        std::lock_guard<std::mutex> lock(mu_);
        ok = have_state_ && have_measured_ && (o_.dry_run || servo_pub_.getNumSubscribers() > 0) &&
             hold_pub_.getNumSubscribers() > 0;
        if (ok) measured_arrival_ = Clock::now();  // the watchdog starts from here
      }
      if (ok) return;
      if (Clock::now() > until) {
        std::lock_guard<std::mutex> lock(mu_);
        std::string missing;
        if (!have_state_) missing += " " + ros1::topic(o_.arm, "operating_state");
        if (!have_measured_) missing += " " + ros1::topic(o_.arm, "measured_cp");
        if (!o_.dry_run && servo_pub_.getNumSubscribers() == 0) missing += " (subscriber of) " + ros1::topic(o_.arm, "servo_cp");
        if (hold_pub_.getNumSubscribers() == 0) missing += " (subscriber of) " + ros1::topic(o_.arm, "hold");
        throw HardwareError("CRTK arm " + o_.arm + ": nothing heard within " + std::to_string(o_.connect_timeout_s) +
                            " s on" + missing + " (is the dVRK console running, on this ROS master?)");
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }

  // The watchdog: checked on every call and by a thread at 1 kHz, so a stale measured_cp holds
  // the arm within about a millisecond of the limit even when the session is busy elsewhere.
  void check_watchdog() {
    double age_s;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!stop_.empty() || !have_measured_) return;
      age_s = std::chrono::duration<double>(Clock::now() - measured_arrival_).count();
    }
    if (age_s > o_.watchdog_s)
      stop("measured_cp is " + std::to_string(static_cast<int>(age_s * 1000)) + " ms old (watchdog " +
           std::to_string(static_cast<int>(o_.watchdog_s * 1000)) + " ms): " + ros1::topic(o_.arm, "measured_cp") +
           " stopped or the connection was lost");
  }

  void watch() {
    std::unique_lock<std::mutex> lock(mu_);
    while (!quit_) {
      cv_.wait_for(lock, std::chrono::milliseconds(1));
      if (quit_) break;
      lock.unlock();
      check_watchdog();
      if (!ros::ok()) stop("ROS shut down (lost the master?)");
      lock.lock();
    }
  }

  void stop(const std::string& why) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!stop_.empty()) return;
      stop_ = why;
    }
    hold();
    spdlog::error("crtk: hold: {}", why);
  }

  CrtkOptions o_;
  ros::Subscriber measured_sub_, state_sub_;
  ros::Publisher servo_pub_, hold_pub_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::thread watchdog_;
  bool quit_ = false;
  Eigen::Isometry3d measured_ = Eigen::Isometry3d::Identity();
  double measured_stamp_s_ = 0.0;
  Clock::time_point measured_arrival_{};
  bool have_measured_ = false, have_state_ = false, homed_ = false;
  std::string state_, stop_;
  std::atomic<std::size_t> servo_count_{0};
};

}  // namespace

std::unique_ptr<Robot> make_crtk_robot_impl(const CrtkOptions& o) { return std::make_unique<CrtkRobot>(o); }

}  // namespace mcscan::live
