// mcscan: one subcommand per job, table-driven (as COLMAP's).
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>
#include <map>

#include "mcscan/rosbag/bag.h"
#include "command.h"
#include "error_path.h"
#include "mcscan/core/error.h"
#include "mcscan/core/memory.h"
#include "mcscan/core/version.h"
#include "mcscan/live/backends.h"

namespace {

using mcscan::cli::Command;

const Command kCommands[] = {
    {"simulate", "Simulate recordings (stereo endoscope video, ultrasound) with exact ground truth",
     mcscan::cli::setup_simulate},
    {"fit-motion", "Breathing motion (Eq. 1) from a stereo recording or a 3D trace: PCA, Ceres fit, JSON/CSV/plot",
     mcscan::cli::setup_fit_motion},
    {"predict", "Causal breathing prediction h s ahead on a trace, against persistence and online linear AR",
     mcscan::cli::setup_predict},
    {"evaluate", "Batch evaluation from a manifest: the paper's tables, CSV/Markdown, an HTML report",
     mcscan::cli::setup_evaluate},
    {"compare", "Compare a tumour mesh with the CT ground truth (location, diameter, Hausdorff, Dice)",
     mcscan::cli::setup_compare},
    {"segment", "Segment the tumour on every ultrasound frame (automatic or label masks) into contours JSON",
     mcscan::cli::setup_segment},
    {"mesh", "Build the 3D tumour mesh (loft or CGAL alpha wrap) from contours and tracked poses",
     mcscan::cli::setup_mesh},
    {"reconstruct-volume", "Freehand 3D volume from a tracked sweep (PLUS VolumeReconstructor: nearest pixel, compounding, hole filling)",
     mcscan::cli::setup_reconstruct_volume},
    {"segment-volume", "Segment the tumour in a reconstructed volume from a seed point into a closed mesh (alternative to segment + mesh)",
     mcscan::cli::setup_segment_volume},
    {"ncc", "NCC of every ultrasound frame to the exhale (or a given) frame; --compare two runs, plot",
     mcscan::cli::setup_ncc},
    {"track", "Detect the dot marker and its pose (solvePnP) in images; calibrates from the grids if no calibration", mcscan::cli::setup_track},
    {"calibrate", "Calibrations made before scanning: hand-eye from (image, measured_cp) pairs; PLUS probe-calibration check",
     mcscan::cli::setup_calibrate},
    {"surface", "Dense tissue surface of a stereo pair or recording frame: PLY point cloud with normals (camera frame, mm)",
     mcscan::cli::setup_surface},
    {"plan", "Plan the zig-zag scan path over a target region of a recording (desired marker poses)", mcscan::cli::setup_plan},
    {"live", "Run a motion-compensated scanning session (simulated back-ends by default)", mcscan::cli::setup_live},
    {"serve", "Serve the simulator as the real devices: dVRK (CRTK/ROS 1), ROS endoscope, PlusServer (OpenIGTLink)",
     mcscan::cli::setup_serve},
    {"view", "One ultrasound frame as a PNG with pixel and mm axes (to pick a segment --seed)", mcscan::cli::setup_view},
    {"export-slicer", "A 3D Slicer scene (.mrml) of a session: meshes, sweeps and volumes with their transforms",
     mcscan::cli::setup_export_slicer},
};

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

// `mcscan --version`: the version and the back-ends built in.
std::string version_text() {
  return std::string("mcscan ") + mcscan::kVersion + "\nback-ends: robot " + join(mcscan::live::robot_backends()) +
         "; camera " + join(mcscan::live::camera_backends()) + "; ultrasound " + join(mcscan::live::ultrasound_backends()) +
         "\nROS bag input: " + (mcscan::rosbag::bag_support() ? "yes" : "no (built without rosbag_storage)");
}

std::string commands_text() {
  std::string s = "Commands:\n";
  for (const auto& c : kCommands) {
    std::string name = c.name;
    name.resize(std::max<std::size_t>(name.size() + 1, 15), ' ');
    s += "  " + name + c.summary + "\n";
  }
  return s + "Run 'mcscan <command> --help' for the options of a command; formats and frames are in docs/.";
}

void print_commands(std::FILE* out) { std::fprintf(out, "%s\n", commands_text().c_str()); }

}  // namespace

int main(int argc, char** argv) {
  mcscan::keep_freed_memory();  // Farneback's per-call buffers are reused, not faulted in again
  CLI::App app{"mcscan: motion-compensated autonomous ultrasound scanning (Zhang et al., MICCAI 2017)", "mcscan"};
  app.set_version_flag("--version", version_text());
  std::string log_level = "info";
  const std::map<std::string, spdlog::level::level_enum> levels{
      {"trace", spdlog::level::trace}, {"debug", spdlog::level::debug}, {"info", spdlog::level::info},
      {"warn", spdlog::level::warn},   {"error", spdlog::level::err},   {"off", spdlog::level::off}};
  app.add_option("--log-level", log_level, "Log level: trace, debug, info, warn, error, off")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "off"}));
  app.require_subcommand(1);
  app.footer("Run 'mcscan <command> --help' for the options of a command; formats and frames are in docs/.");

  // Each command owns its RunFn; the one of the command that was parsed runs.
  std::vector<mcscan::cli::RunFn> runs(std::size(kCommands));
  std::vector<CLI::App*> subs;
  for (std::size_t i = 0; i < std::size(kCommands); ++i) {
    subs.push_back(app.add_subcommand(kCommands[i].name, kCommands[i].summary));
    kCommands[i].setup(*subs.back(), runs[i]);
  }
  mcscan::cli::harden_options(app);

  // An unknown command gets its own message (CLI11 would only say a subcommand is required).
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--log-level") { ++i; continue; }
    if (a.empty() || a[0] == '-') continue;
    bool known = false;
    for (const auto& c : kCommands) known = known || a == c.name;
    if (!known) {
      std::fprintf(stderr, "mcscan: error: unknown command '%s'\n", a.c_str());
      print_commands(stderr);
      return 2;
    }
    break;
  }

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    return mcscan::cli::report_parse_error(app, argc, argv, e);
  }

  // Log lines (and errors) on stderr: stdout carries each command's results only.
  spdlog::set_default_logger(spdlog::stderr_color_mt("mcscan"));
  spdlog::set_level(levels.at(log_level));
  spdlog::set_pattern("[%H:%M:%S.%e] [%^%l%$] %v");
  mcscan::cli::RunFn run;
  for (std::size_t i = 0; i < subs.size(); ++i)
    if (subs[i]->parsed()) run = runs[i];
  if (!run) {
    print_commands(stderr);
    return 2;
  }
  return mcscan::cli::run_reporting_errors(app, run);
}
