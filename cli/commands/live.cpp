// mcscan live: a motion-compensated scanning session on the chosen back-ends (default: simulator).
#include <spdlog/spdlog.h>

#include <csignal>
#include <cstdio>
#include <filesystem>

#include "../command.h"
#include "../error_path.h"
#include "../scene_flags.h"
#include "mcscan/core/error.h"
#include "mcscan/live/session.h"

namespace mcscan::cli {

void setup_live(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string robot = "sim", camera = "sim", ultrasound = "sim", scene = "phantom", axis = "z", config, out,
        segmentation = "expert";
    int profile = 2;
    std::uint64_t seed = 1;
    bool no_compensation = false, overwrite = false, dry_run = false;
    double noise = 2.0, jitter = 0.0, amplitude_jitter = 0.0, deformation = 0.0, learn_s = 12.0, learn_cycles = 2.0,
           learn_max_s = 60.0;
    std::string online_update_mode = "phase", tissue_feedback = "measured";
    int tissue_feedback_frames = 3;
    double tissue_feedback_gate_mm = 0.3;
    sim::SceneOptions realism;
    std::string sim_clock = "free", arm, igtl, igtl_device, replay, calibration, hand_eye, left, right;
    std::vector<std::string> camera_info;
    std::string keep;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("--robot", o->robot, "Robot back-end: sim or crtk (mcscan --version lists the ones built in)");
  app.add_option("--camera", o->camera, "Stereo camera back-end: sim, ros, capture or replay");
  app.add_option("--ultrasound", o->ultrasound, "Ultrasound back-end: sim or igtl");
  app.add_option("--scene", o->scene, "Simulated scene: phantom, phantom2, exvivo");
  app.add_option("--profile", o->profile, "Motion profile 1, 2 or 3")->check(CLI::Range(1, 3));
  app.add_option("--axis", o->axis, "Motion axis of the motorised device: x, y, z")->check(CLI::IsMember({"x", "y", "z"}));
  app.add_option("--seed", o->seed, "Seed of the simulated world");
  app.add_option("--noise", o->noise, "Simulated image noise std (grey levels)")->check(CLI::NonNegativeNumber);
  app.add_option("--jitter", o->jitter, "Simulated cycle-to-cycle jitter of the period (relative std)")->check(CLI::NonNegativeNumber);
  app.add_option("--amplitude-jitter", o->amplitude_jitter, "Simulated cycle-to-cycle jitter of the amplitude (relative std)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--deformation", o->deformation, "Simulated peak non-rigid swelling at inhale (mm)")->check(CLI::NonNegativeNumber);
  add_realism_options(app, o->realism);
  app.add_option("--learn-s", o->learn_s, "Learn the motion for at least this long (s)");
  app.add_option("--learn-cycles", o->learn_cycles, "... then until the data shows this many breathing cycles, twice as many when the breathing varies (period or amplitude > 2 %); 0: exactly --learn-s");
  app.add_option("--learn-max-s", o->learn_max_s, "... at most this long (s)");
  app.add_option("--online-update-mode", o->online_update_mode,
                 "phase (the paper's: phi only) or adaptive (phi, exhale offset, amplitude and period)")
      ->check(CLI::IsMember({"phase", "adaptive"}));
  app.add_option("--tissue-feedback", o->tissue_feedback,
                 "What carries the goal with the tissue: measured (default; the online-update "
                 "region's displacement along the learned direction on this frame, the model bridging the lookahead; "
                 "the model where it is not measured), model (the paper's Eq. (1)) or truth (simulator: the true "
                 "trajectory, the ideal bound)")
      ->check(CLI::IsMember({"model", "measured", "truth"}));
  app.add_option("--tissue-feedback-frames", o->tissue_feedback_frames, "measured: the model residual is a line through the last this many frames (1: a constant)")
      ->check(CLI::Range(1, 25));
  app.add_option("--tissue-feedback-gate", o->tissue_feedback_gate_mm,
                 "measured: a frame whose residual is farther than this (mm) from the line of the last frames is rejected")
      ->check(CLI::Range(0.01, 5.0));
  app.add_option("--config", o->config, "Session YAML (docs/live.md); command-line options override it")->check(CLI::ExistingFile);
  app.add_option("--out", o->out, "Session folder")->required();
  app.add_option("--segmentation", o->segmentation,
                 "expert (the tumour's true cross-sections, standing in for the paper's manual segmentation) or auto")
      ->check(CLI::IsMember({"expert", "auto"}));
  app.add_flag("--no-compensation", o->no_compensation, "Scan without motion compensation (Eq. (4) off)");
  app.add_option("--calibration", o->calibration, "Stereo calibration (OpenCV file); real back-ends (the simulator writes its own)")
      ->check(CLI::ExistingFile);
  app.add_option("--hand-eye", o->hand_eye, "Hand-eye calibration (mcscan calibrate hand-eye); real back-ends")->check(CLI::ExistingFile);
  app.add_option("--arm", o->arm, "crtk: ROS namespace of the arm (default /PSM1)");
  app.add_flag("--dry-run", o->dry_run, "crtk: learn, plan and track, but publish nothing on servo_cp");
  app.add_option("--igtl", o->igtl, "igtl: PlusServer host:port (default localhost:18944)");
  app.add_option("--igtl-device", o->igtl_device, "igtl: IMAGE device name (default Image_Reference)");
  app.add_option("--replay", o->replay, "replay camera: a recording folder or a ROS bag delivered at its frame rate")
      ->check(CLI::ExistingPath);
  app.add_option("--left", o->left, "ros camera / replay of a bag: left image topic (default /jhu_daVinci/left/image_raw)");
  app.add_option("--right", o->right, "ros camera / replay of a bag: right image topic (default /jhu_daVinci/right/image_raw)");
  app.add_option("--camera-info", o->camera_info, "ros camera / replay of a bag: camera_info topics LEFT,RIGHT")
      ->delimiter(',')->expected(2);
  app.add_option("--keep", o->keep,
                 "Also keep: learn-video (learn/, lossless, ~400 MB), stabilise (the stabilisation sweep, ~80 MB), "
                 "pictures (first_view.png, marker_lost.png); a comma list, all or none (default: none)");
  app.add_flag("--overwrite", o->overwrite, "Clear an existing, non-empty --out folder first (otherwise it is refused)");
  app.add_option("--sim-clock", o->sim_clock, "The simulator's clock: free (as fast as it can) or wall (real time)")
      ->check(CLI::IsMember({"free", "wall"}));
  sets_fields(app, {{"--noise", "image_noise_sigma"}, {"--jitter", "period_jitter"}, {"--deformation", "deformation_mm"}});
  run = [o, &app]() {
    std::error_code ec;  // the folder, or the first of its parents that exists, must be a folder
    for (std::filesystem::path p = o->out; !p.empty(); p = p.parent_path()) {
      if (std::filesystem::exists(p, ec)) {
        if (!std::filesystem::is_directory(p, ec))
          throw InvalidArgument("--out", "'" + p.string() + "' exists and is not a folder (give a session folder)");
        break;
      }
      if (p == p.parent_path()) break;
    }
    live::SessionConfig c;
    if (!o->config.empty()) c = live::read_session_config(o->config);
    auto given = [&](const char* name) { return app.count(name) > 0; };
    if (given("--robot") || o->config.empty()) c.robot = o->robot;
    if (given("--camera") || o->config.empty()) c.camera = o->camera;
    if (given("--ultrasound") || o->config.empty()) c.ultrasound = o->ultrasound;
    if (given("--scene") || o->config.empty()) {
      const sim::SceneName n = sim::parse_scene_name(o->scene);
      c.scene.kind = n.kind;
      c.scene.variant = n.variant;
    }
    if (given("--profile") || o->config.empty()) c.scene.profile = o->profile;
    if (given("--axis") || o->config.empty()) c.scene.axis = sim::parse_axis(o->axis);
    if (given("--seed") || o->config.empty()) c.scene.seed = o->seed;
    if (given("--noise")) c.scene.image_noise_sigma = o->noise;
    if (given("--jitter")) c.scene.period_jitter = o->jitter, c.scene.amplitude_jitter = o->jitter;
    if (given("--amplitude-jitter")) c.scene.amplitude_jitter = o->amplitude_jitter;
    if (given("--deformation")) c.scene.deformation_mm = o->deformation;
    copy_given_realism(app, o->realism, c.scene);
    if (given("--learn-s")) c.learn_s = o->learn_s;
    if (given("--learn-cycles")) c.learn_cycles = o->learn_cycles;
    if (given("--learn-max-s")) c.learn_max_s = o->learn_max_s;
    if (given("--online-update-mode")) c.online_update_mode = o->online_update_mode;
    if (given("--tissue-feedback")) c.tissue_feedback = o->tissue_feedback;
    if (given("--tissue-feedback-frames")) c.tissue_feedback_frames = o->tissue_feedback_frames;
    if (given("--tissue-feedback-gate")) c.tissue_feedback_gate_mm = o->tissue_feedback_gate_mm;
    if (o->no_compensation) c.compensation = false;
    if (given("--segmentation") || o->config.empty()) c.segmentation = o->segmentation;
    if (given("--sim-clock")) c.sim_clock = o->sim_clock;
    if (given("--calibration")) c.inputs.calibration = o->calibration;
    if (given("--hand-eye")) c.inputs.hand_eye = o->hand_eye;
    if (given("--arm")) c.hardware.arm = o->arm;
    if (o->dry_run) c.hardware.dry_run = true;
    if (given("--igtl")) c.hardware.igtl = o->igtl;
    if (given("--igtl-device")) c.hardware.igtl_device = o->igtl_device;
    if (given("--replay")) c.hardware.replay = o->replay;
    // A topic's camera_info is in its namespace (ROS convention) unless --camera-info says otherwise.
    auto info_of = [](const std::string& image) { return image.substr(0, image.rfind('/') + 1) + "camera_info"; };
    if (given("--left")) c.hardware.left_image = o->left, c.hardware.left_info = info_of(o->left);
    if (given("--right")) c.hardware.right_image = o->right, c.hardware.right_info = info_of(o->right);
    if (given("--camera-info")) {
      c.hardware.left_info = o->camera_info.at(0);
      c.hardware.right_info = o->camera_info.at(1);
    }
    if (given("--keep")) live::apply_keep(c, o->keep, "--keep");
    c.out_dir = o->out;
    c.overwrite = o->overwrite;
    live::SessionMetrics m;
    {
      const live::StopSignals signals;  // SIGINT, SIGTERM, SIGHUP: hold, metrics.json with the reason, exit 1
      m = live::run_session(c);
    }
    std::printf("%s\n", live::to_json(m).c_str());
    std::printf("session folder: %s\n", m.session_dir.c_str());
    return m.completed ? 0 : 1;
  };
}

}  // namespace mcscan::cli
