// Phase 2, plan (§2.2): the zig-zag over the target region on the reference image, as desired
// marker poses, trimmed to where the probe's marker stays in the camera's view.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <cmath>
#include <functional>
#include <opencv2/calib3d.hpp>

#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/live/phases.h"
#include "mcscan/planning/lift.h"

namespace mcscan::live {

namespace {

double view_angle_deg(const planning::Waypoint& w) {
  const Eigen::Vector3d to_cam = -w.cam_from_marker_goal.translation().normalized();
  return std::acos(std::min(1.0, std::abs(w.cam_from_marker_goal.linear().col(2).dot(to_cam)))) * 180.0 / M_PI;
}

/// The tissue's excursion along the learned direction about the reference image (mm): [lo, hi].
struct Excursion {
  double lo_mm = 0, hi_mm = 0;
};
/// +-b: any phase of the breathing at the reference (conservative; the planner's first choice).
Excursion any_phase(const motion::MotionFit& mf) { return {-mf.fit.model.b_mm, mf.fit.model.b_mm}; }
/// What the learned model says the goal is carried through, z(t) - z(0) in [z0 - b - z(0), z0 - z(0)]
/// (width b, not 2b), grown by 10 % of b each way (phase updates, servo error).
Excursion learned_excursion(const motion::MotionFit& mf) {
  const motion::BreathingModel& m = mf.fit.model;
  const double z_ref = m.at_frame(0.0), pad = 0.1 * m.b_mm;
  return {m.z0_mm - m.b_mm - z_ref - pad, m.z0_mm - z_ref + pad};
}

/// A waypoint keeps the marker in view when every dot, at both ends of the breathing excursion,
/// projects a dot radius plus 6 px inside the left image and the plate faces the camera within
/// 70 deg (a grid foreshortened further is often not detected).
bool marker_in_view(const planning::Waypoint& w, const SessionInputs& in, const motion::MotionFit& mf, const Excursion& ex) {
  if (view_angle_deg(w) > 70.0) return false;
  const io::StereoCalibration& calib = in.calibration;
  std::vector<cv::Point3d> p;
  for (const double s : {0.0, ex.hi_mm, ex.lo_mm}) {
    const Eigen::Vector3d shift = s * mf.pca.direction_cam;
    for (const auto& d : in.marker.object_points()) {
      const Eigen::Vector3d q = w.cam_from_marker_goal * Eigen::Vector3d(d.x, d.y, d.z) + shift;
      if (q.z() <= 1.0) return false;
      p.emplace_back(q.x(), q.y(), q.z());
    }
  }
  std::vector<cv::Point2d> px;
  cv::projectPoints(p, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
  const double f = calib.M1.at<double>(0, 0);
  const double margin = 0.5 * in.marker.dot_diameter_mm * f / w.cam_from_marker_goal.translation().z() + 6.0;
  for (const auto& q : px)
    if (q.x < margin || q.y < margin || q.x > calib.image_size.width - 1 - margin || q.y > calib.image_size.height - 1 - margin)
      return false;
  return true;
}

/// The waypoint's goals moved `hover_mm` back along the beam (the approach's end pose).
planning::Waypoint hovering(planning::Waypoint w, double hover_mm) {
  const Eigen::Vector3d back = -hover_mm * w.cam_from_transducer_goal.linear().col(2);
  w.cam_from_transducer_goal.translation() += back;
  w.cam_from_marker_goal.translation() += back;
  return w;
}

// Plans whose dropped tumour-crossing path differs by less than this are equally good (mm).
constexpr double kDroppedTieMm = 0.25;

// Waypoints [from, from + run) capped to max_mm of path (0: no cap). Without a tumour seed the
// stretch starts at `from`; with one, of the starts `may_start` allows, the one whose capped
// stretch is centred (by path length) nearest the waypoint closest to the seed: a short scan
// crosses the tumour's middle, not whatever the path meets first.
struct Stretch {
  std::size_t from = 0, run = 0;
  double off_centre_mm = 0;  // path length between the stretch's middle and the waypoint nearest the seed
};
Stretch capped_stretch(const std::vector<planning::Waypoint>& w, std::size_t from, std::size_t run,
                                                   double max_mm, const std::optional<Eigen::Vector3d>& seed,
                                                   const std::function<bool(std::size_t)>& may_start) {
  if (max_mm <= 0 || run < 2) return {from, run, 0.0};
  std::vector<double> arc(w.size(), 0.0);
  for (std::size_t i = from + 1; i < from + run; ++i) arc[i] = arc[i - 1] + (w[i].p_in_cam - w[i - 1].p_in_cam).norm();
  auto end_of = [&](std::size_t s) {
    std::size_t e = s;
    while (e + 1 < from + run && arc[e + 1] - arc[s] <= max_mm) ++e;
    return e;
  };
  if (!seed) return {from, end_of(from) - from + 1, 0.0};
  // Nearest: the waypoint whose image plane passes nearest the seed (its elevation in the
  // transducer frame, as the segmentation seeds): on a dome the surface is about equally far from
  // the tumour all along the path.
  auto elevation = [&](std::size_t i) { return std::abs((w[i].cam_from_transducer_goal.inverse() * *seed).y()); };
  std::size_t nearest = from;
  for (std::size_t i = from; i < from + run; ++i)
    if (elevation(i) < elevation(nearest)) nearest = i;
  // A stretch that fits within max_mm is kept whole: centring it would only shorten it (that cut
  // the start of a sweep over a tumour off-centre in the stretch, and a shorter rival won).
  if (arc[from + run - 1] <= max_mm) return {from, run, std::abs(0.5 * arc[from + run - 1] - arc[nearest])};
  std::size_t best = from;
  double best_cost = 1e18;
  for (std::size_t s = from; s < from + run; ++s) {
    if (s != from && !may_start(s)) continue;
    const double cost = std::abs(0.5 * (arc[s] + arc[end_of(s)]) - arc[nearest]);
    if (cost < best_cost - 1e-9) best = s, best_cost = cost;
  }
  return {best, end_of(best) - best + 1, best_cost};
}

/// The tumour as the planner sees it on the reference image: the CT mesh's vertices (at most
/// ~2000) or, without a CT, the seed alone, moved from exhale to the reference frame's tissue
/// position by the learned model.
std::vector<Eigen::Vector3d> tumour_points_at_reference(const SessionInputs& in, const motion::MotionFit& mf) {
  std::vector<Eigen::Vector3d> pts;
  if (in.ct_in_cam && !in.ct_in_cam->vertices.empty()) {
    const std::size_t step = std::max<std::size_t>(1, in.ct_in_cam->vertices.size() / 2000);
    for (std::size_t i = 0; i < in.ct_in_cam->vertices.size(); i += step) pts.push_back(in.ct_in_cam->vertices[i]);
  } else if (in.tumour_seed_cam) {
    pts.push_back(*in.tumour_seed_cam);
  }
  const Eigen::Vector3d shift = (mf.fit.model.at_frame(0.0) - mf.fit.model.z0_mm) * mf.pca.direction_cam;
  for (auto& p : pts) p += shift;
  return pts;
}

/// The tumour-crossing path of a plan: on each line, the waypoints whose image plane passes within
/// kCrossingMarginMm of the tumour (its elevation span in the transducer frame) with the whole
/// tumour inside the image's width (its lateral span within half the footprint), first to last.
/// One line swept whole is enough (the reconstruction meshes the line crossing the most tumour).
constexpr double kCrossingMarginMm = 1.0;
struct LineCrossing {
  std::ptrdiff_t first = -1, last = -1;  // waypoint indices
  double length_mm = 0;
};
std::vector<LineCrossing> tumour_crossing(const std::vector<planning::Waypoint>& w, const std::vector<Eigen::Vector3d>& tumour,
                                          double half_width_mm) {
  std::vector<LineCrossing> lines;
  if (tumour.empty()) return lines;
  std::vector<bool> crosses(w.size(), false);
  for (std::size_t i = 0; i < w.size(); ++i) {
    const Eigen::Isometry3d d_from_cam = w[i].cam_from_transducer_goal.inverse();
    double lo = 1e18, hi = -1e18, lateral = 0;
    for (const auto& p : tumour) {
      const Eigen::Vector3d q = d_from_cam * p;
      lo = std::min(lo, q.y()), hi = std::max(hi, q.y()), lateral = std::max(lateral, std::abs(q.x()));
    }
    crosses[i] = lo - kCrossingMarginMm <= 0.0 && hi + kCrossingMarginMm >= 0.0 && lateral <= half_width_mm;
  }
  for (std::size_t i = 0; i < w.size();) {
    std::size_t j = i;
    while (j + 1 < w.size() && w[j + 1].line == w[i].line) ++j;
    LineCrossing c;
    for (std::size_t k = i; k <= j; ++k)
      if (crosses[k]) c.last = std::ptrdiff_t(k), c.first = c.first < 0 ? std::ptrdiff_t(k) : c.first;
    if (c.first >= 0) {
      for (std::ptrdiff_t k = c.first + 1; k <= c.last; ++k) c.length_mm += (w[std::size_t(k)].p_in_cam - w[std::size_t(k - 1)].p_in_cam).norm();
      lines.push_back(c);
    }
    i = j + 1;
  }
  return lines;
}

/// Of the line swept best, the tumour-crossing path (mm) and how much of it lies outside the kept
/// waypoints [from, from + run) (mm); {0, 0} when no line crosses the tumour.
struct Dropped {
  double crossing_mm = 0, dropped_mm = 0;
};
Dropped crossing_dropped(const std::vector<planning::Waypoint>& w, const std::vector<LineCrossing>& lines, std::size_t from, std::size_t run) {
  auto kept = [&](std::ptrdiff_t k) { return k >= std::ptrdiff_t(from) && k < std::ptrdiff_t(from + run); };
  Dropped best{0, 1e18};
  for (const LineCrossing& c : lines) {
    double dropped = 0;
    if (c.first == c.last) {
      dropped = kept(c.first) ? 0.0 : 1.0;  // one plane: count a waypoint step
    } else {
      for (std::ptrdiff_t k = c.first + 1; k <= c.last; ++k)
        if (!kept(k) || !kept(k - 1)) dropped += (w[std::size_t(k)].p_in_cam - w[std::size_t(k - 1)].p_in_cam).norm();
    }
    if (dropped < best.dropped_mm - 1e-9 || (dropped < best.dropped_mm + 1e-9 && c.length_mm > best.crossing_mm))
      best = {c.length_mm, dropped};
  }
  return lines.empty() ? Dropped{} : best;
}

/// The stretch of a plan kept. Of the runs of waypoints with the marker in view that start where it
/// is also in view at the hover pose (the approach ends hover_mm back along the beam, toward the
/// camera, where oblique parallax pushes it 15-20 px further out at the image border; on a dome
/// the probe leans with the surface and its marker can leave the view at both ends): the longest,
/// capped; when that drops part of the tumour-crossing path, the run that drops least (then the
/// longest of those).
struct KeptStretch {
  Stretch stretch;
  Dropped dropped;
  std::size_t in_view_run = 0;  // the in-view run the stretch was taken from
};
KeptStretch keep_stretch(const std::vector<planning::Waypoint>& w, const SessionInputs& in, const motion::MotionFit& mf,
                         const Excursion& ex, double hover_mm, const std::vector<LineCrossing>& crossing, double max_mm,
                         const std::optional<Eigen::Vector3d>& seed) {
  std::vector<bool> in_view(w.size()), hover_ok(w.size());
  for (std::size_t i = 0; i < w.size(); ++i) {
    in_view[i] = marker_in_view(w[i], in, mf, ex);
    hover_ok[i] = in_view[i] && marker_in_view(hovering(w[i], hover_mm), in, mf, ex);
  }
  auto may_start = [&](std::size_t s) { return bool(hover_ok[s]); };
  std::vector<std::pair<std::size_t, std::size_t>> runs;  // (first waypoint, length)
  for (std::size_t i = 0; i < w.size(); ++i) {
    if (!hover_ok[i]) continue;
    std::size_t j = i;
    while (j < w.size() && in_view[j]) ++j;
    runs.emplace_back(i, j - i);
  }
  std::size_t from = 0, run = 0;
  for (const auto& [i, n] : runs)
    if (n > run) from = i, run = n;
  KeptStretch k;
  k.stretch = capped_stretch(w, from, run, max_mm, seed, may_start);
  k.dropped = crossing_dropped(w, crossing, k.stretch.from, k.stretch.run);
  k.in_view_run = run;
  if (k.dropped.dropped_mm <= kDroppedTieMm) return k;
  for (const auto& [i, n] : runs) {
    const Stretch o = capped_stretch(w, i, n, max_mm, seed, may_start);
    const Dropped d = crossing_dropped(w, crossing, o.from, o.run);
    if (d.dropped_mm < k.dropped.dropped_mm - kDroppedTieMm ||
        (d.dropped_mm < k.dropped.dropped_mm + kDroppedTieMm && o.run > k.stretch.run))
      k = {o, d, n};
  }
  return k;
}

/// The chosen plan's length, the warning when it drops part of the tumour-crossing path (the last
/// resort: no plan keeps the marker in view over all of it), its metrics, plan.json and plan.png.
void record_plan(SessionContext& ctx, const cv::Mat& ref_left, PlanResult& r) {
  r.plan.path_length_mm = planning::path_length_mm(r.plan.waypoints);
  if (r.tumour_dropped_mm > kDroppedTieMm) {
    const std::string w = fmt::format(
        "plan: the sweep drops {:.1f} mm of the {:.1f} mm tumour-crossing path (image planes within {:.0f} mm of the tumour): the "
        "probe's marker would leave the camera's view there from every start, either way round; the tumour's end may be missed",
        r.tumour_dropped_mm, r.tumour_crossing_mm, kCrossingMarginMm);
    spdlog::warn("{}", w);
    ctx.metrics.warnings.push_back(w);
  }
  ctx.metrics.plan_tumour_crossing_mm = r.tumour_crossing_mm;
  ctx.metrics.plan_tumour_dropped_mm = r.tumour_dropped_mm;
  io::write_text_atomic((ctx.out / "plan.json").string(), planning::to_json(r.plan) + "\n");
  io::write_image_atomic((ctx.out / "plan.png").string(), planning::draw_plan(ref_left, r.plan), /*sync=*/false);
  double view_min = 180, view_max = 0;
  for (const auto& w : r.plan.waypoints) {
    view_min = std::min(view_min, view_angle_deg(w));
    view_max = std::max(view_max, view_angle_deg(w));
  }
  spdlog::info("plan: {} ({} waypoints kept, {:.1f} mm; the marker seen {:.0f}-{:.0f} deg off its normal)", r.plan.message,
               r.plan.waypoints.size(), r.plan.path_length_mm, view_min, view_max);
}

}  // namespace

std::optional<cv::Rect> target_region(const SessionInputs& in, const cv::Mat& ref_left, const cv::Mat& ref_right, std::string* why) {
  const io::StereoCalibration& calib = in.calibration;
  const cv::Rect image(0, 0, calib.image_size.width, calib.image_size.height);
  if (in.target.roi) return *in.target.roi & image;
  // Grown from a point: a square surface patch of size_mm about it, at its stereo depth.
  Eigen::Vector2d px;
  double depth_mm = 0;
  if (in.target.point_cam) {
    std::vector<cv::Point2d> q;
    const Eigen::Vector3d& p = *in.target.point_cam;
    cv::projectPoints(std::vector<cv::Point3d>{{p.x(), p.y(), p.z()}}, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, q);
    px = Eigen::Vector2d(q[0].x, q[0].y);
  } else {
    px = *in.target.point_px;
  }
  if (!image.contains(cv::Point(static_cast<int>(px.x()), static_cast<int>(px.y())))) {
    if (why) *why = "the target point projects outside the reference image";
    return std::nullopt;
  }
  const int r0 = 24;
  const cv::Rect around(static_cast<int>(px.x()) - r0, static_cast<int>(px.y()) - r0, 2 * r0 + 1, 2 * r0 + 1);
  const cv::Mat pts = planning::points_in_cam(calib, ref_left, ref_right, around & image);
  std::vector<double> z;
  for (int v = 0; v < pts.rows; ++v)
    for (int u = 0; u < pts.cols; ++u)
      if (const cv::Vec3d q = pts.at<cv::Vec3d>(v, u); std::isfinite(q[2])) z.push_back(q[2]);
  if (z.empty()) {
    if (why) *why = "no stereo depth around the target point";
    return std::nullopt;
  }
  std::nth_element(z.begin(), z.begin() + static_cast<std::ptrdiff_t>(z.size() / 2), z.end());
  depth_mm = z[z.size() / 2];
  const int half = static_cast<int>(std::lround(0.5 * in.target.size_mm * calib.M1.at<double>(0, 0) / depth_mm));
  return cv::Rect(static_cast<int>(px.x()) - half, static_cast<int>(px.y()) - half, 2 * half + 1, 2 * half + 1) & image;
}

PlanResult plan_scan(SessionContext& ctx, const LearnResult& learned) {
  ProgressBar bar("2/5 plan");  // the session's phases: learn, plan, approach+scan, NCC, reconstruct
  const SessionConfig& cfg = ctx.config;
  const SessionInputs& in = ctx.inputs;
  const io::StereoCalibration& calib = in.calibration;
  PlanResult r;
  std::string why;
  const std::optional<cv::Rect> roi = target_region(in, learned.ref_left, learned.ref_right, &why);
  if (!roi || roi->area() <= 0) {
    r.stop = PhaseStop{"the target region lies outside the image" + (why.empty() ? "" : ": " + why)};
    return r;
  }
  r.roi = *roi;
  const cv::Mat points = planning::points_in_cam(calib, learned.ref_left, learned.ref_right, r.roi);
  planning::PlanOptions po;
  po.transducer_width_mm = in.probe.footprint_width_mm;
  po.line_spacing_mm = cfg.line_spacing_mm;
  po.press_mm = 2.0;  // pressed into the soft tissue for contact
  po.max_elevation_tilt_deg = cfg.max_elevation_tilt_deg;
  // Scan lines toward the image centre keep the probe (and its marker, which parallax pushes
  // outward) inside the view.
  po.lines_along = planning::lines_toward_centre(r.roi, calib.image_size);
  const Eigen::Isometry3d transducer_from_marker = in.probe.marker_from_transducer.inverse();
  // From any corner, either way round about the beam: the plan that sweeps the most of the
  // tumour-crossing path with the marker in view, then the one with the most waypoints, ties to
  // the corner nearest the image centre.
  // The tumour seed a capped scan centres on (from the CT it needs a mesh analysis: once, not per plan).
  const std::optional<Eigen::Vector3d> seed = tumour_seed_cam(in);
  std::size_t best_run = 0;
  double best_centre = 1e18, best_off = 1e18, best_dropped = 1e18;
  // What the sweep must cross: the CT tumour (or the seed) at the reference image's tissue position.
  const std::vector<Eigen::Vector3d> tumour = tumour_points_at_reference(in, learned.fit);
  const cv::Rect& q = r.roi;
  // Two passes: the marker in view at any breathing phase (+-b about the reference); only when
  // that drops part of the tumour-crossing path, with the excursion the learned model gives.
  bool best_learned = false;
  for (const bool learned_pass : {false, true}) {
    if (learned_pass && !(r.plan.ok && best_dropped > kDroppedTieMm)) break;
    const Excursion ex = learned_pass ? learned_excursion(learned.fit) : any_phase(learned.fit);
    for (const bool flip : {false, true})
      for (const cv::Point2d corner : {cv::Point2d(q.x, q.y), cv::Point2d(q.x + q.width - 1, q.y), cv::Point2d(q.x, q.y + q.height - 1),
                                       cv::Point2d(q.x + q.width - 1, q.y + q.height - 1)}) {
        planning::PlanOptions pf = po;
        pf.flip_lateral = flip;
        planning::ScanPlan p = planning::plan_zigzag(points, planning::rect_region(q), corner, transducer_from_marker, pf);
        if (!p.ok) {
          if (!r.plan.ok) r.plan = p;  // keep the message
          continue;
        }
        const std::vector<LineCrossing> crossing = tumour_crossing(p.waypoints, tumour, 0.5 * in.probe.footprint_width_mm);
        const KeptStretch kept = keep_stretch(p.waypoints, in, learned.fit, ex, cfg.hover_mm, crossing, cfg.max_scan_length_mm, seed);
        const Stretch& st = kept.stretch;
        const Dropped& dr = kept.dropped;
        const std::size_t from = st.from, in_view_run = kept.in_view_run;
        std::size_t run = st.run;
        if (from > 0 || run < p.waypoints.size())
          p.message += "; kept waypoints " + std::to_string(from) + "-" + std::to_string(from + run) + " of " +
                       std::to_string(p.waypoints.size()) + (run < in_view_run ? " (the marker in view; capped to max_scan_length_mm over the tumour)" : " (the marker in view)");
        p.waypoints = std::vector<planning::Waypoint>(p.waypoints.begin() + long(from), p.waypoints.begin() + long(from + run));
        run = p.waypoints.size();
        const double centre = std::hypot(corner.x - calib.image_size.width / 2.0, corner.y - calib.image_size.height / 2.0);
        // First the plan that sweeps the most of the tumour-crossing path (within kDroppedTieMm),
        // then the most waypoints; ties (common once capped): the stretch centred on the tumour
        // (within 1 mm), then the corner nearest the image centre.
        const double dropped = run < 2 ? 1e17 : dr.dropped_mm;  // no stretch in view: the worst plan
        const bool less_dropped = dropped < best_dropped - kDroppedTieMm;
        const bool same_dropped = dropped < best_dropped + kDroppedTieMm;
        const bool better_tie = run == best_run && (st.off_centre_mm < best_off - 1.0 ||
                                                    (st.off_centre_mm < best_off + 1.0 && centre < best_centre));
        // The second pass replaces the first pass's plan only by sweeping more of the tumour.
        const bool may_tie = learned_pass == best_learned;
        if (!r.plan.ok || less_dropped || (may_tie && same_dropped && (run > best_run || better_tie))) {
          if (learned_pass && !best_learned)
            spdlog::info("plan: with the learned excursion ({:.1f} to {:.1f} mm about the reference, not +-b) the marker stays in view "
                         "over {:.1f} mm more of the tumour-crossing path", ex.lo_mm, ex.hi_mm, best_dropped - dropped);
          best_learned = learned_pass;
          r.plan = std::move(p);
          best_run = run;
          best_centre = centre;
          best_off = st.off_centre_mm;
          best_dropped = dropped;
          r.tumour_crossing_mm = dr.crossing_mm;
          r.tumour_dropped_mm = dropped;
        }
      }
  }
  if (!r.plan.ok) {
    r.stop = PhaseStop{"planning failed: " + r.plan.message};
    return r;
  }
  if (best_run < 2) {
    r.stop = PhaseStop{"planning failed: the probe's marker would leave the camera's view at the hover pose or the start of every path over the region"};
    return r;
  }
  record_plan(ctx, learned.ref_left, r);
  return r;
}

}  // namespace mcscan::live
