// mcscan simulate ultrasound: a tracked B-mode sequence of a probe on the breathing tissue, with
// the probe static (the tissue slides under it) or moving exactly with the tissue (compensated).
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <memory>
#include <string>

#include "../command.h"
#include "../error_path.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/sim/ultrasound_sim.h"
#include "mcscan/ultrasound/deflate.h"
#include "mcscan/ultrasound/probe.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {

void setup_simulate_ultrasound(CLI::App& app, RunFn& run) {
  struct State {
    std::string scene = "phantom", axis = "z", mode = "compensated", out, probe;
    int profile = 2;
    double seconds = 12.0, press = 1.5, noise = 0.03;
    std::uint64_t seed = 1;
    bool raw = false, overwrite = false;
  };
  auto st = std::make_shared<State>();
  app.add_option("--scene", st->scene, "Scene: phantom, phantom2 or exvivo (the same scenes as simulate recording)")
      ->check(CLI::IsMember({"phantom", "phantom1", "phantom2", "exvivo"}))
      ->capture_default_str();
  app.add_option("--profile", st->profile, "Motion profile of the paper: 1 (tau 75 frames, b 3 mm), 2 (125, 3), 3 (125, 5)")
      ->check(CLI::Range(1, 3))
      ->capture_default_str();
  app.add_option("--axis", st->axis, "Motion axis of the motorised device: x, y or z")
      ->check(CLI::IsMember({"x", "y", "z"}))
      ->capture_default_str();
  app.add_option("--seconds", st->seconds, "Duration (s); 25 frames per second")->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--mode", st->mode,
                 "static: the probe stays at its exhale pose, the tissue moves under it; compensated: the probe "
                 "moves exactly with the tissue")
      ->check(CLI::IsMember({"static", "compensated"}))
      ->capture_default_str();
  app.add_option("--out", st->out, "Output sequence: .igs.mha / .mha (LOCAL data) or .mhd (+ .raw, written incrementally)")
      ->required();
  app.add_option("--seed", st->seed, "Seed of the scene (anatomy, speckle, phase)")->capture_default_str();
  app.add_option("--probe", st->probe, "Probe YAML (default: the built-in linear intraoperative probe, "
                                       "datasets/probes/linear_intraop.yaml)")
      ->transform(DataFile());
  app.add_option("--press", st->press, "Transducer face this far into the tissue at exhale (mm)")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--noise", st->noise, "Electronic noise relative to the parenchyma echo")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_flag("--uncompressed", st->raw, "Write the pixel data uncompressed (.mha)");
  app.add_flag("--overwrite", st->overwrite, "Replace an existing .mhd/.raw --out (written in place as it grows)");

  sets_fields(app, {{"--press", "press_mm"}, {"--noise", "noise_level"}});
  app.callback([st, &run] {
    run = [st]() -> int {
      sim::UltrasoundRecordingOptions o;
      const sim::SceneName name = sim::parse_scene_name(st->scene);
      o.scene.kind = name.kind;
      o.scene.variant = name.variant;
      o.scene.profile = st->profile;
      o.scene.axis = sim::parse_axis(st->axis);
      o.scene.seed = st->seed;
      o.us.seed = st->seed;
      o.us.noise_level = st->noise;
      if (!st->probe.empty()) o.us.probe = ultrasound::read_probe(st->probe);
      o.mode = sim::parse_probe_mode(st->mode);
      o.seconds = st->seconds;
      o.press_mm = st->press;
      o.validate();
      const bool mhd = st->out.size() > 4 && st->out.compare(st->out.size() - 4, 4, ".mhd") == 0;
      const bool mha = st->out.size() > 4 && st->out.compare(st->out.size() - 4, 4, ".mha") == 0;
      if (!mhd && !mha) throw InvalidArgument("--out", "'" + st->out + "': expected .igs.mha, .mha or .mhd");
      guard_outputs({st->probe}, {{"--out", st->out}});
      if (mhd) {  // written in place as it grows: an existing sequence is only replaced with --overwrite
        std::string stem = st->out.substr(0, st->out.size() - 4);
        if (stem.size() > 4 && stem.compare(stem.size() - 4, 4, ".igs") == 0) stem.resize(stem.size() - 4);
        refuse_existing_file("--out", st->out, st->overwrite, {stem + ".raw"});
      }
      spdlog::info("simulating {} s of ultrasound on {} (profile {}, axis {}, {} probe, seed {}) into {}", o.seconds,
                   o.scene.scene_name(), o.scene.profile, st->axis, st->mode, o.scene.seed, st->out);
      ProgressBar bar(mhd ? "1/1 rendering + writing" : "1/2 rendering");
      const auto t0 = std::chrono::steady_clock::now();
      ultrasound::Sequence seq;
      std::unique_ptr<ultrasound::SequenceWriter> writer;
      // .mha compressed: each frame's pixels are deflated on the other core(s) while the next renders.
      std::unique_ptr<ultrasound::DeflateStream> zlib;
      if (!mhd && !st->raw) zlib = std::make_unique<ultrasound::DeflateStream>();
      std::size_t frames = 0;
      auto sink = [&](ultrasound::SequenceFrame&& f) {
        ++frames;
        if (writer) return writer->append(f);
        if (zlib) {
          if (f.image.type() != CV_8UC1) throw InvariantError("simulated B-mode frame is not 8-bit grey");
          const cv::Mat m = f.image.isContinuous() ? f.image : f.image.clone();
          zlib->append(m.data, m.total() * m.elemSize());
          f.image.release();  // only the frame's fields stay in memory
        }
        seq.frames.push_back(std::move(f));
      };
      // .mhd: frames go to disk as they are rendered (the header is rewritten every second).
      if (mhd) writer = std::make_unique<ultrasound::SequenceWriter>(st->out, sim::ultrasound_layout(o), CV_8UC1, 25);
      const ultrasound::Sequence layout = sim::simulate_ultrasound(o, sink, bar.fn());
      bar.finish();
      const double render_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (writer) {
        writer->close();
      } else {
        const auto frames_v = std::move(seq.frames);
        seq = layout;
        seq.frames = std::move(frames_v);
        ProgressBar wbar("2/2 writing " + st->out);
        if (zlib) ultrasound::write_compressed_sequence(st->out, seq, CV_8UC1, zlib->finish());
        else ultrasound::write_sequence(st->out, seq, {false});
        wbar.finish();
      }
      // The whole command's time (issue 14: it said 3.5 s, the rendering alone, for a 9.1 s command).
      const double total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const std::string split = mhd ? std::string("rendered and written together")
                                    : fmt::format("rendering {:.1f} s, writing {:.1f} s", render_s, total_s - render_s);
      spdlog::info("wrote {} frames ({}x{}) in {:.1f} s ({}; {:.0f} frames/s)", frames, o.us.probe.width_px, o.us.probe.height_px,
                   total_s, split, frames / std::max(total_s, 1e-9));
      std::printf("sequence: %s\n", st->out.c_str());
      return 0;
    };
  });
}

}  // namespace mcscan::cli
