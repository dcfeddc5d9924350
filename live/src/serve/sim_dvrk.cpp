// mcscan serve sim-dvrk: the simulated world in wall-clock time behind the real devices' protocols.
#include <poll.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <thread>

#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"
#include "../backends/hw_api.h"
#include "served_world.h"

namespace mcscan::live {

namespace {
const char* const kFaultKinds[] = {"drop-measured-cp", "disable-arm", "close-igtl", "stall-camera", "clear"};

double parse_seconds(const std::string& s, const std::string& spec) {
  std::size_t used = 0;
  double v = 0;
  try {
    v = std::stod(s, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != s.size() || !std::isfinite(v) || v < 0)
    throw InvalidArgument("fault", "'" + spec + "': expected seconds >= 0, got '" + s + "'");
  return v;
}
}  // namespace

Fault parse_fault(const std::string& spec) {
  // kind[@at][+for]
  Fault f;
  std::string rest = spec;
  while (!rest.empty() && std::isspace(static_cast<unsigned char>(rest.back()))) rest.pop_back();
  const auto plus = rest.find('+');
  if (plus != std::string::npos) {
    f.for_s = parse_seconds(rest.substr(plus + 1), spec);
    rest = rest.substr(0, plus);
  }
  const auto at = rest.find('@');
  if (at != std::string::npos) {
    f.at_s = parse_seconds(rest.substr(at + 1), spec);
    rest = rest.substr(0, at);
  }
  f.kind = rest;
  bool known = false;
  for (const char* k : kFaultKinds) known = known || f.kind == k;
  if (!known)
    throw InvalidArgument("fault", "unknown fault '" + f.kind +
                                       "' (expected drop-measured-cp, disable-arm, close-igtl, stall-camera or clear; "
                                       "syntax kind[@at_s][+for_s])");
  return f;
}

void SimDvrkServeOptions::validate() const {
  if (arm.empty() || arm[0] != '/') throw InvalidArgument("arm", "ROS namespace starting with '/', got '" + arm + "'");
  if (camera_ns.empty() || camera_ns[0] != '/') throw InvalidArgument("camera_ns", "ROS namespace starting with '/'");
  if (igtl_port <= 0 || igtl_port > 65535) throw InvalidArgument("igtl_port", "1..65535, got " + std::to_string(igtl_port));
  if (!(measured_rate_hz >= 100 && measured_rate_hz <= 2000))
    throw InvalidArgument("measured_rate_hz", "100..2000 Hz (the dVRK publishes at 100 Hz or more), got " + std::to_string(measured_rate_hz));
  if (!(ultrasound_fps > 0 && ultrasound_fps <= 200)) throw InvalidArgument("ultrasound_fps", "0..200, got " + std::to_string(ultrasound_fps));
  if (!(duration_s >= 0)) throw InvalidArgument("duration_s", ">= 0");
  if (!serve_ros && !serve_igtl) throw InvalidArgument("serve", "nothing to serve (ROS and IGTL both off)");
}

namespace serve {

void ServedWorld::apply(const Fault& f) {
  const double until = f.for_s > 0 ? wall_clock_s() + f.for_s : std::numeric_limits<double>::infinity();
  if (f.kind == "drop-measured-cp") faults.drop_measured_until = until;
  else if (f.kind == "close-igtl") faults.close_igtl_until = until;
  else if (f.kind == "stall-camera") faults.stall_camera_until = until;
  else if (f.kind == "disable-arm") faults.disable_arm = true;
  else if (f.kind == "clear") {
    faults.drop_measured_until = 0;
    faults.close_igtl_until = 0;
    faults.stall_camera_until = 0;
  }
  say("fault " + f.kind + (f.for_s > 0 ? " for " + std::to_string(f.for_s) + " s" : ""));
}

namespace {

// Lines on stdin, polled so that the loop ends with the server.
void read_stdin_faults(ServedWorld& w, std::atomic<bool>& stop) {
  std::string line;
  char buf[256];
  while (!stop) {
    pollfd pf{0, POLLIN, 0};
    if (poll(&pf, 1, 100) <= 0) continue;
    const ssize_t n = read(0, buf, sizeof buf);
    if (n <= 0) return;  // stdin closed: no more commands
    for (ssize_t i = 0; i < n; ++i) {
      if (buf[i] != '\n') {
        line += buf[i];
        continue;
      }
      if (!line.empty()) {
        try {
          w.apply(parse_fault(line));
        } catch (const std::exception& e) {
          w.say(std::string("bad fault: ") + e.what());
        }
      }
      line.clear();
    }
  }
}

}  // namespace
}  // namespace serve

void serve_sim_dvrk(const SimDvrkServeOptions& o, std::atomic<bool>& stop) {
  o.validate();
  if (o.serve_ros && !hardware_backend_built("crtk"))
    throw HardwareError("serve sim-dvrk: ROS 1 is not in this build (scripts/deps.sh; or --no-ros)");
  if (o.serve_igtl && !hardware_backend_built("igtl"))
    throw HardwareError("serve sim-dvrk: OpenIGTLink is not in this build (scripts/deps.sh; or --no-igtl)");
  SimWorldOptions wo;
  wo.scene = o.scene;
  wo.probe = ultrasound::read_probe(o.probe_file.empty() ? data_path("probes/linear_intraop.yaml") : o.probe_file);
  wo.marker = tracking::read_marker_pattern(o.marker_file.empty() ? data_path("markers/probe_dots.yaml") : o.marker_file);
  wo.psm_file = o.psm_file.empty() ? data_path("dvrk/PSM.json") : o.psm_file;
  wo.tool_file = o.tool_file.empty() ? data_path("dvrk/LARGE_NEEDLE_DRIVER_400006.json") : o.tool_file;
  SimWorld world(wo);
  if (!o.inputs_dir.empty()) {
    // Every file a user of this world would have (session_inputs.yaml names them), as the
    // in-process simulator writes them (hand-eye with its default calibration error).
    SimInputOptions io;
    io.seed = o.scene.seed;
    io.marker_file = o.marker_file.empty() ? data_path("markers/probe_dots.yaml") : o.marker_file;
    write_sim_inputs(world, io, o.inputs_dir);
  }
  serve::ServedWorld w(world);

  std::vector<std::unique_ptr<serve::Part>> parts;
// The parts are in the hardware module (backends/hw_api.h), loaded here.
#ifdef MCSCAN_HAVE_ROS1
  if (o.serve_ros) {
    parts.push_back(hw_api().arm_part(w, o));
    parts.push_back(hw_api().camera_part(w, o));
    parts.push_back(hw_api().fault_topic_part(w));
  }
#endif
#ifdef MCSCAN_HAVE_IGTL
  if (o.serve_igtl) parts.push_back(hw_api().igtl_part(w, o));
#endif
  w.start_utc_s = wall_clock_s();
  std::atomic<bool> quit{false};
  std::vector<std::thread> threads;
  for (auto& p : parts) threads.emplace_back([&p, &quit] { p->run(quit); });
  std::thread input;
  if (o.faults_from_stdin) input = std::thread([&] { serve::read_stdin_faults(w, quit); });
  w.say("ready (" + o.arm + ", " + o.camera_ns + " at " + std::to_string(world.fps()) + " Hz, OpenIGTLink port " +
        std::to_string(o.igtl_port) + " device " + o.igtl_device + ")");

  std::vector<bool> fired(o.faults.size(), false);
  while (!stop) {
    const double t = wall_clock_s() - w.start_utc_s;
    if (o.duration_s > 0 && t >= o.duration_s) break;
    for (std::size_t i = 0; i < o.faults.size(); ++i)
      if (!fired[i] && t >= o.faults[i].at_s) {
        fired[i] = true;
        w.apply(o.faults[i]);
      }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  quit = true;
  for (auto& th : threads) th.join();
  if (input.joinable()) input.join();
  w.say("stopped");
}

}  // namespace mcscan::live
