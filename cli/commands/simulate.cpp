#include "../command.h"

#include <spdlog/spdlog.h>

namespace mcscan::cli {

void setup_simulate(CLI::App& app, RunFn& run) {
  app.require_subcommand(1);
  (void)run;
}

}  // namespace mcscan::cli
