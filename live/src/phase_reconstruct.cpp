// Phase 5, reconstruct (§2.3): segment the scan sweep, lift the contours to the camera frame with
// the tracked poses, move them back to the reference tissue position with the learned motion,
// mesh (the paper's loft and the CGAL alpha wrap side by side) and compare with the CT mesh.
// It reads the sweep from the file it wrote, so `mcscan segment/mesh --model/compare` on the
// session folder reproduce it.
#include <spdlog/spdlog.h>

#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/live/ground_truth.h"
#include "mcscan/live/phases.h"
#include "mcscan/reconstruction/slices.h"

namespace mcscan::live {

std::optional<Eigen::Vector3d> tumour_seed_cam(const SessionInputs& in) {
  if (in.tumour_seed_cam) return in.tumour_seed_cam;
  if (in.ct_in_cam) return reconstruction::analyse(*in.ct_in_cam).centroid;
  return std::nullopt;
}

namespace {

reconstruction::Contours expert_contours(SessionContext& ctx, const ScanRecord& scan) {
  reconstruction::Contours c;
  c.method = "expert (simulated manual segmentation)";
  const SessionInputs& in = ctx.inputs;
  for (std::size_t i = 0; i < scan.scan.size(); ++i) {
    reconstruction::FrameContour fc;
    fc.frame = i;
    if (scan.scan[i].cam_from_transducer_true)
      fc.points_px = ctx.backends.truth->expert_contour_px(*scan.scan[i].cam_from_transducer_true, scan.scan[i].t_s - ctx.t0_s,
                                                           in.probe.transducer_from_us_image(), in.probe.width_px, in.probe.height_px);
    fc.found = fc.points_px.size() >= 3;
    if (!fc.found) fc.message = "the tumour is not in this frame";
    c.frames.push_back(std::move(fc));
  }
  return c;
}

}  // namespace

reconstruction::Contours segment_scan(SessionContext& ctx, const ScanRecord& scan, const control::CompensationModel& motion) {
  const SessionInputs& in = ctx.inputs;
  ProgressBar bar("5/5 segment (" + ctx.config.segmentation + ")");
  reconstruction::Contours contours;
  if (ctx.config.segmentation == "expert") {
    if (!ctx.backends.truth) throw InvalidArgument("segmentation", "'expert' needs a ground-truth observer (the simulator)");
    contours = expert_contours(ctx, scan);
  } else {
    // Seed: the tumour centre (pre-operative imaging) carried by the learned motion, in the frame
    // whose tracked image plane passes nearest to it; segment_sweep follows it to both ends.
    const std::optional<Eigen::Vector3d> seed_cam = tumour_seed_cam(in);
    if (!seed_cam) throw InvalidArgument("tumour_seed_cam", "automatic segmentation needs a tumour seed or a CT mesh");
    std::size_t seed_frame = 0;
    double nearest = 1e18;
    Eigen::Vector3d c_in_d = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < scan.scan.size(); ++i) {
      if (!scan.scan[i].pose_ok) continue;
      const double t = ctx.t_frames(scan.scan[i].t_s);
      const Eigen::Vector3d c_t = *seed_cam + motion.offset_from_exhale_in_cam(t);
      const Eigen::Vector3d c = (scan.scan[i].cam_from_marker * in.probe.marker_from_transducer).inverse() * c_t;
      if (std::abs(c.y()) < nearest) nearest = std::abs(c.y()), seed_frame = i, c_in_d = c;
    }
    const geometry::UsPixel seed = in.probe.transducer_from_us_image().pixel_of(c_in_d);
    reconstruction::AutoSegmentOptions ao;
    using P = reconstruction::AutoSegmentOptions::Polarity;
    ao.polarity = in.tumour_echo == "bright" ? P::bright : in.tumour_echo == "dark" ? P::dark : P::automatic;
    const Eigen::Vector2d seed_px(std::clamp(seed.u, 0.0, in.probe.width_px - 1.0), std::clamp(seed.v, 0.0, in.probe.height_px - 1.0));
    const ultrasound::Sequence sweep = ultrasound::read_sequence((ctx.out / "scan.igs.mhd").string());
    std::vector<cv::Mat> images;
    for (const auto& f : sweep.frames) images.push_back(f.image);
    contours.method = "auto";
    contours.frames = reconstruction::segment_sweep(images, seed_frame, seed_px, ao, bar.fn());
  }
  contours.width = in.probe.width_px;
  contours.height = in.probe.height_px;
  contours.sequence = "scan.igs.mhd";
  reconstruction::write_contours_json((ctx.out / "contours.json").string(), contours);
  ctx.metrics.segmented_frames = contours.found_count();
  return contours;
}

ReconstructResult reconstruct_tumour(SessionContext& ctx, const ScanRecord&, const reconstruction::Contours& contours,
                                     const control::CompensationModel& motion) {
  ReconstructResult r;
  const SessionInputs& in = ctx.inputs;
  ProgressBar bar("5/5 mesh (loft, alpha wrap) and compare with the CT");
  ultrasound::ReadOptions poses_only;  // the poses and timestamps: the pixels were segmented above
  poses_only.header_only = true;
  const ultrasound::Sequence sweep = ultrasound::read_sequence((ctx.out / "scan.igs.mhd").string(), poses_only);
  reconstruction::ProbeGeometry probe;
  probe.marker_from_transducer = in.probe.marker_from_transducer;
  probe.transducer_from_us_image = in.probe.transducer_from_us_image();
  reconstruction::PoseOptions po;
  po.pose_transform = "MarkerToCamera";
  po.scan_line = reconstruction::PoseOptions::kMostSlicesLine;  // the line crossing the most tumour
  // Back to exhale, where the CT is registered (not to the tissue at the session's first frame).
  po.motion_offset_in_cam = [&motion](double t) { return motion.offset_from_exhale_in_cam(t); };
  reconstruction::SweepSlices slices;
  try {
    slices = reconstruction::contours_to_camera(contours, sweep, sweep, probe, po);
  } catch (const InvalidArgument& e) {
    r.stop = PhaseStop{std::string("segmentation found no posed tumour slice: ") + e.what()};
    return r;
  }
  r.line = slices.line;
  ctx.metrics.mesh_line = slices.line;
  if (slices.slices.size() < 3) {
    r.stop = PhaseStop{"segmentation found the tumour in only " + std::to_string(slices.slices.size()) + " frames"};
    return r;
  }
  std::optional<reconstruction::Mesh> loft_mesh, wrap_mesh;
  bool loft_valid = false;
  for (const auto method : {reconstruction::MeshMethod::loft, reconstruction::MeshMethod::wrap}) {
    const bool loft = method == reconstruction::MeshMethod::loft;
    bar.update(loft ? 0 : 1, 2, loft ? "loft" : "alpha wrap");
    try {
      reconstruction::MeshReport m = reconstruction::reconstruct_mesh(slices, method);
      reconstruction::write_mesh((ctx.out / (loft ? "tumour_loft.stl" : "tumour_wrap.stl")).string(), m.mesh);
      if (in.ct_in_cam) {
        const reconstruction::CompareResult c = reconstruction::compare(m.mesh, *in.ct_in_cam);
        io::write_text_atomic((ctx.out / (loft ? "compare_loft.json" : "compare_wrap.json")).string(), reconstruction::to_json(c) + "\n");
        (loft ? r.loft : r.wrap) = c;
      }
      if (loft) loft_valid = m.properties.closed && !m.properties.self_intersecting;
      (loft ? loft_mesh : wrap_mesh) = std::move(m.mesh);
    } catch (const Error& e) {
      spdlog::warn("{} mesh failed: {}", loft ? "loft" : "alpha-wrap", e.what());
    }
  }
  if (!loft_mesh && !wrap_mesh) {
    r.stop = PhaseStop{"neither the loft nor the alpha wrap gave a mesh"};
    return r;
  }
  // The loft (the paper's method) unless it failed or folded through itself; then the wrap.
  const bool use_loft = loft_mesh && (loft_valid || !wrap_mesh);
  if (loft_mesh && !use_loft) spdlog::warn("the loft has no valid volume; reporting the alpha wrap");
  r.method = use_loft ? "loft" : "wrap";
  reconstruction::write_mesh((ctx.out / "tumour.stl").string(), use_loft ? *loft_mesh : *wrap_mesh);
  if (in.ct_in_cam) reconstruction::write_mesh((ctx.out / "ct_tumour.stl").string(), *in.ct_in_cam);
  const std::optional<reconstruction::CompareResult>& cr = use_loft ? r.loft : r.wrap;
  if (cr) io::write_text_atomic((ctx.out / "compare.json").string(), reconstruction::to_json(*cr) + "\n");
  return r;
}

}  // namespace mcscan::live
