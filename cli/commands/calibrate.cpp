// mcscan calibrate <kind>: calibrations a user makes before scanning. Sub-subcommands in the table
// below (same pattern as cli/main.cpp). hand-eye: base_from_cam and ee_from_marker from a folder
// of (image, measured_cp) pairs (docs/robot.md, "Hand-eye calibration").
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>

#include "../command.h"
#include "../error_path.h"
#include "mcscan/core/progress.h"
#include "mcscan/calibration/hand_eye.h"
#include "mcscan/calibration/hand_eye_dataset.h"
#include "mcscan/calibration/probe_check.h"
#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {

namespace {

namespace fs = std::filesystem;

struct HandEyeArgs {
  std::string dir, pattern, calibration, out, truth;
  int max_poses = 0;
  calibration::HandEyeSettings settings;
  bool per_pose = false;
};

int run_hand_eye(const HandEyeArgs& a) {
  std::vector<calibration::HandEyePair> pairs;
  tracking::TrackerOptions topts;
  tracking::CameraIntrinsics intr;
  std::optional<io::HandEyeCalibration> truth;
  {  // bad options, missing inputs: exit 2 with the option's help; unreadable ones: 1 (cli/error_path.h)
    a.settings.validate();
    if (a.max_poses < 0) throw InvalidArgument("--max-poses", "must be >= 0 (0: all pairs)");
    topts.pattern = tracking::read_marker_pattern(a.pattern.empty() ? data_path("markers/probe_dots.yaml") : a.pattern);
    auto entries = calibration::read_hand_eye_poses(a.dir);
    if (a.max_poses > 0 && static_cast<int>(entries.size()) > a.max_poses) entries.resize(static_cast<std::size_t>(a.max_poses));
    pairs = calibration::load_hand_eye_pairs(a.dir, entries);
    const std::string calib_path =
        a.calibration.empty() ? (fs::path(a.dir) / calibration::kHandEyeCalibrationFile).string() : a.calibration;
    if (!fs::exists(calib_path)) throw FileError(calib_path, "camera calibration not found (give --calibration)");
    const io::StereoCalibration calib = io::read_stereo_calibration(calib_path, pairs.front().image.size());
    intr.K = calib.M1;
    intr.D = calib.D1.reshape(1, 1);
    if (!a.truth.empty()) truth = io::read_hand_eye(a.truth);
  }

  ProgressBar bar("1/1 marker poses, AX = ZB, reprojection refinement (" + std::to_string(pairs.size()) + " pairs)");
  const calibration::HandEyeResult r = calibration::calibrate_hand_eye(pairs, topts, intr, a.settings);
  bar.finish();
  for (const auto& nf : r.not_found) std::printf("marker not found: %s\n", nf.c_str());
  if (a.per_pose)
    for (const auto& p : r.per_pose)
      std::printf("  %s: loop %.3f mm %.3f deg, reprojection %.3f px\n", p.name.c_str(), p.translation_mm, p.rotation_deg,
                  p.reprojection_px);
  std::printf("poses: %d of %zu (rotation spread %.1f deg, axis spread %.1f deg)\n", r.poses_used, pairs.size(),
              r.rotation_spread_deg, r.axis_spread_deg);
  if (!r.ok) {  // the job ran, its result is not usable (README "Exit codes")
    std::fprintf(stderr, "mcscan calibrate hand-eye: %s\n", r.message.c_str());
    return 3;
  }
  std::printf("residuals: loop closure %.4f mm %.4f deg RMS; reprojection %.4f px RMS (max %.3f px; closed form %.4f px)\n",
              r.loop_translation_rms_mm, r.loop_rotation_rms_deg, r.reprojection_rms_px, r.reprojection_max_px,
              r.initial_reprojection_rms_px);
  const io::HandEyeCalibration out = r.to_file("mcscan calibrate hand-eye " + a.dir + " (" + std::to_string(r.poses_used) + " poses)");
  if (truth) {
    const calibration::HandEyeError e = calibration::error_against(out, *truth);
    std::printf("error vs truth: base_from_cam %.4f mm %.4f deg; ee_from_marker %.4f mm %.4f deg\n", e.base_from_cam_mm,
                e.base_from_cam_deg, e.ee_from_marker_mm, e.ee_from_marker_deg);
  }
  if (!a.out.empty()) {
    io::write_hand_eye(a.out, out);
    std::printf("hand-eye calibration: %s\n", a.out.c_str());
  }
  return 0;
}

void setup_calibrate_hand_eye(CLI::App& app, RunFn& run) {
  auto a = std::make_shared<HandEyeArgs>();
  app.add_option("dir", a->dir, "Dataset folder: poses.csv (image,measured_cp) and the images (docs/formats.md)")
      ->required()
      ->check(CLI::ExistingDirectory);
  app.add_option("--pattern", a->pattern, "Marker YAML of the probe's dots; default markers/probe_dots.yaml")
      ->check(CLI::ExistingFile);
  app.add_option("--calibration", a->calibration, "Stereo calibration (M1 D1 used); default DIR/calibration.yaml")
      ->check(CLI::ExistingFile);
  app.add_option("--out", a->out, "Hand-eye file to write (base_from_cam, ee_from_marker, residuals)");
  app.add_option("--truth", a->truth, "Known hand-eye file (e.g. DIR/ground_truth.yaml): prints the error against it")
      ->check(CLI::ExistingFile);
  app.add_option("--max-poses", a->max_poses, "Use only the first N pairs (0: all)");
  app.add_option("--min-poses", a->settings.min_poses, "Fewest pairs with the marker found")->capture_default_str();
  app.add_option("--min-rotation-deg", a->settings.min_rotation_spread_deg,
                 "Smallest acceptable largest rotation between two poses (deg)")
      ->capture_default_str();
  app.add_option("--min-axis-spread-deg", a->settings.min_axis_spread_deg,
                 "Smallest acceptable spread of the rotation axes (deg)")
      ->capture_default_str();
  app.add_option("--max-rms-px", a->settings.max_reprojection_rms_px, "Largest acceptable reprojection RMS (px)")
      ->capture_default_str();
  app.add_option("--huber-px", a->settings.huber_px, "Huber loss scale of the refinement (px; 0: least squares)")
      ->capture_default_str();
  app.add_flag("--per-pose", a->per_pose, "Print every pose's residuals");
  app.footer("Exit code 0 on success, 3 when the pose set is degenerate or the calibration fails (reason printed), "
             "2 for bad options or missing files, 1 for unreadable ones.");
  sets_fields(app, {{"--min-rotation-deg", "min_rotation_spread_deg"}, {"--max-rms-px", "max_reprojection_rms_px"}});
  app.callback([a, &run] { run = [a] { return run_hand_eye(*a); }; });
}

void setup_calibrate_probe_check(CLI::App& app, RunFn& run) {
  struct Args {
    std::string device_set, sequence, from = "Image", to = "Probe";
  };
  auto a = std::make_shared<Args>();
  app.add_option("device_set", a->device_set, "PlusDeviceSet XML with the probe calibration (CoordinateDefinitions)")
      ->required()
      ->check(CLI::ExistingFile);
  app.add_option("--sequence", a->sequence, "Sequence metafile whose image size (and ElementSpacing) to check against")
      ->required()
      ->check(CLI::ExistingFile);
  app.add_option("--from", a->from, "Transform From")->capture_default_str();
  app.add_option("--to", a->to, "Transform To")->capture_default_str();
  app.footer("Prints the pixel spacing, skew, handedness and image extent of the calibration. Exit 3 when it is "
             "implausible (skew > 5 deg, mirrored, or a sequence that already carries a pixel spacing), 2 for a missing "
             "file or a transform the file does not have, 1 for an unreadable file.");
  app.callback([a, &run] {
    run = [a]() -> int {
      Eigen::Matrix4d m;
      ultrasound::Sequence seq;
      m = calibration::read_plus_transform(a->device_set, a->from, a->to);
      ultrasound::ReadOptions ro;
      ro.header_only = true;
      seq = ultrasound::read_sequence(a->sequence, ro);
      const calibration::ImageToProbeCheck c = calibration::check_image_to_probe(m, seq.width, seq.height);
      std::printf("%sTo%s: spacing %.5f x %.5f mm/px (z %.5f), skew %.2f deg, %s\n", a->from.c_str(), a->to.c_str(),
                  c.spacing_mm.x(), c.spacing_mm.y(), c.spacing_mm.z(), c.skew_deg, c.mirrored ? "mirrored" : "right-handed");
      std::printf("image %d x %d px: %.2f x %.2f mm; pixel (0,0) at (%.2f, %.2f, %.2f) mm\n", seq.width, seq.height,
                  c.width_mm.norm(), c.height_mm.norm(), c.origin_mm.x(), c.origin_mm.y(), c.origin_mm.z());
      bool ok = true;
      if (c.skew_deg > 5.0) ok = false, std::printf("implausible: image axes %.2f deg from orthogonal\n", c.skew_deg);
      if (c.mirrored) ok = false, std::printf("implausible: mirrored (left-handed) image axes\n");
      if (!seq.spacing_mm.isApprox(Eigen::Vector3d(1, 1, 1)))
        ok = false, std::printf("implausible: the sequence has ElementSpacing %g %g: the calibration's scale would apply twice\n",
                                seq.spacing_mm.x(), seq.spacing_mm.y());
      return ok ? 0 : 3;
    };
  });
}

struct SubCommand {
  const char* name;
  const char* summary;
  void (*setup)(CLI::App& app, RunFn& run);
};

const SubCommand kCalibrateCommands[] = {
    {"hand-eye", "base_from_cam and ee_from_marker from (image, measured_cp) pairs: AX = ZB + Ceres reprojection refinement",
     setup_calibrate_hand_eye},
    {"probe-check", "Check a PLUS probe calibration (ImageToProbe): spacing, skew, handedness, image extent",
     setup_calibrate_probe_check},
};

}  // namespace

void setup_calibrate(CLI::App& app, RunFn& run) {
  app.require_subcommand(1);
  for (const auto& c : kCalibrateCommands) c.setup(*app.add_subcommand(c.name, c.summary), run);
}

}  // namespace mcscan::cli
