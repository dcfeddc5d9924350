// segment_sweep speed on one thread (CPU time): a whole recorded sweep, seeded as the session does (the
// middle frame of the reference's found frames, its contour centroid). Sweeps: the cropped
// fixtures in tests/data/segmentation (or --fixtures DIR; a missing one is an error), plus the folders in MCSCAN_SEG_SWEEPS (colon-separated,
// each with scan.igs.mhd and contours.json, e.g. full-size closed-loop sweeps).
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>
#include <string>

#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"

namespace {

namespace fs = std::filesystem;
using mcscan::reconstruction::AutoSegmentOptions;

struct Sweep {
  std::vector<cv::Mat> images;
  mcscan::reconstruction::Contours truth;
  std::size_t seed_frame = 0;
  Eigen::Vector2d seed;
};

Sweep load(const fs::path& sequence, const fs::path& contours) {
  Sweep s;
  for (const auto& f : mcscan::ultrasound::read_sequence(sequence.string()).frames) s.images.push_back(f.image);
  s.truth = mcscan::reconstruction::read_contours_json(contours.string());
  std::vector<const mcscan::reconstruction::FrameContour*> found;
  for (const auto& f : s.truth.frames)
    if (f.found) found.push_back(&f);
  if (found.empty() || s.images.empty()) return s;
  const auto* mid = found[found.size() / 2];
  std::vector<cv::Point2f> poly;
  for (const auto& p : mid->points_px) poly.emplace_back(float(p.x()), float(p.y()));
  const cv::Moments m = cv::moments(poly);
  s.seed_frame = mid->frame;
  s.seed = Eigen::Vector2d(m.m10 / m.m00, m.m01 / m.m00);
  return s;
}

/// CPU time of this thread (the machine is shared: wall time would count other processes).
double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return 1e3 * double(t.tv_sec) + 1e-6 * double(t.tv_nsec);
}

void run(benchmark::State& state, const Sweep& s) {
  cv::setNumThreads(1);
  std::vector<mcscan::reconstruction::FrameContour> out;
  double ms = 0;
  for (auto _ : state) {
    const double t0 = thread_cpu_ms();
    out = mcscan::reconstruction::segment_sweep(s.images, s.seed_frame, s.seed, AutoSegmentOptions{});
    benchmark::DoNotOptimize(out.data());
    ms += thread_cpu_ms() - t0;
  }
  std::size_t tracked = 0;  // frames the tracker looked at (not skipped after it stopped)
  for (const auto& f : out) tracked += f.message.rfind("tracking stopped", 0) == 0 ? 0 : 1;
  const auto score = mcscan::reconstruction::score_segmentation(s.truth.frames, out, s.images[0].cols, s.images[0].rows);
  const double runs = static_cast<double>(state.iterations());
  state.counters["ms_frame"] = ms / runs / static_cast<double>(s.images.size());
  state.counters["ms_tracked_frame"] = ms / runs / static_cast<double>(std::max<std::size_t>(1, tracked));
  state.counters["recall"] = score.recall;
  state.counters["dice"] = score.mean_dice;
  state.counters["false_pos"] = static_cast<double>(score.false_positives);
  state.SetLabel(std::to_string(s.images.size()) + " frames " + std::to_string(s.images[0].cols) + "x" +
                 std::to_string(s.images[0].rows));
}

}  // namespace

/// The fixtures folder: `--fixtures DIR` (removed from argv), else the source tree's
/// tests/data/segmentation (MCSCAN_BENCH_FIXTURES, set by CMake): no dependence on the working
/// directory, and a missing fixture is an error, not a silently smaller benchmark.
fs::path take_fixtures_option(int& argc, char** argv) {
  fs::path dir = MCSCAN_BENCH_FIXTURES;
  for (int i = 1; i < argc; ++i) {
    if (std::string(argv[i]) != "--fixtures") continue;
    if (i + 1 >= argc) throw std::runtime_error("--fixtures needs a folder");
    dir = argv[i + 1];
    for (int j = i; j + 2 <= argc; ++j) argv[j] = argv[j + 2];
    argc -= 2;
    break;
  }
  return dir;
}

int main(int argc, char** argv) try {
  std::vector<std::pair<std::string, std::pair<fs::path, fs::path>>> sweeps;
  const fs::path fixtures = take_fixtures_option(argc, argv);
  for (const char* name : {"phantom_crop", "phantom2_crop"}) {
    const fs::path seq = fixtures / (std::string(name) + ".igs.mha"), truth = fixtures / (std::string(name) + ".contours.json");
    for (const fs::path& f : {seq, truth})
      if (!fs::is_regular_file(f)) throw std::runtime_error(f.string() + ": missing fixture (give the folder with --fixtures DIR)");
    sweeps.push_back({name, {seq, truth}});
  }
  if (const char* extra = std::getenv("MCSCAN_SEG_SWEEPS")) {
    std::stringstream ss(extra);
    for (std::string dir; std::getline(ss, dir, ':');)
      if (!dir.empty()) sweeps.push_back({fs::path(dir).filename().string(), {fs::path(dir) / "scan.igs.mhd", fs::path(dir) / "contours.json"}});
  }
  std::vector<Sweep> loaded;
  loaded.reserve(sweeps.size());
  for (const auto& [name, files] : sweeps) {
    loaded.push_back(load(files.first, files.second));
    if (loaded.back().images.empty()) throw std::runtime_error(files.first.string() + ": no frames");
    const Sweep* s = &loaded.back();
    benchmark::RegisterBenchmark(("BM_SegmentSweep/" + name).c_str(), [s](benchmark::State& st) { run(st, *s); })
        ->Unit(benchmark::kMillisecond);
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "bench_segmentation: %s\n", e.what());
  return 2;
}
