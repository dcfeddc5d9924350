// mcscan reconstruct-volume: a tracked sweep -> a 3D volume, as PLUS's VolumeReconstructor.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <memory>

#include "../command.h"
#include "../error_path.h"
#include "../output_guard.h"
#include "../session_model.h"
#include "mcscan/core/progress.h"
#include "mcscan/core/error.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/ultrasound/plus_config.h"
#include "mcscan/ultrasound/volume.h"

namespace mcscan::cli {
namespace {

/// Motion compensation as mesh --model: frame i is moved by -offset(FrameTime_i) (camera frame).
void undo_breathing(const ultrasound::Sequence& seq, const control::CompensationModel& motion, const std::string& model,
                    std::vector<std::optional<Eigen::Matrix4d>>& chain) {
  for (std::size_t i = 0; i < chain.size(); ++i) {
    if (!chain[i]) continue;
    const auto it = seq.frames[i].fields.find("FrameTime");
    double t = 0;
    try {
      if (it == seq.frames[i].fields.end()) throw std::invalid_argument("missing");
      t = std::stod(it->second);
    } catch (const std::exception&) {
      throw InvalidArgument("--model", fmt::format("{} needs the per-frame FrameTime field of a session sweep; frame {} has {}",
                                                   model, i, it == seq.frames[i].fields.end() ? std::string("none") : "'" + it->second + "'"));
    }
    chain[i]->block<3, 1>(0, 3) -= motion.offset_from_exhale_in_cam(t);
  }
}

}  // namespace

void setup_reconstruct_volume(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, config, probe, to = "Reference", compounding, out, model;
    double spacing = 0.0;
    std::vector<int> clip;
    bool no_fill = false;
    int stick = 0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "Tracked ultrasound sequence (.igs.mha/.mha/.mhd), 8-bit frames")->required();
  app.add_option("--config", o->config,
                 "PLUS device-set XML: ImageToProbe calibration and <VolumeReconstruction> settings (as PLUS's "
                 "VolumeReconstructor --config-file)");
  app.add_option("--probe", o->probe,
                 "mcscan probe YAML or PLUS XML: the image-to-marker calibration when the sequence has only the "
                 "marker pose (e.g. MarkerToCamera)");
  app.add_option("--to", o->to, "Output frame: the chain Image -> TO is found through the frames' transforms "
                                "(e.g. Reference, Tracker, Camera)");
  app.add_option("--spacing", o->spacing, "Voxel size, mm (default: the config's OutputSpacing, else 0.5)")->check(CLI::PositiveNumber);
  app.add_option("--compounding", o->compounding, "mean, max or latest (default: the config's, else mean)")
      ->check(CLI::IsMember({"mean", "max", "latest"}));
  app.add_option("--clip", o->clip, "Clip rectangle x y width height, pixels")->expected(4);
  app.add_flag("--no-fill-holes", o->no_fill, "Leave the voxels between frames empty");
  app.add_option("--stick-length", o->stick, "Hole filling: longest stick, voxels (default 9)")->check(CLI::PositiveNumber);
  app.add_option("--model", o->model,
                 "Learned breathing model (mcscan live's model.json): each frame is moved back to the exhale tissue "
                 "position, as mesh --model does (a session sweep: per-frame FrameTime, --to Reference = the camera)")
      ->check(CLI::ExistingFile);
  app.add_option("--out", o->out, "Volume file: .mha (as PLUS writes) or .nrrd (RAS, opens in place in Slicer)")->required();
  sets_fields(app, {{"--stick-length", "stick_length_vox"}});
  app.callback([o, &run] {
    run = [o]() {
      const std::string ext = std::filesystem::path(o->out).extension().string();
      if (ext != ".mha" && ext != ".nrrd") throw InvalidArgument("--out", "'" + o->out + "': expected a .mha or .nrrd file");
      guard_outputs({o->sequence, o->config, o->probe, o->model}, {{"--out", o->out}});
      ultrasound::VolumeOptions opt;
      std::vector<ultrasound::NamedTransform> fixed;
      if (!o->config.empty()) {
        const auto cfg = ultrasound::read_plus_config(o->config);
        if (!cfg.volume_reconstruction.empty()) opt = ultrasound::volume_options_from_plus(cfg.volume_reconstruction, o->config);
        for (const auto& t : cfg.transforms) fixed.push_back({t.from, t.to, t.matrix});
      }
      if (!o->probe.empty()) {
        const auto probe = reconstruction::read_probe_yaml(o->probe);
        fixed.push_back({"Image", "Transducer", probe.transducer_from_us_image.matrix()});
        fixed.push_back({"Transducer", "Marker", probe.marker_from_transducer.matrix()});
      }
      if (o->spacing > 0) opt.spacing_mm = o->spacing;
      if (o->compounding == "mean") opt.compounding = ultrasound::Compounding::mean;
      if (o->compounding == "max") opt.compounding = ultrasound::Compounding::max;
      if (o->compounding == "latest") opt.compounding = ultrasound::Compounding::latest;
      if (o->clip.size() == 4) opt.clip = cv::Rect(o->clip[0], o->clip[1], o->clip[2], o->clip[3]);
      if (o->no_fill) opt.fill_holes = false;
      if (o->stick > 0) opt.stick_length_vox = o->stick;
      opt.validate();

      ultrasound::Sequence seq;
      {
        ProgressBar bar("1/3 reading " + o->sequence);
        seq = ultrasound::read_sequence(o->sequence);
      }
      if (seq.frames.empty()) throw InvalidArgument("SEQUENCE", o->sequence + " has no frames");
      const auto chain = ultrasound::image_to_frame(seq, o->to, fixed);
      if (std::none_of(chain.begin(), chain.end(), [](const auto& m) { return m.has_value(); })) {
        std::string names;
        for (const auto& [n, t] : seq.frames[0].transforms) names += (names.empty() ? "" : ", ") + n;
        for (const auto& t : fixed) names += (names.empty() ? "" : ", ") + t.from + "To" + t.to + " (fixed)";
        throw InvalidArgument("--to", "no frame of " + o->sequence + " connects Image to '" + o->to +
                                          "'; transforms: " + (names.empty() ? std::string("none") : names) +
                                          " (give --config/--probe for the calibration, or another --to)");
      }
      auto chain_used = chain;
      if (!o->model.empty()) undo_breathing(seq, read_session_model(o->model), o->model, chain_used);
      ultrasound::VolumeReport r;
      {
        ProgressBar bar("2/3 reconstructing (" + std::to_string(seq.frames.size()) + " frames, then hole filling)");
        r = ultrasound::reconstruct_volume(seq, chain_used, opt, bar.fn());
      }
      for (const auto& w : r.warnings) spdlog::warn("{}", w);
      {
        ProgressBar bar("3/3 writing " + o->out);
        ultrasound::write_volume(o->out, r.volume);
      }
      const auto& v = r.volume;
      const std::size_t total = v.voxels.size();
      std::printf("%s: %d x %d x %d voxels of %.3g mm, origin (%.3f, %.3f, %.3f) mm in %s; %zu frames (%zu skipped); "
                  "%.1f%% pasted, %.1f%% hole-filled\n",
                  o->out.c_str(), v.nx, v.ny, v.nz, v.spacing_mm, v.origin_mm.x(), v.origin_mm.y(), v.origin_mm.z(),
                  o->to.c_str(), r.frames_used, r.frames_skipped, 100.0 * double(r.pasted_voxels) / double(total),
                  100.0 * double(r.hole_filled_voxels) / double(total));
      return 0;
    };
  });
}

}  // namespace mcscan::cli
