// Stereo endoscope rendering (sim::StereoRenderer), 720x576 per eye: frames after the first
// (Newton from the previous depth), for the phantom and the ex vivo scene, with 1 and 2 render
// threads; the left eye alone (the session's scan phase), also under the pressed probe; and the
// probe overlay. A 12 s recording is 300 stereo frames (600 images). Run: build/bench/bench_renderer (or bin/).
// Reported: real time and process CPU time per call (all threads); for the left eye also the
// surface samples per Newton ray (1 with the motion-predicted start when it settles at once).
#include <algorithm>
#include <benchmark/benchmark.h>

#include <opencv2/core/utility.hpp>

#include "mcscan/sim/indentation.h"
#include "mcscan/sim/probe_overlay.h"
#include "mcscan/sim/ultrasound_sim.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"

namespace {

mcscan::sim::SceneOptions scene_options(int kind) {
  mcscan::sim::SceneOptions o;
  o.kind = kind == 0 ? mcscan::sim::SceneKind::Phantom : mcscan::sim::SceneKind::ExVivo;
  return o;
}

// Args: scene (0 phantom, 1 ex vivo), render threads.
void BM_RenderStereoFrame(benchmark::State& state) {
  cv::setNumThreads(1);
  const mcscan::sim::SceneOptions o = scene_options(static_cast<int>(state.range(0)));
  const mcscan::sim::Scene scene(o);
  const auto calib = mcscan::sim::make_endoscope_calibration({});
  mcscan::sim::RenderOptions ro;
  ro.threads = static_cast<int>(state.range(1));
  mcscan::sim::StereoRenderer renderer(scene, calib, ro);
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
BENCHMARK(BM_RenderStereoFrame)
    ->Args({0, 1})
    ->Args({1, 1})
    ->Args({0, 2})
    ->Args({1, 2})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

// Arg: render threads. The phantom, left eye only.
void BM_RenderLeftFrame(benchmark::State& state) {
  cv::setNumThreads(1);
  const mcscan::sim::Scene scene(scene_options(0));
  const auto calib = mcscan::sim::make_endoscope_calibration({});
  mcscan::sim::RenderOptions ro;
  ro.threads = static_cast<int>(state.range(0));
  mcscan::sim::StereoRenderer renderer(scene, calib, ro);
  cv::Mat l;
  renderer.render_left(0.0, l);
  double t = 1.0;
  for (auto _ : state) {
    renderer.render_left(t, l);
    t += 1.0;
    benchmark::DoNotOptimize(l.data);
  }
  const mcscan::sim::RenderStats& st = renderer.stats();
  state.counters["samples_per_newton_ray"] =
      static_cast<double>(st.newton_samples) / static_cast<double>(std::max<std::size_t>(1, st.newton_rays));
}
BENCHMARK(BM_RenderLeftFrame)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();

// The left eye with the probe pressed 3 mm into the phantom's centre (the session's approach,
// stabilisation and scan): the indentation's reach covers every row. Arg: 1 the 8-pixel kernel
// (with the indentation), 0 the scalar path (what those rows took before the kernel had it).
void BM_RenderLeftFramePressed(benchmark::State& state) {
  cv::setNumThreads(1);
  const mcscan::sim::Scene scene(scene_options(0));
  const auto calib = mcscan::sim::make_endoscope_calibration({});
  mcscan::sim::RenderOptions ro;
  ro.threads = 1;
  mcscan::sim::StereoRenderer renderer(scene, calib, ro);
  const Eigen::Isometry3d cam_from_transducer =
      scene.cam_from_surface(0.0) * mcscan::sim::transducer_on_surface(scene, 0.0, 0.0, 0.3, 3.0);
  renderer.set_indenter([&](double t) {
    return mcscan::sim::Indenter::from_probe(mcscan::ultrasound::LinearProbe{}, scene.cam_from_surface(t).inverse() * cam_from_transducer);
  });
  renderer.set_simd(state.range(0) != 0);
  cv::Mat l;
  renderer.render_left(0.0, l);
  double t = 1.0;
  for (auto _ : state) {
    renderer.render_left(t, l);
    t += 1.0;
    benchmark::DoNotOptimize(l.data);
  }
  state.SetLabel(state.range(0) ? "kernel" : "scalar");
}
BENCHMARK(BM_RenderLeftFramePressed)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();

// The probe (array across the image rows) on the centre of the phantom, drawn into the left eye
// (a close view: the probe covers a third of the image). Arg: threads.
void BM_ProbeOverlayDraw(benchmark::State& state) {
  cv::setNumThreads(1);
  const mcscan::sim::Scene scene(scene_options(0));
  const auto calib = mcscan::sim::make_endoscope_calibration({});
  mcscan::sim::StereoRenderer renderer(scene, calib);
  mcscan::tracking::MarkerPattern pattern;  // datasets/markers/probe_dots.yaml
  pattern.rows = 5;
  pattern.cols = 3;
  pattern.kind = mcscan::tracking::GridKind::Asymmetric;
  pattern.spacing_mm = 2.5;
  pattern.dot_diameter_mm = 1.8;
  const mcscan::ultrasound::LinearProbe probe;
  mcscan::sim::ProbeOverlay overlay(calib, pattern, probe);
  overlay.set_threads(static_cast<int>(state.range(0)));
  overlay.set_pose(scene.cam_from_surface_ref() * mcscan::sim::transducer_on_surface(scene, 0.0, 0.0, 0.3, 0.5));
  overlay.set_visible(true);
  cv::Mat l;
  renderer.render_left(0.0, l);
  cv::Mat image;
  for (auto _ : state) {
    l.copyTo(image);
    overlay.draw(0, image, renderer.depth(0));
    benchmark::DoNotOptimize(image.data);
  }
}
BENCHMARK(BM_ProbeOverlayDraw)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
