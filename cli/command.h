#pragma once
// A subcommand: `setup` declares its options on `app` and sets `run` (its own, not shared with
// other commands; directly or from a parse callback), which does the job and returns the exit code. Options parse into state owned by the closure. Commands stay thin:
// parse, call the library, report.
#include <CLI/CLI.hpp>
#include <filesystem>
#include <functional>

#include "mcscan/core/data_path.h"
#include "mcscan/core/error.h"

namespace mcscan::cli {

using RunFn = std::function<int()>;

struct Command {
  const char* name;
  const char* summary;
  void (*setup)(CLI::App& app, RunFn& run);
};

inline std::string data_dir_or_none() {
  try {
    return data_dir();
  } catch (const Error&) {
    return "(none found; set MCSCAN_DATA)";
  }
}

/// Transform for options naming one of mcscan's data files (probes, markers): a path that does
/// not exist from the current folder is looked up in the data folder (mcscan::data_path), with or
/// without its `datasets/` prefix, so `--probe datasets/probes/linear_intraop.yaml` and
/// `--probe probes/linear_intraop.yaml` work from any folder and from an installation.
inline CLI::Validator DataFile() {
  return CLI::Validator(
      [](std::string& s) -> std::string {
        std::error_code ec;
        if (s.empty() || std::filesystem::exists(s, ec)) return {};
        std::string rel = s.rfind("datasets/", 0) == 0 ? s.substr(9) : s;
        try {
          s = data_path(rel);
          return {};
        } catch (const Error&) {
          return "File does not exist: " + s + " (nor in mcscan's data folder " + data_dir_or_none() + ")";
        }
      },
      "", "DATAFILE");
}

// One line per command, defined in cli/commands/<name>.cpp; the table is in cli/main.cpp.
void setup_simulate(CLI::App& app, RunFn& run);
void setup_live(CLI::App& app, RunFn& run);
void setup_plan(CLI::App& app, RunFn& run);
void setup_fit_motion(CLI::App& app, RunFn& run);
void setup_predict(CLI::App& app, RunFn& run);
void setup_evaluate(CLI::App& app, RunFn& run);
void setup_compare(CLI::App& app, RunFn& run);
void setup_segment(CLI::App& app, RunFn& run);
void setup_mesh(CLI::App& app, RunFn& run);
void setup_ncc(CLI::App& app, RunFn& run);
void setup_simulate_ultrasound(CLI::App& app, RunFn& run);
void setup_track(CLI::App& app, RunFn& run);
void setup_calibrate(CLI::App& app, RunFn& run);
void setup_simulate_hand_eye(CLI::App& app, RunFn& run);
void setup_reconstruct_volume(CLI::App& app, RunFn& run);
void setup_segment_volume(CLI::App& app, RunFn& run);
void setup_surface(CLI::App& app, RunFn& run);
void setup_serve(CLI::App& app, RunFn& run);
void setup_view(CLI::App& app, RunFn& run);
void setup_export_slicer(CLI::App& app, RunFn& run);

}  // namespace mcscan::cli
