// mcscan simulate <kind>: simulated data with exact ground truth. Each kind is a sub-subcommand
// in the table below (same pattern as the top-level table in cli/main.cpp).
#include <spdlog/spdlog.h>

#include <filesystem>
#include <memory>
#include <string>

#include "../command.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/sim/recording.h"

namespace mcscan::cli {

namespace {

void setup_simulate_recording(CLI::App& app, RunFn& run) {
  struct State {
    std::string scene = "phantom", axis = "z", out, format = "video", color = "bgr";
    int profile = 2;
    double seconds = 12.0, noise = 2.0, jitter = 0.0, amplitude_jitter = -1.0, deformation = 0.0;
    std::uint64_t seed = 1;
    int threads = 2;
    bool overwrite = false;
  };
  auto st = std::make_shared<State>();
  app.add_option("--scene", st->scene, "Scene: phantom, phantom2 (the second kidney phantom) or exvivo")
      ->check(CLI::IsMember({"phantom", "phantom1", "phantom2", "exvivo"}))
      ->capture_default_str();
  app.add_option("--profile", st->profile, "Motion profile of the paper: 1 (tau 75 frames, b 3 mm), 2 (125, 3), 3 (125, 5)")
      ->check(CLI::Range(1, 3))
      ->capture_default_str();
  app.add_option("--axis", st->axis, "Motion axis of the motorised device: x, y or z")
      ->check(CLI::IsMember({"x", "y", "z"}))
      ->capture_default_str();
  app.add_option("--seconds", st->seconds, "Duration (s); 25 frames per second")->capture_default_str();
  app.add_option("--seed", st->seed, "Seed: texture, poses, phase, jitter, noise")->capture_default_str();
  app.add_option("--out", st->out, "Output folder (created; must be empty or absent unless --overwrite)")->required();
  app.add_option("--format", st->format, "Streams: video (lossless AVI: HuffYUV colour, uncompressed grey) or png (PNG folders)")
      ->check(CLI::IsMember({"video", "png"}))
      ->capture_default_str();
  app.add_option("--color", st->color, "Pixel format: bgr (8-bit colour) or grey (8-bit)")
      ->check(CLI::IsMember({"bgr", "grey", "gray"}))
      ->capture_default_str();
  app.add_option("--noise", st->noise, "Image noise std (grey levels)")->capture_default_str();
  app.add_option("--jitter", st->jitter, "Cycle-to-cycle jitter of the period (relative std, e.g. 0.05)")
      ->capture_default_str();
  app.add_option("--amplitude-jitter", st->amplitude_jitter,
                 "Cycle-to-cycle jitter of the amplitude (relative std; default: same as --jitter)");
  app.add_option("--deformation", st->deformation, "Peak non-rigid swelling at inhale (mm)")->capture_default_str();
  app.add_option("--threads", st->threads, "Render threads (row bands of both eyes, 1-64; the same images for any count)")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  app.add_flag("--overwrite", st->overwrite, "Replace the recording files in a non-empty --out folder");

  app.callback([st, &run] {
    run = [st]() -> int {
      namespace fs = std::filesystem;
      sim::SimulatedRecordingOptions o;
      const sim::SceneName name = sim::parse_scene_name(st->scene);
      o.scene.kind = name.kind;
      o.scene.variant = name.variant;
      o.scene.profile = st->profile;
      o.scene.axis = sim::parse_axis(st->axis);
      o.scene.seed = st->seed;
      o.scene.image_noise_sigma = st->noise;
      o.scene.period_jitter = st->jitter;
      o.scene.amplitude_jitter = st->amplitude_jitter < 0 ? st->jitter : st->amplitude_jitter;
      o.scene.deformation_mm = st->deformation;
      o.seconds = st->seconds;
      o.format = io::parse_stream_format(st->format);
      o.render.color = st->color == "bgr" ? sim::ColorMode::Bgr : sim::ColorMode::Grey;
      o.render.threads = st->threads;
      o.out_dir = st->out;
      o.source = "mcscan simulate recording --scene " + o.scene.scene_name() + " --profile " +
                 std::to_string(st->profile) + " --axis " + st->axis + " --seconds " + std::to_string(st->seconds) +
                 " --seed " + std::to_string(st->seed) + " --format " + st->format + " --color " + st->color +
                 " --noise " + std::to_string(st->noise) + " --jitter " + std::to_string(o.scene.period_jitter) +
                 " --amplitude-jitter " + std::to_string(o.scene.amplitude_jitter) + " --deformation " +
                 std::to_string(st->deformation);
      o.validate();
      if (fs::exists(o.out_dir) && !fs::is_directory(o.out_dir))
        throw FileError(o.out_dir, "exists and is not a folder");
      if (fs::exists(o.out_dir) && !fs::is_empty(o.out_dir)) {
        if (!st->overwrite) throw FileError(o.out_dir, "folder is not empty (use --overwrite to replace a recording)");
        for (const char* f : {"recording.yaml", "calibration.yaml", "ground_truth.yaml", "ground_truth.csv",
                              "left.avi", "right.avi", "left", "right"})
          fs::remove_all(fs::path(o.out_dir) / f);
      }
      spdlog::info("simulating {} s of scene {} (profile {}, axis {}, seed {}) into {}", o.seconds,
                   o.scene.scene_name(), o.scene.profile, st->axis, o.scene.seed, o.out_dir);
      ProgressBar bar("rendering");
      const sim::SimulatedRecordingResult r = sim::simulate_recording(o, bar.fn());
      bar.finish();
      const double fps = r.render_s > 0 ? static_cast<double>(r.frames) / r.render_s : 0.0;
      spdlog::info("wrote {} stereo frames in {:.1f} s (rendering {:.1f} s: {:.1f} stereo frames/s with {} thread{})",
                   r.frames, r.total_s, r.render_s, fps, st->threads, st->threads > 1 ? "s" : "");
      spdlog::debug("rays: {} by Newton from the previous depth, {} fully marched ({} risky pixels)",
                    r.stats.newton_rays, r.stats.full_marches, r.stats.risky_pixels);
      std::printf("recording: %s\n", (fs::path(r.dir) / "recording.yaml").string().c_str());
      std::printf("ground truth: %s\n", (fs::path(r.dir) / "ground_truth.yaml").string().c_str());
      return 0;
    };
  });
}

struct SubCommand {
  const char* name;
  const char* summary;
  void (*setup)(CLI::App& app, RunFn& run);
};

const SubCommand kSimulateCommands[] = {
    {"recording", "Stereo endoscope recording of a breathing tissue scene with exact ground truth",
     setup_simulate_recording},
    {"ultrasound", "Tracked B-mode sequence of a probe on the breathing tissue (static or compensated)", setup_simulate_ultrasound},
};

}  // namespace

void setup_simulate(CLI::App& app, RunFn& run) {
  app.require_subcommand(1);
  for (const auto& c : kSimulateCommands) c.setup(*app.add_subcommand(c.name, c.summary), run);
}

}  // namespace mcscan::cli
