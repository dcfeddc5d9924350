// mcscan simulate hand-eye: (image, measured_cp) pairs of the simulated PSM holding the probe in
// front of the endoscope, with the exact base_from_cam and ee_from_marker (docs/formats.md).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <filesystem>
#include <memory>

#include "../command.h"
#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/live/sim_hand_eye.h"
#include "mcscan/sim/scene.h"
#include "mcscan/tracking/marker.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::cli {

void setup_simulate_hand_eye(CLI::App& app, RunFn& run) {
  struct State {
    std::string out, scene = "phantom", probe, marker;
    int poses = 10;
    double noise_px = 0.0, pose_noise_mm = 0.0, pose_noise_deg = 0.0, tilt = 35.0, roll = 60.0;
    std::uint64_t seed = 1;
  };
  auto st = std::make_shared<State>();
  app.add_option("--out", st->out, "Output folder (created; must be empty or absent)")->required();
  app.add_option("--poses", st->poses, "Number of (image, measured_cp) pairs")->capture_default_str();
  app.add_option("--noise-px", st->noise_px, "Dot-centre noise drawn into the images (px, 1 sigma per axis)")
      ->capture_default_str();
  app.add_option("--pose-noise-mm", st->pose_noise_mm, "measured_cp translation noise (mm, 1 sigma per axis)")
      ->capture_default_str();
  app.add_option("--pose-noise-deg", st->pose_noise_deg, "measured_cp rotation noise (deg, 1 sigma per axis)")
      ->capture_default_str();
  app.add_option("--max-tilt-deg", st->tilt, "Largest tilt of the marker from its scanning orientation (deg)")
      ->capture_default_str();
  app.add_option("--max-roll-deg", st->roll, "Largest roll about the marker normal (deg)")->capture_default_str();
  app.add_option("--seed", st->seed, "Seed of the scene, the poses and the noise")->capture_default_str();
  app.add_option("--scene", st->scene, "Scene behind the probe: phantom, phantom2 or exvivo")
      ->check(CLI::IsMember({"phantom", "phantom1", "phantom2", "exvivo"}))
      ->capture_default_str();
  app.add_option("--probe", st->probe, "Probe YAML (marker_from_transducer); default probes/linear_intraop.yaml")
      ->check(CLI::ExistingFile);
  app.add_option("--marker", st->marker, "Marker pattern YAML; default markers/probe_dots.yaml")->check(CLI::ExistingFile);
  app.footer("Writes DIR/poses.csv, DIR/left/*.png, DIR/calibration.yaml and DIR/ground_truth.yaml (docs/formats.md).");
  app.callback([st, &run] {
    run = [st]() -> int {
      live::SimHandEyeOptions o;
      const sim::SceneName n = sim::parse_scene_name(st->scene);
      o.world.scene.kind = n.kind;
      o.world.scene.variant = n.variant;
      o.world.scene.seed = st->seed;
      o.world.probe = ultrasound::read_probe(st->probe.empty() ? data_path("probes/linear_intraop.yaml") : st->probe);
      o.world.marker = tracking::read_marker_pattern(st->marker.empty() ? data_path("markers/probe_dots.yaml") : st->marker);
      o.world.psm_file = data_path("dvrk/PSM.json");
      o.world.tool_file = data_path("dvrk/LARGE_NEEDLE_DRIVER_400006.json");
      o.poses = st->poses;
      o.noise_px = st->noise_px;
      o.pose_noise_mm = st->pose_noise_mm;
      o.pose_noise_deg = st->pose_noise_deg;
      o.max_tilt_deg = st->tilt;
      o.max_roll_deg = st->roll;
      o.seed = st->seed;
      o.out_dir = st->out;
      o.validate();  // bad options: exit 2 with the option's help (cli/error_path.h)
      namespace fs = std::filesystem;
      if (fs::exists(o.out_dir) && (!fs::is_directory(o.out_dir) || !fs::is_empty(o.out_dir)))
        throw InvalidArgument("--out", "'" + o.out_dir + "' must be an empty folder or absent");
      spdlog::info("simulating {} hand-eye pairs (noise {} px, pose noise {} mm {} deg, seed {}) into {}", o.poses,
                   o.noise_px, o.pose_noise_mm, o.pose_noise_deg, o.seed, o.out_dir);
      ProgressBar bar("1/1 rendering " + std::to_string(o.poses) + " hand-eye pairs");
      const live::SimHandEyeResult r = live::simulate_hand_eye_dataset(o, bar.fn());
      bar.finish();
      spdlog::info("{} poses from {} sampled ({:.1f} s rendering)", r.poses, r.attempts, r.render_s);
      std::printf("dataset: %s (%d pairs)\n", r.dir.c_str(), r.poses);
      std::printf("ground truth: %s\n", (std::filesystem::path(r.dir) / "ground_truth.yaml").string().c_str());
      return 0;
    };
  });
}

}  // namespace mcscan::cli
