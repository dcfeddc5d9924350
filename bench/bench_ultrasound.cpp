// B-mode simulation speed: one 640x480 frame (the default linear probe) on one thread.
// Args: elevation slices, SIMD level (0 scalar slices, 1 the slices as AVX2 lanes, 2 + lattice
// nodes hashed with AVX-512; each used when the CPU has it, the same images at every level).
#include <benchmark/benchmark.h>
#include <opencv2/core.hpp>

#include "mcscan/sim/scene.h"
#include "mcscan/sim/ultrasound_sim.h"

namespace {

void BM_UltrasoundFrame(benchmark::State& state) {
  cv::setNumThreads(1);
  mcscan::sim::SceneOptions so;
  const mcscan::sim::Scene scene(so);
  mcscan::sim::UltrasoundSimOptions uo;
  uo.elevation_samples = static_cast<int>(state.range(0));
  mcscan::sim::UltrasoundSimulator sim(mcscan::sim::Phantom::from_scene(scene), uo);
  sim.set_simd_level(static_cast<int>(state.range(1)));
  const auto& t = scene.tumours().front().surface_from_tumour.translation();
  Eigen::Isometry3d pose = mcscan::sim::transducer_on_surface(scene, t.x(), t.y());
  cv::Mat img;
  std::uint64_t i = 0;
  for (auto _ : state) {
    pose.translation().x() += 0.01;  // a moving probe: nothing is cached between frames
    sim.render(pose, img, i++);
    benchmark::DoNotOptimize(img.data);
  }
  state.counters["fps"] = benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.SetLabel(std::to_string(img.cols) + "x" + std::to_string(img.rows));
}
BENCHMARK(BM_UltrasoundFrame)
    ->Args({7, 2})
    ->Args({7, 1})
    ->Args({7, 0})
    ->Args({3, 2})
    ->Args({1, 2})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
