// B-mode simulation speed: one 640x480 frame (the default linear probe) on one thread.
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
  const mcscan::sim::UltrasoundSimulator sim(mcscan::sim::Phantom::from_scene(scene), uo);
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
BENCHMARK(BM_UltrasoundFrame)->Arg(7)->Arg(3)->Arg(1)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
