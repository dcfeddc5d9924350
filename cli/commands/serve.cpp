// mcscan serve sim-dvrk: the simulated world served as a dVRK (CRTK over ROS 1), a ROS stereo
// endoscope and a PlusServer (OpenIGTLink), in wall-clock time, with fault injection.
#include <csignal>

#include "../command.h"
#include "../error_path.h"
#include "mcscan/live/serve.h"

namespace mcscan::cli {
namespace {
std::atomic<bool> g_serve_stop{false};
extern "C" void on_serve_signal(int) { g_serve_stop = true; }
}  // namespace

void setup_serve(CLI::App& app, RunFn& run) {
  struct Opts {
    live::SimDvrkServeOptions s;
    std::string scene = "phantom", axis = "z";
    int profile = 2;
    std::uint64_t seed = 1;
    std::vector<std::string> faults;
    bool no_ros = false, no_igtl = false, no_stdin = false;
  };
  auto o = std::make_shared<Opts>();
  app.require_subcommand(1);
  CLI::App* sim = app.add_subcommand("sim-dvrk", "The simulated PSM, endoscope and ultrasound served as a dVRK, ROS camera and PlusServer");
  sim->add_option("--arm", o->s.arm, "CRTK namespace of the served arm")->capture_default_str();
  sim->add_option("--camera-ns", o->s.camera_ns, "Namespace of the stereo topics (<ns>/left/image_raw ...)")->capture_default_str();
  sim->add_option("--igtl-port", o->s.igtl_port, "OpenIGTLink server port (PlusServer's default 18944)")->capture_default_str();
  sim->add_option("--igtl-device", o->s.igtl_device, "IMAGE device name")->capture_default_str();
  sets_field(sim->add_option("--rate", o->s.measured_rate_hz, "measured_cp rate (Hz, 100-2000)")->capture_default_str(), "measured_rate_hz");
  sim->add_option("--ultrasound-fps", o->s.ultrasound_fps, "B-mode frame rate (Hz)")->capture_default_str();
  sim->add_option("--scene", o->scene, "Simulated scene: phantom, phantom2, exvivo")->capture_default_str();
  sim->add_option("--profile", o->profile, "Motion profile 1, 2 or 3")->check(CLI::Range(1, 3))->capture_default_str();
  sim->add_option("--axis", o->axis, "Motion axis: x, y, z")->check(CLI::IsMember({"x", "y", "z"}))->capture_default_str();
  sim->add_option("--seed", o->seed, "Seed of the simulated world")->capture_default_str();
  sets_field(sim->add_option("--duration", o->s.duration_s, "Stop after this many seconds (0: until Ctrl-C)")->capture_default_str(),
             "duration_s");
  sim->add_flag("--start-disabled", o->s.start_disabled, "Start the arm DISABLED and not homed (state_command enable, home)");
  sim->add_option("--fault", o->faults,
                  "Scheduled fault kind[@at_s][+for_s]: drop-measured-cp, disable-arm, close-igtl, stall-camera (repeatable; "
                  "also as lines on stdin or on the ROS topic /sim_dvrk/fault)");
  sim->add_option("--inputs", o->s.inputs_dir,
                  "Write the session inputs of the served world here (calibration, hand-eye, probe, marker, target, CT: session_inputs.yaml)");
  sim->add_flag("--no-ros", o->no_ros, "Serve only the ultrasound (OpenIGTLink)");
  sim->add_flag("--no-igtl", o->no_igtl, "Serve only the ROS topics");
  sim->add_flag("--no-stdin", o->no_stdin, "Do not read fault commands from stdin");
  sim->callback([o, &run]() {
    run = [o]() {
      const sim::SceneName n = sim::parse_scene_name(o->scene);
      o->s.scene.kind = n.kind;
      o->s.scene.variant = n.variant;
      o->s.scene.profile = o->profile;
      o->s.scene.axis = sim::parse_axis(o->axis);
      o->s.scene.seed = o->seed;
      o->s.serve_ros = !o->no_ros;
      o->s.serve_igtl = !o->no_igtl;
      o->s.faults_from_stdin = !o->no_stdin;
      for (const auto& f : o->faults) o->s.faults.push_back(live::parse_fault(f));
      std::signal(SIGINT, on_serve_signal);
      std::signal(SIGTERM, on_serve_signal);
      live::serve_sim_dvrk(o->s, g_serve_stop);
      return 0;
    };
  });
}

}  // namespace mcscan::cli
