// mcscan export-slicer: a 3D Slicer scene (.mrml) of a session folder: its meshes, sweeps and
// volumes under one "Camera" transform (docs/formats.md "Slicer scene").
#include <cstdio>
#include <filesystem>
#include <memory>

#include "../command.h"
#include "../output_guard.h"
#include "mcscan/io/slicer_scene.h"

namespace fs = std::filesystem;

namespace mcscan::cli {

void setup_export_slicer(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string session, out;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SESSION", o->session, "Session folder (mcscan live --out), or any folder with tumour.stl / scan.igs.mhd / volume*.nrrd")
      ->required()
      ->check(CLI::ExistingDirectory);
  app.add_option("--out", o->out, "Scene to write (default SESSION/scene.mrml); the files are named relative to it");
  run = [o]() {
    const std::string out = o->out.empty() ? (fs::path(o->session) / "scene.mrml").string() : o->out;
    guard_outputs({o->session}, {{"--out", out}});
    io::SlicerScene sc = io::session_scene(o->session);
    const fs::path from = fs::absolute(fs::path(out)).parent_path();
    auto rel = [&](std::string& f) { f = fs::relative(fs::absolute(fs::path(o->session) / f), from).generic_string(); };
    for (auto& m : sc.models) rel(m.file);
    for (auto& v : sc.volumes) rel(v.file);
    for (auto& s : sc.sweeps) rel(s.file);
    io::write_slicer_scene(out, sc);
    std::printf("%s: %zu models, %zu sweeps, %zu volumes, %zu transforms (open it with Slicer's File > Add Data)\n", out.c_str(),
                sc.models.size(), sc.sweeps.size(), sc.volumes.size(), sc.transforms.size());
    return 0;
  };
}

}  // namespace mcscan::cli
