#pragma once
// The simulated scene's realism flags shared by `simulate recording` and `live`: a recorded
// breathing trace instead of Eq. (1) and the endoscope's nuisances (sim::SceneOptions;
// docs/datasets/README.md).
#include <CLI/CLI.hpp>

#include "mcscan/sim/scene.h"

namespace mcscan::cli {

/// --motion-trace --trace-start --trace-amplitude --specular --blur --blur-samples --jpeg-quality
/// --illumination-drift --illumination-period, into r.
void add_realism_options(CLI::App& app, sim::SceneOptions& r);
/// Copies those fields of r into s.
void copy_realism(const sim::SceneOptions& r, sim::SceneOptions& s);
/// Copies only the fields whose flag was given on app's command line (a session YAML's `scene:`
/// block keeps the others).
void copy_given_realism(const CLI::App& app, const sim::SceneOptions& r, sim::SceneOptions& s);

}  // namespace mcscan::cli
