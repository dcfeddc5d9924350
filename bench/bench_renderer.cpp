// Stereo endoscope rendering (sim::StereoRenderer), 720x576 per eye, one thread: frames after
// the first (Newton from the previous depth), for the phantom and the ex vivo scene. A 12 s
// recording is 300 stereo frames (600 images). Run: build/bench/bench_renderer (or bin/).
#include <benchmark/benchmark.h>

#include <opencv2/core/utility.hpp>

#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"

namespace {

void BM_RenderStereoFrame(benchmark::State& state) {
  cv::setNumThreads(1);
  mcscan::sim::SceneOptions o;
  o.kind = state.range(0) == 0 ? mcscan::sim::SceneKind::Phantom : mcscan::sim::SceneKind::ExVivo;
  const mcscan::sim::Scene scene(o);
  const auto calib = mcscan::sim::make_endoscope_calibration({});
  mcscan::sim::StereoRenderer renderer(scene, calib);
  cv::Mat l, r;
  renderer.render(0.0, l, r);
  double t = 1.0;
  for (auto _ : state) {
    renderer.render(t, l, r);
    t += 1.0;
    benchmark::DoNotOptimize(l.data);
  }
  state.counters["stereo_fps"] = benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.SetLabel(o.kind == mcscan::sim::SceneKind::Phantom ? "phantom" : "exvivo");
}
BENCHMARK(BM_RenderStereoFrame)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
