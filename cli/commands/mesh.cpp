// mcscan mesh: contours + tracked poses -> a closed tumour mesh in the camera frame (paper §2.3).
#include <spdlog/spdlog.h>

#include <fstream>
#include <memory>
#include <set>
#include <nlohmann/json.hpp>

#include "../bag_options.h"
#include "../command.h"
#include "../output_guard.h"
#include "../session_model.h"
#include "mcscan/core/error.h"
#include "mcscan/control/visual_servo.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {
namespace {

/// Slices that do not sweep across anything (the probe stood still, or one frame) cannot bound a
/// volume: refused rather than meshed into a sliver with a meaningless (even negative) volume.
void refuse_degenerate(const reconstruction::SweepSlices& sweep, const std::string& contours) {
  constexpr double kMinSpanMm = 1.0;
  if (sweep.slices.size() < 2)
    throw FileError(contours, fmt::format("{} slice(s) with a pose: a mesh needs at least 2 slices across the tumour",
                                          sweep.slices.size()));
  std::vector<Eigen::Vector3d> c;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& s : sweep.slices) {
    Eigen::Vector3d m = Eigen::Vector3d::Zero();
    for (const auto& p : s) m += p;
    c.push_back(m / double(std::max<std::size_t>(s.size(), 1)));
    mean += c.back();
  }
  mean /= double(c.size());
  double span = 0;
  for (const auto& a : c)
    for (const auto& b : {c.front(), c.back(), mean}) span = std::max(span, (a - b).norm());
  if (span < kMinSpanMm)
    throw FileError(contours, fmt::format("degenerate sweep: the {} slices' centres lie within {:.2f} mm of each other "
                                          "(the probe stood still?); a mesh needs a sweep across the tumour (>= {} mm)",
                                          sweep.slices.size(), span, kMinSpanMm));
}

/// A transform named on the command line (--pose-transform, --reference) must be one the pose
/// sequence has (PLUS names, without the "Transform" suffix); the error names the option, the
/// value, the file and the names its frames do have (a wrong name used to be blamed on the pose).
void require_transform(const std::string& option, const std::string& name, const ultrasound::Sequence& poses,
                       const std::string& file) {
  std::set<std::string> names;
  for (const auto& f : poses.frames)
    for (const auto& [n, t] : f.transforms) names.insert(n);
  if (names.count(name)) return;
  std::string list;
  for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
  std::string hint;
  const std::string suffix = "Transform";
  if (name.size() > suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0 &&
      names.count(name.substr(0, name.size() - suffix.size())))
    hint = " (give it without the 'Transform' suffix: " + name.substr(0, name.size() - suffix.size()) + ")";
  throw InvalidArgument(option, fmt::format("no frame of {} has the transform '{}'; its transforms: {}{}", file, name,
                                            list.empty() ? std::string("none") : list, hint));
}

}  // namespace

void setup_mesh(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, contours, probe, out, json, poses, method = "loft", transform = "MarkerToCamera",
                                                             match = "auto", reference, model, line = "all";
    int points = 64;
    double alpha = 0.0, offset = 0.0, max_gap_s = 0.02;
    BagUltrasoundOptions bag;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "The ultrasound sequence (or ROS bag, --image-topic --pose-topic) the contours were drawn on")->required()->check(CLI::ExistingFile);
  app.add_option("--contours", o->contours, "Contours JSON (mcscan segment, or manual)")->required()->check(CLI::ExistingFile);
  app.add_option("--probe", o->probe,
                 "Probe YAML: marker_from_transducer and transducer_from_us_image (or spacing_mm); default: "
                 "identity and the sequence's pixel spacing")
      ->transform(DataFile());
  app.add_option("--poses", o->poses, "Sequence with the per-frame poses, if not SEQUENCE (e.g. a PLUS _tracker file)")
      ->check(CLI::ExistingFile);
  app.add_option("--pose-transform", o->transform, "Per-frame cam_from_marker transform name (e.g. ProbeToTracker)");
  app.add_option("--match", o->match, "Pose matching: index, timestamp, auto (timestamp with --poses)")
      ->check(CLI::IsMember({"auto", "index", "timestamp"}));
  app.add_option("--max-time-gap", o->max_gap_s, "Timestamp matching tolerance, s")->check(CLI::PositiveNumber);
  app.add_option("--reference", o->reference,
                 "Per-frame pose of a tracked reference (e.g. ReferenceToTracker, SurfaceToCamera): slices are "
                 "carried with it back to its pose at the first frame (motion compensation)");
  app.add_option("--model", o->model,
                 "Learned breathing model (mcscan live's model.json): slices are moved back to the reference tissue "
                 "position with it, as the session does (needs the per-frame FrameTime field of a session sweep)");
  app.add_option("--line", o->line,
                 "Zig-zag line to mesh (per-frame ScanLine field of a session sweep): a number, 'auto' (the line with the "
                 "most segmented frames, as the session does) or 'all'");
  app.add_option("--method", o->method, "loft (the paper's) or wrap (CGAL alpha wrap)")
      ->check(CLI::IsMember({"loft", "wrap"}));
  app.add_option("--points", o->points, "Loft: points per contour (3-4096)")->check(CLI::Range(3, 4096));
  app.add_option("--alpha", o->alpha, "Wrap: alpha, mm (0: 1.5 x the largest slice gap)")->check(CLI::NonNegativeNumber);
  app.add_option("--offset", o->offset, "Wrap: offset, mm (0: alpha / 30)")->check(CLI::NonNegativeNumber);
  app.add_option("--out", o->out, "Mesh file: .stl, .obj, .ply, .gltf or .glb (mm)")->required();
  app.add_option("--json", o->json, "Write a JSON summary (volume, diameter, centroid, extents, warnings)");
  add_bag_ultrasound_options(app, o->bag);
  app.footer("Exit code 0: a closed mesh; 3: the mesh is not closed (written, with the reason); 2: bad command line; "
             "1: the job failed (e.g. a degenerate sweep).");
  app.callback([o, &run] {
    run = [o]() {
      ProgressBar rbar("1/2 reading " + o->sequence);
      guard_outputs({o->sequence, o->poses, o->contours, o->probe}, {{"--out", o->out}, {"--json", o->json}});
      rosbag::UltrasoundTopics topics = o->bag.resolved();
      topics.pose_name = o->transform;  // a bag's pose topic becomes the per-frame --pose-transform
      const auto images = rosbag::read_ultrasound_input(o->sequence, topics);
      const auto poses = o->poses.empty() ? images : rosbag::read_ultrasound_input(o->poses, topics);
      const auto contours = reconstruction::read_contours_json(o->contours);
      if (contours.width > 0 && (contours.width != images.width || contours.height != images.height))
        throw InvalidArgument("--contours", fmt::format("drawn on {}x{} images, but {} is {}x{}", contours.width,
                                                        contours.height, o->sequence, images.width, images.height));
      const std::string& pose_file = o->poses.empty() ? o->sequence : o->poses;
      require_transform("--pose-transform", o->transform, poses, pose_file);
      if (!o->reference.empty()) require_transform("--reference", o->reference, poses, pose_file);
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
      if (!o->model.empty()) {
        const control::CompensationModel motion = read_session_model(o->model);
        popt.motion_offset_in_cam = [motion](double t) { return motion.offset_from_exhale_in_cam(t); };  // as the session: to exhale
      }
      if (o->line == "auto") {
        popt.scan_line = reconstruction::PoseOptions::kMostSlicesLine;
      } else if (o->line != "all") {
        try {
          std::size_t used = 0;
          popt.scan_line = std::stoi(o->line, &used);
          if (used != o->line.size() || popt.scan_line < 0) throw std::invalid_argument("line");
        } catch (const std::exception&) {
          throw InvalidArgument("--line", "expected a line number >= 0, 'auto' or 'all', got '" + o->line + "'");
        }
      }
      const auto sweep = reconstruction::contours_to_camera(contours, images, poses, probe, popt);
      refuse_degenerate(sweep, o->contours);
      rbar.finish();
      ProgressBar mbar(std::string("2/2 meshing (") + o->method + ", " + std::to_string(sweep.slices.size()) + " slices)");
      reconstruction::LoftOptions lopt;
      lopt.points_per_contour = o->points;
      reconstruction::WrapOptions wopt;
      wopt.alpha_mm = o->alpha;
      wopt.offset_mm = o->offset;
      const auto method = o->method == "wrap" ? reconstruction::MeshMethod::wrap : reconstruction::MeshMethod::loft;
      // Slices in one plane (the probe stood still while the tumour moved in the image): the data
      // cannot make a mesh, a job failure (exit 1, as the footer says), not a bad command line.
      const auto r = [&] {
        try {
          return reconstruction::reconstruct_mesh(sweep, method, lopt, wopt);
        } catch (const InvalidArgument& e) {
          if (e.field() != "slices") throw;
          throw FileError(o->contours, e.what());
        }
      }();
      mbar.finish();
      for (const auto& w : r.warnings) spdlog::warn("{}", w);
      reconstruction::write_mesh(o->out, r.mesh);
      const auto& p = r.properties;
      // "closed" only when watertight, not self-intersecting and of positive volume (CGAL's
      // is_closed alone says nothing of folds; a negative volume is an inverted surface).
      const bool closed = p.closed && !p.self_intersecting && p.volume_mm3 > 0;
      if (p.closed && !closed)
        spdlog::warn("{}: watertight but {}: volume and diameter are not meaningful", o->out,
                     p.self_intersecting ? "self-intersecting" : "of non-positive volume");
      const std::string vol = closed ? fmt::format("volume {:.1f} mm^3, diameter {:.2f} mm", p.volume_mm3,
                                                   p.equivalent_diameter_mm)
                                     : std::string("volume n/a, diameter n/a");
      std::printf(
          "%s: %zu slices, %zu triangles, %s, %s, extents %.1f x %.1f x %.1f mm, centroid (%.2f, %.2f, %.2f) mm\n",
          o->out.c_str(), sweep.slices.size(), p.triangles,
          closed ? "closed" : p.self_intersecting ? "NOT closed (self-intersecting)" : "NOT closed", vol.c_str(),
          p.extents_mm[0], p.extents_mm[1], p.extents_mm[2], p.centroid.x(), p.centroid.y(), p.centroid.z());
      if (!o->json.empty()) {
        io::write_text_atomic(o->json, reconstruction::to_json(r, sweep) + "\n");
      }
      return closed ? 0 : 3;
    };
  });
}

}  // namespace mcscan::cli
