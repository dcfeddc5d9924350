// mcscan simulate <kind>: simulated data with exact ground truth. Each kind is a sub-subcommand
// in the table below (same pattern as the top-level table in cli/main.cpp).
#include <spdlog/spdlog.h>

#include <filesystem>
#include <memory>
#include <string>

#include "../command.h"
#include "../error_path.h"
#include "../output_guard.h"
#include "../scene_flags.h"
#include "mcscan/core/threads.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/sim/recording.h"

namespace mcscan::cli {

namespace {

std::string realism_args(const sim::SceneOptions& s) {
  std::string a;
  if (!s.motion_trace.empty())
    a += " --motion-trace " + s.motion_trace + " --trace-start " + std::to_string(s.motion_trace_start_s) +
         " --trace-amplitude " + std::to_string(s.motion_trace_amplitude_mm);
  if (s.specular >= 0) a += " --specular " + std::to_string(s.specular);
  if (s.motion_blur > 0) a += " --blur " + std::to_string(s.motion_blur) + " --blur-samples " + std::to_string(s.motion_blur_samples);
  if (s.jpeg_quality > 0) a += " --jpeg-quality " + std::to_string(s.jpeg_quality);
  if (s.illumination_drift > 0)
    a += " --illumination-drift " + std::to_string(s.illumination_drift) + " --illumination-period " +
         std::to_string(s.illumination_period_s);
  return a;
}

void setup_simulate_recording(CLI::App& app, RunFn& run) {
  struct State {
    std::string scene = "phantom", axis = "z", out, format = "video", color = "bgr";
    int profile = 2;
    double seconds = 12.0, noise = 2.0, jitter = 0.0, amplitude_jitter = -1.0, deformation = 0.0;
    std::uint64_t seed = 1;
    int threads = 0;  // 0: thread_budget(2)
    bool overwrite = false;
    sim::SceneOptions realism;  // the trace and the nuisances, straight into the scene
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
  app.add_option("--seconds", st->seconds, "Duration (s); 25 frames per second")->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--seed", st->seed, "Seed: texture, poses, phase, jitter, noise")->capture_default_str();
  app.add_option("--out", st->out, "Output folder (created; must be empty or absent unless --overwrite)")->required();
  app.add_option("--format", st->format,
                 "Streams: video (lossless AVI: HuffYUV colour, uncompressed grey; for ground-truth comparisons), png (PNG "
                 "folders) or mjpeg (lossy Motion-JPEG AVI, ~1/10 the size, to keep or share a recording)")
      ->check(CLI::IsMember({"video", "png", "mjpeg"}))
      ->capture_default_str();
  app.add_option("--color", st->color, "Pixel format: bgr (8-bit colour) or grey (8-bit)")
      ->check(CLI::IsMember({"bgr", "grey", "gray"}))
      ->capture_default_str();
  app.add_option("--noise", st->noise, "Image noise std (grey levels)")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--jitter", st->jitter, "Cycle-to-cycle jitter of the period (relative std, e.g. 0.05)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_option("--amplitude-jitter", st->amplitude_jitter,
                 "Cycle-to-cycle jitter of the amplitude (relative std; default: same as --jitter)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--deformation", st->deformation, "Peak non-rigid swelling at inhale (mm)")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--threads", st->threads, "Render threads (row bands of both eyes, 1-64; the same images for any count; "
                                          "default: 2, at most the thread budget: MCSCAN_THREADS or the usable cores)")
      ->check(CLI::Range(1, 64));
  add_realism_options(app, st->realism);
  app.add_flag("--overwrite", st->overwrite, "Clear a non-empty --out recording folder first (only an mcscan recording)");

  sets_fields(app, {{"--noise", "image_noise_sigma"}, {"--jitter", "period_jitter"}, {"--deformation", "deformation_mm"}});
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
      copy_realism(st->realism, o.scene);
      o.seconds = st->seconds;
      o.format = io::parse_stream_format(st->format);
      o.render.color = st->color == "bgr" ? sim::ColorMode::Bgr : sim::ColorMode::Grey;
      if (st->threads == 0) st->threads = thread_budget(2);
      o.render.threads = st->threads;
      o.out_dir = st->out;
      o.source = "mcscan simulate recording --scene " + o.scene.scene_name() + " --profile " +
                 std::to_string(st->profile) + " --axis " + st->axis + " --seconds " + std::to_string(st->seconds) +
                 " --seed " + std::to_string(st->seed) + " --format " + st->format + " --color " + st->color +
                 " --noise " + std::to_string(st->noise) + " --jitter " + std::to_string(o.scene.period_jitter) +
                 " --amplitude-jitter " + std::to_string(o.scene.amplitude_jitter) + " --deformation " +
                 std::to_string(st->deformation) + realism_args(o.scene);
      o.validate();
      prepare_output_folder("--out", o.out_dir, st->overwrite, {"recording.yaml", "ground_truth.yaml"});
      spdlog::info("simulating {} s of scene {} (profile {}, axis {}, seed {}) into {}", o.seconds,
                   o.scene.scene_name(), o.scene.profile, st->axis, o.scene.seed, o.out_dir);
      ProgressBar bar("1/1 rendering and writing stereo frames");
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
    {"hand-eye", "(image, measured_cp) pairs of the PSM moving the probe's marker in view, with the true hand-eye",
     setup_simulate_hand_eye},
};

}  // namespace

void setup_simulate(CLI::App& app, RunFn& run) {
  app.require_subcommand(1);
  for (const auto& c : kSimulateCommands) c.setup(*app.add_subcommand(c.name, c.summary), run);
}

}  // namespace mcscan::cli
