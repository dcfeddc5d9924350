// Faults on the ROS topic /sim_dvrk/fault (std_msgs/String, the stdin grammar).
#include <std_msgs/String.h>

#include "../backends/ros_node.h"
#include "served_world.h"

namespace mcscan::live::serve {
namespace {

class FaultTopicPart : public Part {
 public:
  explicit FaultTopicPart(ServedWorld& w) : w_(w) {
    sub_ = ros1::node("sim_dvrk").subscribe<std_msgs::String>("/sim_dvrk/fault", 10, [this](const std_msgs::String::ConstPtr& m) {
      try {
        w_.apply(parse_fault(m->data));
      } catch (const std::exception& e) {
        w_.say(std::string("bad fault: ") + e.what());
      }
    });
  }
  void run(std::atomic<bool>&) override {}  // callbacks only

 private:
  ServedWorld& w_;
  ros::Subscriber sub_;
};

}  // namespace

std::unique_ptr<Part> make_fault_topic_part(ServedWorld& w) { return std::make_unique<FaultTopicPart>(w); }

}  // namespace mcscan::live::serve
