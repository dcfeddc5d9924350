// mcscan segment-volume: the tumour segmented in a reconstructed volume (reconstruct-volume) from a
// seed point, as a closed mesh in the volume's frame (the frame `mcscan mesh` writes).
#include <spdlog/spdlog.h>

#include <memory>

#include "../command.h"
#include "../error_path.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/volume_segmentation.h"

namespace mcscan::cli {

void setup_segment_volume(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string volume, out, json, polarity = "auto";
    std::vector<double> seed;
    std::vector<int> seed_voxel;
    reconstruction::VolumeSegmentOptions opt;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("VOLUME", o->volume, "Volume (.mha/.nrrd) written by reconstruct-volume (or PLUS)")->required()->check(CLI::ExistingFile);
  app.add_option("--seed", o->seed, "Seed point x,y,z inside the inclusion, mm in the volume's frame (e.g. the camera for a session sweep)")
      ->delimiter(',')
      ->expected(3);
  app.add_option("--seed-voxel", o->seed_voxel, "Seed as a voxel index i,j,k instead of --seed")->delimiter(',')->expected(3);
  app.add_option("--polarity", o->polarity, "auto, bright (hyperechoic) or dark (hypoechoic)")
      ->check(CLI::IsMember({"auto", "bright", "dark"}))
      ->capture_default_str();
  app.add_option("--median", o->opt.median_vox, "3D median radius against speckle, voxels (0: none)")->capture_default_str();
  app.add_option("--smooth", o->opt.smooth_sigma_mm, "Gaussian sigma after the median, mm (0: none)")->capture_default_str();
  app.add_option("--threshold-offset", o->opt.threshold_offset,
                 "Added to the Otsu threshold, grey levels, toward the background (negative: a larger region)")
      ->capture_default_str();
  app.add_option("--open", o->opt.open_mm, "Opening radius, mm: detaches thin bridges to speckle or tissue (0: none)")
      ->capture_default_str();
  app.add_option("--window", o->opt.window_mm, "First threshold window about the seed, mm (grows x1.5 until the region closes)")
      ->capture_default_str();
  app.add_option("--max-diameter", o->opt.max_diameter_mm, "Size bound: a region wider than this has leaked, mm")->capture_default_str();
  app.add_option("--min-volume", o->opt.min_volume_mm3, "Smaller regions are speckle, mm^3")->capture_default_str();
  app.add_option("--min-cnr", o->opt.min_cnr, "Contrast-to-noise of the region against its 1 mm shell below which it is no inclusion")
      ->capture_default_str();
  app.add_option("--out", o->out, "Mesh file: .stl, .obj, .ply (mm) or .gltf/.glb (metres)")->required();
  app.add_option("--json", o->json, "Write a JSON summary (found, reason, threshold, voxels, volume, diameter, centroid)");
  app.footer("Exit code 0: a closed mesh; 3: no inclusion at the seed or its region leaks (the reason is printed, no mesh "
             "is written; --json still is); 2: bad command line, or a seed outside the volume; 1: the job failed.");
  sets_fields(app, {{"--median", "median_vox"}, {"--smooth", "smooth_sigma_mm"}, {"--window", "window_mm"}, {"--open", "open_mm"},
                    {"--max-diameter", "max_diameter_mm"}, {"--min-volume", "min_volume_mm3"}});
  app.callback([o, &run] {
    run = [o]() {
      if (o->seed.empty() == o->seed_voxel.empty()) throw InvalidArgument("--seed", "give either --seed x,y,z (mm) or --seed-voxel i,j,k");
      for (double s : o->seed)
        if (!std::isfinite(s)) throw InvalidArgument("--seed", "must be three finite numbers");
      guard_outputs({o->volume}, {{"--out", o->out}, {"--json", o->json}});
      o->opt.polarity = o->polarity == "bright" ? reconstruction::VolumeSegmentOptions::Polarity::bright
                        : o->polarity == "dark" ? reconstruction::VolumeSegmentOptions::Polarity::dark
                                                : reconstruction::VolumeSegmentOptions::Polarity::automatic;
      o->opt.validate();
      ultrasound::Volume v;
      {
        ProgressBar bar("1/3 reading " + o->volume);
        v = ultrasound::read_volume(o->volume);
      }
      const Eigen::Vector3i seed = o->seed.empty() ? Eigen::Vector3i(o->seed_voxel[0], o->seed_voxel[1], o->seed_voxel[2])
                                                   : reconstruction::seed_voxel_of(v, Eigen::Vector3d(o->seed[0], o->seed[1], o->seed[2]));
      reconstruction::VolumeSegmentation r;
      {
        ProgressBar bar("2/3 segmenting (smooth, grow, check, mesh)");
        r = reconstruction::segment_volume(v, seed, o->opt, bar.fn());
      }
      if (!o->json.empty()) io::write_text_atomic(o->json, reconstruction::to_json(r) + "\n");
      if (!r.found) {
        std::fprintf(stderr, "segment-volume: no tumour mesh (nothing written to %s): %s\n", o->out.c_str(), r.message.c_str());
        return kExitPoorResult;
      }
      {
        ProgressBar bar("3/3 writing " + o->out);
        reconstruction::write_mesh(o->out, r.mesh);
      }
      const auto& p = r.properties;
      const bool closed = p.closed && !p.self_intersecting && p.volume_mm3 > 0;
      const std::string vol = closed ? fmt::format("volume {:.1f} mm^3, diameter {:.2f} mm", p.volume_mm3, p.equivalent_diameter_mm)
                                     : std::string("volume n/a, diameter n/a");
      std::printf("%s: %s region of %zu voxels (%zu in volume holes), threshold %.0f, CNR %.2f; %zu triangles, %s, %s, "
                  "extents %.1f x %.1f x %.1f mm, centroid (%.2f, %.2f, %.2f) mm\n",
                  o->out.c_str(), r.bright ? "bright" : "dark", r.voxels, r.unfilled_voxels, r.threshold, r.cnr, p.triangles,
                  closed ? "closed" : "NOT closed", vol.c_str(), p.extents_mm[0], p.extents_mm[1], p.extents_mm[2],
                  p.centroid.x(), p.centroid.y(), p.centroid.z());
      return closed ? kExitOk : kExitPoorResult;
    };
  });
}

}  // namespace mcscan::cli
