// mcscan plan: the zig-zag scan path over a target region of a recording's reference frame (§2.2).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <fstream>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "../command.h"
#include "../output_guard.h"
#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/recording.h"
#include "mcscan/planning/lift.h"
#include "mcscan/planning/zigzag.h"
#include "mcscan/sim/recording.h"
#include "mcscan/ultrasound/probe.h"

namespace mcscan::cli {
namespace {
std::vector<int> parse_ints(const std::string& text, std::size_t n, const std::string& field) {
  std::vector<int> v;
  std::string tok;
  for (std::size_t i = 0; i <= text.size(); ++i) {
    if (i == text.size() || text[i] == ',') {
      try {
        std::size_t used = 0;
        v.push_back(std::stoi(tok, &used));
        if (used != tok.size()) throw std::invalid_argument(tok);
      } catch (const std::exception&) {
        throw InvalidArgument(field, "expected " + std::to_string(n) + " comma-separated integers, got '" + text + "'");
      }
      tok.clear();
    } else {
      tok += text[i];
    }
  }
  if (v.size() != n) throw InvalidArgument(field, "expected " + std::to_string(n) + " comma-separated integers, got '" + text + "'");
  return v;
}
/// The tumours of a simulated recording's ground truth as seen by the left camera at the
/// reference frame: the convex hull of each ellipsoid's projected surface points (px).
std::vector<std::vector<cv::Point>> tumour_footprints(const io::Recording& rec) {
  const auto gt = rec.ground_truth_path();
  if (!gt) return {};
  const sim::GroundTruth g = sim::read_ground_truth(*gt);
  const auto& calib = rec.calibration();
  std::vector<std::vector<cv::Point>> out;
  for (const auto& t : g.tumours) {
    std::vector<cv::Point3d> pts;
    for (int i = 0; i <= 12; ++i)
      for (int j = 0; j < 24; ++j) {
        const double th = M_PI * i / 12, ph = 2 * M_PI * j / 24;
        const Eigen::Vector3d u(std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), std::cos(th));
        const Eigen::Vector3d p = g.cam_from_surface_ref * t.surface_from_tumour * u.cwiseProduct(t.radii_mm);
        if (p.z() > 0) pts.emplace_back(p.x(), p.y(), p.z());
      }
    if (pts.size() < 3) continue;
    std::vector<cv::Point2d> px;
    cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib.M1, calib.D1, px);
    std::vector<cv::Point> ip, hull;
    for (const auto& q : px) ip.emplace_back(static_cast<int>(std::lround(q.x)), static_cast<int>(std::lround(q.y)));
    cv::convexHull(ip, hull);
    out.push_back(hull);
  }
  return out;
}

}  // namespace

void setup_plan(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string recording, roi, start, probe, out, overlay, lines_along = "auto";
    double spacing_mm = 0, step_mm = 1.0, press_mm = 1.5, max_elevation_tilt_deg = 90.0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("RECORDING", o->recording, "Stereo recording folder (its first frame is the reference)")->required()->check(CLI::ExistingPath);
  app.add_option("--roi", o->roi, "Target region x,y,w,h on the reference left image (px)")->required();
  app.add_option("--start", o->start, "Start point x,y (px); the path starts at the region corner nearest to it (default: the region's top-left)");
  app.add_option("--probe", o->probe, "Probe YAML (default datasets/probes/linear_intraop.yaml)")->transform(DataFile());
  app.add_option("--out", o->out, "Plan JSON")->required();
  app.add_option("--overlay", o->overlay, "Image of the path on the reference frame (PNG)");
  app.add_option("--lines-along", o->lines_along, "Scan lines along image x, y, or auto (toward the image centre)")
      ->check(CLI::IsMember({"x", "y", "auto"}));
  app.add_option("--spacing", o->spacing_mm, "Line spacing (mm); default half the transducer width (§2.2)")->check(CLI::PositiveNumber);
  app.add_option("--step", o->step_mm, "Waypoint spacing along a line (mm)")->check(CLI::PositiveNumber);
  app.add_option("--press", o->press_mm, "Transducer face below the surface for contact (mm)")->check(CLI::NonNegativeNumber);
  app.add_option("--max-elevation-tilt", o->max_elevation_tilt_deg,
                 "Largest transducer tilt about its array axis from the line's mean normal (deg); 90 follows the normal (the paper), "
                 "small values keep the image planes parallel on curved tissue")
      ->check(CLI::Range(0.0, 90.0));
  app.footer("Exit code 0: planned; 3: no plan over the region (the reason is printed); 2: bad command line; 1: the job failed.");
  run = [o]() {
    guard_outputs({o->recording, o->probe}, {{"--out", o->out}, {"--overlay", o->overlay}});
    const std::vector<int> r = parse_ints(o->roi, 4, "--roi");
    if (r[2] <= 0 || r[3] <= 0) throw InvalidArgument("--roi", "width and height must be > 0");
    const cv::Rect roi(r[0], r[1], r[2], r[3]);
    cv::Point2d start(roi.x, roi.y);
    if (!o->start.empty()) {
      const std::vector<int> s = parse_ints(o->start, 2, "--start");
      start = cv::Point2d(s[0], s[1]);
    }
    const ultrasound::LinearProbe probe =
        ultrasound::read_probe(o->probe.empty() ? data_path("probes/linear_intraop.yaml") : o->probe);
    auto rec = io::open_recording(o->recording);
    if (rec->frame_count() == 0) throw FileError(o->recording, "the recording has no frames");
    cv::Mat left, right;
    rec->read(0, left, right);
    const cv::Rect image(0, 0, left.cols, left.rows);
    if ((roi & image) != roi)
      throw InvalidArgument("--roi", "region " + o->roi + " is not inside the " + std::to_string(left.cols) + "x" +
                                         std::to_string(left.rows) + " image");
    planning::PlanOptions po;
    po.transducer_width_mm = probe.footprint_width_mm;
    po.line_spacing_mm = o->spacing_mm;
    po.step_mm = o->step_mm;
    po.press_mm = o->press_mm;
    po.max_elevation_tilt_deg = o->max_elevation_tilt_deg;
    po.lines_along = o->lines_along == "y"   ? planning::PlanOptions::LineAxis::ImageY
                     : o->lines_along == "x" ? planning::PlanOptions::LineAxis::ImageX
                                             : planning::lines_toward_centre(roi, left.size());
    const bool along_y = po.lines_along == planning::PlanOptions::LineAxis::ImageY;
    ProgressBar bar("1/1 stereo surface and zig-zag plan");
    const cv::Mat pts = planning::points_in_cam(rec->calibration(), left, right, roi);
    const planning::ScanPlan plan =
        planning::plan_zigzag(pts, planning::rect_region(roi), start, probe.marker_from_transducer.inverse(), po);
    bar.finish();
    io::write_text_atomic(o->out, planning::to_json(plan) + "\n");
    if (!o->overlay.empty()) io::write_image_atomic(o->overlay, planning::draw_plan(left, plan, tumour_footprints(*rec)));
    if (!plan.ok) {
      spdlog::error("planning failed: {}", plan.message);
      return 3;
    }
    std::printf("plan: %s, line spacing %.1f mm, path %.1f mm, lines along image %s -> %s\n", plan.message.c_str(),
                plan.line_spacing_mm, plan.path_length_mm, along_y ? "y" : "x", o->out.c_str());
    return 0;
  };
}

}  // namespace mcscan::cli
