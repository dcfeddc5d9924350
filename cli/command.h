#pragma once
// A subcommand: `setup` declares its options on `app` and sets `run` (its own, not shared with
// other commands; directly or from a parse callback), which does the job and returns the exit code. Options parse into state owned by the closure. Commands stay thin:
// parse, call the library, report.
#include <CLI/CLI.hpp>
#include <functional>

namespace mcscan::cli {

using RunFn = std::function<int()>;

struct Command {
  const char* name;
  const char* summary;
  void (*setup)(CLI::App& app, RunFn& run);
};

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
void setup_surface(CLI::App& app, RunFn& run);
void setup_serve(CLI::App& app, RunFn& run);

}  // namespace mcscan::cli
