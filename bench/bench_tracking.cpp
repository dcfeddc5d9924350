// Marker tracking throughput at the endoscope's 720x576, one thread (target >= 200 Hz).
//   build-X/bin/bench_tracking --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "mcscan/tracking/marker.h"

using namespace mcscan;
using namespace mcscan::tracking;

namespace {

CameraIntrinsics intrinsics() {
  CameraIntrinsics c;
  c.K = (cv::Mat_<double>(3, 3) << 780.0, 0.0, 362.0, 0.0, 780.0, 284.0, 0.0, 0.0, 1.0);
  c.D = (cv::Mat_<double>(1, 5) << -0.12, 0.05, 0.0, 0.0, 0.0);
  return c;
}

MarkerPattern probe_pattern() {  // datasets/markers/probe_dots.yaml
  MarkerPattern p;
  p.rows = 5;
  p.cols = 3;
  p.kind = GridKind::Asymmetric;
  p.spacing_mm = 2.5;
  p.dot_diameter_mm = 1.8;
  return p;
}

cv::Mat tissue(unsigned seed) {
  cv::Mat noise(576 / 8, 720 / 8, CV_32F);
  cv::RNG rng(seed);
  rng.fill(noise, cv::RNG::UNIFORM, 0.0, 1.0);
  cv::Mat big, out;
  cv::resize(noise, big, cv::Size(720, 576), 0, 0, cv::INTER_CUBIC);
  cv::GaussianBlur(big, big, cv::Size(0, 0), 3.0);
  big.convertTo(out, CV_8U, 90.0, 90.0);
  return out;
}

// 25 frames of a marker moving on a breathing-like path, BGR 720x576.
std::vector<cv::Mat> sequence() {
  std::vector<cv::Mat> frames;
  const cv::Mat bg = tissue(11);
  for (int k = 0; k < 25; ++k) {
    const double s = std::sin(2.0 * M_PI * k / 25.0);
    const auto pose = geometry::make_isometry(Eigen::Vector3d(M_PI + 0.2, 0.1, 0.0),
                                              Eigen::Vector3d(3.0 * s, 4.0 * s, 90.0 + 2.0 * s));
    cv::Mat im = bg.clone();
    draw_marker(im, probe_pattern(), intrinsics(), pose);
    cv::Mat bgr;
    cv::cvtColor(im, bgr, cv::COLOR_GRAY2BGR);
    frames.push_back(bgr);
  }
  return frames;
}

TrackerOptions options(bool roi) {
  TrackerOptions o;
  o.pattern = probe_pattern();
  o.use_roi = roi;
  return o;
}

void run(benchmark::State& state, bool roi) {
  const auto frames = sequence();
  MarkerTracker tracker(options(roi), intrinsics());
  size_t k = 0, found = 0, n = 0;
  double rms = 0.0;
  for (auto _ : state) {
    const MarkerDetection d = tracker.track(frames[k]);
    benchmark::DoNotOptimize(d.cam_from_marker);
    found += d.found ? 1 : 0;
    rms += d.reprojection_rms_px;
    ++n;
    k = (k + 1) % frames.size();
  }
  if (found != n) state.SkipWithError("marker lost in the benchmark sequence");
  state.counters["Hz"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
  state.counters["rms_px"] = rms / static_cast<double>(std::max<size_t>(n, 1));
}

}  // namespace

// Steady-state tracking: ROI around the previous detection (the operating mode).
static void BM_TrackMarker_720x576_Roi(benchmark::State& state) { run(state, true); }
BENCHMARK(BM_TrackMarker_720x576_Roi)->Unit(benchmark::kMillisecond);

// Full-image search every frame (first frame / after a loss).
static void BM_TrackMarker_720x576_FullImage(benchmark::State& state) { run(state, false); }
BENCHMARK(BM_TrackMarker_720x576_FullImage)->Unit(benchmark::kMillisecond);

// Marker out of view (tissue only): the cost of a "not found" frame.
static void BM_TrackMarker_720x576_NotFound(benchmark::State& state) {
  cv::Mat bgr;
  cv::cvtColor(tissue(12), bgr, cv::COLOR_GRAY2BGR);
  MarkerTracker tracker(options(true), intrinsics());
  size_t n = 0;
  for (auto _ : state) {
    const MarkerDetection d = tracker.track(bgr);
    benchmark::DoNotOptimize(d.found);
    if (d.found) state.SkipWithError("found a marker in a tissue-only image");
    ++n;
  }
  state.counters["Hz"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_TrackMarker_720x576_NotFound)->Unit(benchmark::kMillisecond);

BENCHMARK_MAIN();
