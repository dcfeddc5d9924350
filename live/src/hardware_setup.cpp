// The hardware back-ends a session config names (hardware_backends.h), with its input files.
#include "mcscan/live/hardware_setup.h"

#include <filesystem>

#include "mcscan/core/error.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/servo_interpolator.h"

namespace mcscan::live {

namespace {

std::unique_ptr<StereoSource> make_camera(const SessionConfig& cfg) {
  const HardwareConfig& hw = cfg.hardware;
  if (cfg.camera == "ros") {
    RosCameraOptions o;
    o.left_image = hw.left_image;
    o.right_image = hw.right_image;
    o.left_info = hw.left_info;
    o.right_info = hw.right_info;
    o.calibration_file = cfg.inputs.calibration;
    return make_ros_stereo(o);
  }
  if (cfg.camera == "capture") {
    CaptureOptions o;
    o.left = hw.capture_left;
    o.right = hw.capture_right;
    o.gstreamer = hw.capture_gstreamer;
    o.side_by_side = hw.capture_side_by_side;
    o.calibration_file = cfg.inputs.calibration;
    return make_capture_stereo(o);
  }
  if (cfg.camera == "replay") {
    if (hw.replay.empty()) throw InvalidArgument("hardware.replay", "the replay camera needs a recording folder or a ROS bag (--replay PATH)");
    rosbag::StereoTopics t;  // a bag is read on the ros camera's topics
    t.left = hw.left_image;
    t.right = hw.right_image;
    t.left_info = hw.left_info;
    t.right_info = hw.right_info;
    if (!cfg.inputs.calibration.empty()) t.calibration_files = {cfg.inputs.calibration};
    t.left_option = "hardware.left_image";
    t.right_option = "hardware.right_image";
    t.info_option = "hardware.left_info/hardware.right_info";
    return make_replay_stereo(hw.replay, t);
  }
  throw InvalidArgument("camera", "'" + cfg.camera + "' is not a hardware camera back-end");
}

}  // namespace

HardwareSetup make_hardware_setup(SessionConfig& cfg) {
  for (const auto& [field, name] : {std::pair<const char*, std::string>{"robot", cfg.robot}, {"camera", cfg.camera}, {"ultrasound", cfg.ultrasound}})
    if (!hardware_backend_built(name)) throw InvalidArgument(field, "'" + name + "': this build has no such back-end (mcscan --version lists them)");
  HardwareSetup h;
  h.camera = make_camera(cfg);
  // The calibration from the camera when it has one (ROS camera_info), else the user's file.
  SessionInputFiles files = cfg.inputs;
  if (files.calibration.empty()) {
    const std::string tmp = cfg.out_dir + "/inputs/calibration.yaml";
    std::filesystem::create_directories(cfg.out_dir + "/inputs");
    io::write_stereo_calibration(tmp, h.camera->calibration());
    files.calibration = tmp;
  }
  h.inputs = read_session_inputs(files);
  CrtkOptions ro;
  ro.arm = cfg.hardware.arm;
  ro.watchdog_s = cfg.supervisor.robot_watchdog_s;
  ro.dry_run = cfg.hardware.dry_run;
  std::unique_ptr<Robot> arm = make_crtk_robot(ro);
  if (cfg.servo_rate_hz > 0) {
    h.interpolator = std::make_unique<ServoInterpolator>(*arm, cfg.servo_rate_hz, 1.0 / h.camera->fps());
  }
  h.robot = std::move(arm);
  IgtlOptions uo = parse_igtl_address(cfg.hardware.igtl);
  uo.device = cfg.hardware.igtl_device;
  h.ultrasound = make_igtl_ultrasound(uo);
  return h;
}

}  // namespace mcscan::live
