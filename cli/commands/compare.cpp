// mcscan compare: a reconstructed tumour mesh against the CT ground truth (paper Table 2).
#include "mcscan/reconstruction/compare.h"

#include <spdlog/spdlog.h>

#include <exception>
#include <fstream>
#include <memory>
#include <thread>

#include "../command.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/core/threads.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::cli {

void setup_compare(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string mesh, ct, ct_to_cam, units = "mm", mesh_units = "mm", json;
    double voxel_mm = 0.0, sample_mm = 0.0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("MESH", o->mesh, "Reconstructed tumour mesh (any assimp format), camera frame")->required()->check(CLI::ExistingFile);
  app.add_option("--ct", o->ct, "CT ground-truth mesh (any assimp format)")->required()->check(CLI::ExistingFile);
  app.add_option("--ct-to-cam", o->ct_to_cam, "File with the 4x4 row-major cam_from_ct (CtToCam) transform, mm")
      ->check(CLI::ExistingFile);
  app.add_option("--units", o->units, "Units of the CT mesh file: mm or m")->check(CLI::IsMember({"mm", "m"}));
  app.add_option("--mesh-units", o->mesh_units, "Units of MESH: mm or m")->check(CLI::IsMember({"mm", "m"}));
  app.add_option("--voxel", o->voxel_mm, "Dice voxel size, mm (0: automatic)")->check(CLI::NonNegativeNumber);
  app.add_option("--sample-spacing", o->sample_mm, "Surface sampling for distances, mm (0: automatic)")->check(CLI::NonNegativeNumber);
  app.add_option("--json", o->json, "Write the metrics as JSON to this file");
  app.callback([o, &run] {
    run = [o]() {
      guard_outputs({o->mesh, o->ct, o->ct_to_cam}, {{"--json", o->json}});
      reconstruction::CompareOptions opt;
      if (!o->ct_to_cam.empty()) opt.cam_from_ct = reconstruction::read_transform_file(o->ct_to_cam);
      opt.ct_scale_to_mm = o->units == "m" ? 1000.0 : 1.0;
      opt.mesh_scale_to_mm = o->mesh_units == "m" ? 1000.0 : 1.0;
      opt.voxel_mm = o->voxel_mm;
      opt.sample_spacing_mm = o->sample_mm;
      // Both files read side by side (the second on another thread when the budget allows).
      reconstruction::Mesh mesh, ct;
      std::exception_ptr ct_failed;
      std::thread ct_reader;
      auto read_ct = [&] {
        try {
          ct = reconstruction::read_mesh(o->ct);
        } catch (...) {
          ct_failed = std::current_exception();
        }
      };
      if (thread_budget(2) > 1) ct_reader = std::thread(read_ct);
      try {
        mesh = reconstruction::read_mesh(o->mesh);
      } catch (...) {
        if (ct_reader.joinable()) ct_reader.join();
        throw;
      }
      if (ct_reader.joinable()) ct_reader.join();
      else read_ct();
      if (ct_failed) std::rethrow_exception(ct_failed);
      for (const auto& [m, path] : {std::pair{&mesh, o->mesh}, std::pair{&ct, o->ct}})
        if (m->triangles.size() < 4)
          throw FileError(path, fmt::format("has {} triangle(s): not a closed surface (a tumour mesh needs >= 4)",
                                            m->triangles.size()));
      ProgressBar bar("1/1 comparing (distances, Dice)");
      const auto r = reconstruction::compare(mesh, ct, opt);
      bar.finish();
      for (const auto& w : r.warnings) spdlog::warn("{}", w);
      // "closed" only for a watertight mesh that does not fold through itself: volume metrics
      // exist exactly then, so the lines below never contradict this one.
      const bool closed = r.closed && !r.self_intersecting;
      const std::string why = !r.closed ? "not closed" : r.self_intersecting ? "self-intersecting" : "CT not closed";
      auto num = [&](const std::optional<double>& v, const char* fmt_unit) {
        return v ? fmt::format("{:.3f} {}", *v, fmt_unit) : "n/a (" + why + ")";
      };
      std::printf("closed:                   %s (CT %s)\n",
                  closed ? "yes" : r.closed ? "no (watertight but self-intersecting)" : "no", r.ct_closed ? "yes" : "no");
      std::printf("location error:           %.3f mm\n", r.location_error_mm);
      std::printf("diameter error:           %s\n", num(r.diameter_error_mm, "mm").c_str());
      std::printf("diameter (equiv. sphere): %s vs CT %s\n", num(r.diameter_mm, "mm").c_str(),
                  num(r.ct_diameter_mm, "mm").c_str());
      std::printf("principal extents:        %.2f %.2f %.2f mm vs CT %.2f %.2f %.2f mm\n", r.extents_mm[0],
                  r.extents_mm[1], r.extents_mm[2], r.ct_extents_mm[0], r.ct_extents_mm[1], r.ct_extents_mm[2]);
      std::printf("Hausdorff (symmetric):    %.3f mm\n", r.hausdorff_mm);
      std::printf("mean surface distance:    %.3f mm\n", r.mean_surface_distance_mm);
      std::printf("volume:                   %s vs CT %s\n", num(r.volume_mm3, "mm^3").c_str(),
                  num(r.ct_volume_mm3, "mm^3").c_str());
      std::printf("Dice:                     %s\n",
                  r.dice ? fmt::format("{:.4f}", *r.dice).c_str() : ("n/a (" + why + ")").c_str());
      if (!o->json.empty()) {
        io::write_text_atomic(o->json, reconstruction::to_json(r) + "\n");
      }
      return 0;
    };
  });
}

}  // namespace mcscan::cli
