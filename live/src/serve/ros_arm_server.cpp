// The served PSM: CRTK topics of a dVRK 2.x arm over the simulated PSM, stepped in wall-clock time.
#include <crtk_msgs/StringStamped.h>
#include <crtk_msgs/operating_state.h>
#include <std_msgs/Empty.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "../backends/ros_node.h"
#include "served_world.h"

namespace mcscan::live::serve {
namespace {

class ArmPart : public Part {
 public:
  ArmPart(ServedWorld& w, const SimDvrkServeOptions& o) : w_(w), o_(o) {
    ros::NodeHandle& nh = ros1::node("sim_dvrk");
    const auto hints = ros::TransportHints().tcpNoDelay();
    measured_pub_ = nh.advertise<geometry_msgs::PoseStamped>(ros1::topic(o.arm, "measured_cp"), 10);
    setpoint_pub_ = nh.advertise<geometry_msgs::PoseStamped>(ros1::topic(o.arm, "setpoint_cp"), 10);
    state_pub_ = nh.advertise<crtk_msgs::operating_state>(ros1::topic(o.arm, "operating_state"), 1, true);
    servo_sub_ = nh.subscribe(ros1::topic(o.arm, "servo_cp"), 10, &ArmPart::on_servo, this, hints);
    hold_sub_ = nh.subscribe(ros1::topic(o.arm, "hold"), 10, &ArmPart::on_hold, this, hints);
    command_sub_ = nh.subscribe(ros1::topic(o.arm, "state_command"), 10, &ArmPart::on_command, this, hints);
    enabled_ = !o.start_disabled;
    homed_ = !o.start_disabled;
    {
      std::lock_guard<std::mutex> lock(w_.mu);
      setpoint_ = w_.world.psm().measured_cp();
    }
    publish_state();
  }

  void run(std::atomic<bool>& stop) override {
    using Clock = std::chrono::steady_clock;
    const auto period = std::chrono::duration<double>(1.0 / o_.measured_rate_hz);
    auto next = Clock::now();
    auto last = next;
    int tick = 0;
    while (!stop) {
      next += std::chrono::duration_cast<Clock::duration>(period);
      std::this_thread::sleep_until(next);
      const auto now = Clock::now();
      const double dt = std::min(0.05, std::chrono::duration<double>(now - last).count());
      last = now;
      Eigen::Isometry3d measured, setpoint;
      {
        std::lock_guard<std::mutex> lock(w_.mu);
        w_.world.psm().step(dt);
        measured = w_.world.psm().measured_cp();
        setpoint = setpoint_;
      }
      if (w_.faults.disable_arm.exchange(false)) {
        {
          std::lock_guard<std::mutex> lock(state_mu_);
          enabled_ = false;
        }
        publish_state();
      }
      const ros::Time stamp = ros::Time::now();
      if (!FaultState::active(w_.faults.drop_measured_until)) publish_pose(measured_pub_, measured, stamp);
      publish_pose(setpoint_pub_, setpoint, stamp);
      if (++tick % static_cast<int>(std::max(1.0, o_.measured_rate_hz / 10)) == 0) publish_state();  // 10 Hz
    }
  }

 private:
  static void publish_pose(ros::Publisher& p, const Eigen::Isometry3d& t, const ros::Time& stamp) {
    geometry_msgs::PoseStamped m;
    m.header.stamp = stamp;
    m.header.frame_id = "PSM1_base";
    m.pose = ros1::msg_from_pose(t);
    p.publish(m);
  }

  void publish_state() {
    crtk_msgs::operating_state s;
    s.header.stamp = ros::Time::now();
    {
      std::lock_guard<std::mutex> lock(state_mu_);
      s.state = enabled_ ? "ENABLED" : "DISABLED";
      s.is_homed = homed_;
    }
    s.is_busy = false;
    state_pub_.publish(s);
  }

  bool can_move() {
    std::lock_guard<std::mutex> lock(state_mu_);
    return enabled_ && homed_;
  }

  void on_servo(const geometry_msgs::PoseStamped::ConstPtr& m) {
    Eigen::Isometry3d goal;
    std::string why;
    if (!ros1::pose_from_msg(m->pose, 1e-3, goal, why)) {
      w_.say("servo_cp rejected: " + why);
      return;
    }
    if (!can_move()) return;  // a disabled dVRK ignores servo commands
    {
      std::lock_guard<std::mutex> lock(w_.mu);
      w_.world.set_probe_visible(true);  // parked out of view, as in-process, until first commanded
      w_.world.psm().servo_cp(goal);
      setpoint_ = goal;
    }
    last_servo_utc_ = wall_clock_s();
    if (servo_count_++ == 0) w_.say("servo_cp received");
    if (held_.exchange(false)) w_.say("servo_cp received after a hold");  // the arm moves again
  }

  void on_hold(const std_msgs::Empty::ConstPtr&) {
    {
      std::lock_guard<std::mutex> lock(w_.mu);
      auto& psm = w_.world.psm();
      psm.servo_jp(psm.measured_js());
      setpoint_ = psm.measured_cp();
    }
    char b[96];
    std::snprintf(b, sizeof b, "hold received (after %zu servo_cp, the last at %.6f)", servo_count_.load(), last_servo_utc_.load());
    w_.say(b);
    held_ = true;
  }

  void on_command(const crtk_msgs::StringStamped::ConstPtr& m) {
    {
      std::lock_guard<std::mutex> lock(state_mu_);
      if (m->string == "enable" || m->string == "resume") enabled_ = true;
      else if (m->string == "disable" || m->string == "pause") enabled_ = false;
      else if (m->string == "home") homed_ = enabled_;
      else if (m->string == "unhome") homed_ = false;
    }
    w_.say("state_command " + m->string);
    publish_state();
  }

  ServedWorld& w_;
  SimDvrkServeOptions o_;
  ros::Publisher measured_pub_, setpoint_pub_, state_pub_;
  ros::Subscriber servo_sub_, hold_sub_, command_sub_;
  std::mutex state_mu_;
  bool enabled_ = true, homed_ = true;
  Eigen::Isometry3d setpoint_ = Eigen::Isometry3d::Identity();  // under w_.mu
  std::atomic<std::size_t> servo_count_{0};
  std::atomic<double> last_servo_utc_{0};  // wall clock of the last servo_cp that moved the arm
  std::atomic<bool> held_{false};          // a hold arrived and no servo_cp since
};

}  // namespace

std::unique_ptr<Part> make_arm_part(ServedWorld& w, const SimDvrkServeOptions& o) {
  return std::make_unique<ArmPart>(w, o);
}

}  // namespace mcscan::live::serve
