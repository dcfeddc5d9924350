// mcscan mesh: contours + tracked poses -> a closed tumour mesh in the camera frame (paper §2.3).
#include <spdlog/spdlog.h>

#include <fstream>
#include <memory>

#include "../command.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {

void setup_mesh(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, contours, probe, out, json, poses, method = "loft", transform = "MarkerToCamera",
                                                             match = "auto", reference;
    int points = 64;
    double alpha = 0.0, offset = 0.0, max_gap_s = 0.02;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "The ultrasound sequence the contours were drawn on")->required();
  app.add_option("--contours", o->contours, "Contours JSON (mcscan segment, or manual)")->required();
  app.add_option("--probe", o->probe,
                 "Probe YAML: marker_from_transducer and transducer_from_us_image (or spacing_mm); default: "
                 "identity and the sequence's pixel spacing");
  app.add_option("--poses", o->poses, "Sequence with the per-frame poses, if not SEQUENCE (e.g. a PLUS _tracker file)");
  app.add_option("--pose-transform", o->transform, "Per-frame cam_from_marker transform name (e.g. ProbeToTracker)");
  app.add_option("--match", o->match, "Pose matching: index, timestamp, auto (timestamp with --poses)")
      ->check(CLI::IsMember({"auto", "index", "timestamp"}));
  app.add_option("--max-time-gap", o->max_gap_s, "Timestamp matching tolerance, s");
  app.add_option("--reference", o->reference,
                 "Per-frame pose of a tracked reference (e.g. ReferenceToTracker, SurfaceToCamera): slices are "
                 "carried with it back to its pose at the first frame (motion compensation)");
  app.add_option("--method", o->method, "loft (the paper's) or wrap (CGAL alpha wrap)")
      ->check(CLI::IsMember({"loft", "wrap"}));
  app.add_option("--points", o->points, "Loft: points per contour");
  app.add_option("--alpha", o->alpha, "Wrap: alpha, mm (0: 1.5 x the largest slice gap)");
  app.add_option("--offset", o->offset, "Wrap: offset, mm (0: alpha / 30)");
  app.add_option("--out", o->out, "Mesh file: .stl, .obj, .ply, .gltf or .glb (mm)")->required();
  app.add_option("--json", o->json, "Write a JSON summary (volume, diameter, centroid, extents, warnings)");
  app.callback([o, &run] {
    run = [o]() {
      guard_outputs({o->sequence, o->poses, o->contours, o->probe}, {{"--out", o->out}, {"--json", o->json}});
      const auto images = ultrasound::read_sequence(o->sequence);
      const auto poses = o->poses.empty() ? images : ultrasound::read_sequence(o->poses);
      const auto contours = reconstruction::read_contours_json(o->contours);
      if (contours.width > 0 && (contours.width != images.width || contours.height != images.height))
        throw InvalidArgument("--contours", fmt::format("drawn on {}x{} images, but {} is {}x{}", contours.width,
                                                        contours.height, o->sequence, images.width, images.height));
      reconstruction::ProbeGeometry probe;
      if (!o->probe.empty()) {
        probe = reconstruction::read_probe_yaml(o->probe);
      } else {
        spdlog::warn("no --probe: marker_from_transducer = identity, image at the marker origin, spacing {} x {} mm",
                     images.spacing_mm.x(), images.spacing_mm.y());
        probe.transducer_from_us_image = geometry::TransducerFromUsImage(Eigen::Isometry3d::Identity(),
                                                                         images.spacing_mm.x(), images.spacing_mm.y());
      }
      reconstruction::PoseOptions popt;
      popt.pose_transform = o->transform;
      popt.max_time_gap_s = o->max_gap_s;
      popt.reference_transform = o->reference;
      const bool by_time = o->match == "timestamp" || (o->match == "auto" && !o->poses.empty());
      popt.match = by_time ? reconstruction::PoseOptions::Match::timestamp : reconstruction::PoseOptions::Match::index;
      const auto sweep = reconstruction::contours_to_camera(contours, images, poses, probe, popt);
      reconstruction::LoftOptions lopt;
      lopt.points_per_contour = o->points;
      reconstruction::WrapOptions wopt;
      wopt.alpha_mm = o->alpha;
      wopt.offset_mm = o->offset;
      const auto method = o->method == "wrap" ? reconstruction::MeshMethod::wrap : reconstruction::MeshMethod::loft;
      const auto r = reconstruction::reconstruct_mesh(sweep, method, lopt, wopt);
      for (const auto& w : r.warnings) spdlog::warn("{}", w);
      reconstruction::write_mesh(o->out, r.mesh);
      const auto& p = r.properties;
      std::printf(
          "%s: %zu slices, %zu triangles, %s, volume %.1f mm^3, diameter %.2f mm, extents %.1f x %.1f x %.1f mm, "
          "centroid (%.2f, %.2f, %.2f) mm\n",
          o->out.c_str(), sweep.slices.size(), p.triangles, p.closed ? "closed" : "NOT closed", p.volume_mm3,
          p.equivalent_diameter_mm, p.extents_mm[0], p.extents_mm[1], p.extents_mm[2], p.centroid.x(), p.centroid.y(),
          p.centroid.z());
      if (!o->json.empty()) {
        io::write_text_atomic(o->json, reconstruction::to_json(r, sweep) + "\n");
      }
      return p.closed ? 0 : 1;
    };
  });
}

}  // namespace mcscan::cli
