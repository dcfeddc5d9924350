// mcscan plan: the zig-zag scan path over a target region of a recording's reference frame (§2.2).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <fstream>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h

#include "../command.h"
#include "mcscan/io/media.h"
#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/io/recording.h"
#include "mcscan/planning/lift.h"
#include "mcscan/planning/zigzag.h"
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
}  // namespace

void setup_plan(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string recording, roi, start, probe, out, overlay, lines_along = "auto";
    double spacing_mm = 0, step_mm = 1.0, press_mm = 1.5, max_elevation_tilt_deg = 90.0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("RECORDING", o->recording, "Stereo recording folder (its first frame is the reference)")->required();
  app.add_option("--roi", o->roi, "Target region x,y,w,h on the reference left image (px)")->required();
  app.add_option("--start", o->start, "Start point x,y (px); the path starts at the region corner nearest to it (default: the region's top-left)");
  app.add_option("--probe", o->probe, "Probe YAML (default datasets/probes/linear_intraop.yaml)");
  app.add_option("--out", o->out, "Plan JSON")->required();
  app.add_option("--overlay", o->overlay, "Image of the path on the reference frame (PNG)");
  app.add_option("--lines-along", o->lines_along, "Scan lines along image x, y, or auto (toward the image centre)")
      ->check(CLI::IsMember({"x", "y", "auto"}));
  app.add_option("--spacing", o->spacing_mm, "Line spacing (mm); default half the transducer width (§2.2)");
  app.add_option("--step", o->step_mm, "Waypoint spacing along a line (mm)");
  app.add_option("--press", o->press_mm, "Transducer face below the surface for contact (mm)");
  app.add_option("--max-elevation-tilt", o->max_elevation_tilt_deg,
                 "Largest transducer tilt about its array axis from the line's mean normal (deg); 90 follows the normal (the paper), "
                 "small values keep the image planes parallel on curved tissue");
  run = [o]() {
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
    const cv::Mat pts = planning::points_in_cam(rec->calibration(), left, right, roi);
    const planning::ScanPlan plan =
        planning::plan_zigzag(pts, planning::rect_region(roi), start, probe.marker_from_transducer.inverse(), po);
    std::ofstream(o->out) << planning::to_json(plan) << '\n';
    if (!o->overlay.empty() && !io::write_image(o->overlay, planning::draw_plan(left, plan)))
      throw FileError(o->overlay, "cannot write the overlay image");
    if (!plan.ok) {
      spdlog::error("planning failed: {}", plan.message);
      return 1;
    }
    std::printf("plan: %s, line spacing %.1f mm, path %.1f mm, lines along image %s -> %s\n", plan.message.c_str(),
                plan.line_spacing_mm, plan.path_length_mm, along_y ? "y" : "x", o->out.c_str());
    return 0;
  };
}

}  // namespace mcscan::cli
