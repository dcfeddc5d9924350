// Marker tracking throughput at the endoscope's 720x576, one thread (target >= 200 Hz).
//   build-X/bin/bench_tracking --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <cmath>
#include <stdexcept>
#include <vector>

#include <cstdlib>
#include <filesystem>
#include <optional>

#include "mcscan/core/data_path.h"
#include "mcscan/control/safety.h"
#include "mcscan/control/visual_servo.h"
#include "mcscan/sim/psm.h"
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

// One whole control cycle as in `mcscan live` (stereo frame in -> command out): track the marker
// (ROI), Eq. (2)-(4), the safety filter and the PSM's servo_cp (DLS inverse kinematics).
static void BM_ControlCycle_720x576(benchmark::State& state) {
  const auto kin = sim::load_psm_kinematics(data_path("dvrk/PSM.json"), data_path("dvrk/LARGE_NEEDLE_DRIVER_400006.json"));
  Eigen::VectorXd q0(6);
  q0 << 0.1, -0.15, 120.0, 0.0, 0.1, 0.0;
  sim::SimulatedPsm arm(kin, sim::SimulatedPsmOptions{}, q0);
  const auto frames = sequence();
  MarkerTracker tracker(options(true), intrinsics());
  control::CompensationModel model;
  model.model = motion::paper_profile(3);
  model.direction_cam = Eigen::Vector3d(0.3, 0.8, 0.5).normalized();
  control::ServoOptions so;
  so.ee_from_marker = geometry::make_isometry(Eigen::Vector3d(0.1, 0.2, 0.3), Eigen::Vector3d(5, 0, 12));
  const control::VisualServo servo(so, model);
  control::SafetyFilter safety(control::SafetyOptions{});
  size_t k = 0;
  int sent = 0;
  for (auto _ : state) {
    const MarkerDetection d = tracker.track(frames[k]);
    control::ServoInput in;
    in.base_from_ee = arm.measured_cp();
    in.cam_from_marker = d.cam_from_marker;
    // A goal 1 mm from the detection: a realistic small step for the IK.
    in.cam_from_marker_goal = geometry::make_translation(Eigen::Vector3d(0.5, 0.5, 0.5)) * d.cam_from_marker;
    in.t_frames = static_cast<double>(k);
    const control::ServoOutput out = servo.compute(in);
    control::SafetyInput si;
    si.base_from_ee_goal = out.base_from_ee_goal;
    si.base_from_ee = in.base_from_ee;
    si.now_s = si.measurement_time_s = 0.04 * static_cast<double>(k);
    si.marker_found = d.found;
    const control::SafetyDecision dec = safety.filter(si);
    if (dec.send) sent += arm.servo_cp(dec.command).accepted ? 1 : 0;
    k = (k + 1) % frames.size();
  }
  state.counters["accepted"] = static_cast<double>(sent) / static_cast<double>(std::max<benchmark::IterationCount>(state.iterations(), 1));
  state.counters["Hz"] = benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_ControlCycle_720x576)->Unit(benchmark::kMillisecond);

BENCHMARK_MAIN();
