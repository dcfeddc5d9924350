// Per-frame motion estimation (§2.1) at 720x576, one thread: the ROI pipeline of
// mcscan::motion::MotionEstimator against the naive port (full-frame rectification, full-frame
// Farneback forward and backward, full-frame SGBM every frame), on the same rendered frames of a
// breathing textured plane. Prints both frame rates and the ratio at the end.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstdio>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/video/tracking.hpp>

#include "../tests/motion/synthetic_stereo.h"
#include "mcscan/motion/breathing_model.h"
#include "mcscan/motion/motion_estimator.h"

namespace {

struct Frames {
  mcscan::test::PlaneScene scene;
  std::vector<cv::Mat> left, right;
  std::vector<Eigen::Vector3d> truth;
  Frames() {
    const auto model = mcscan::motion::paper_profile(1);  // tau 75 frames, b 3 mm
    const Eigen::Vector3d dir = Eigen::Vector3d(0.3, 0.2, 1.0).normalized();
    for (int i = 0; i < 40; ++i) {
      const Eigen::Vector3d s = dir * (model.at_frame(2 * i) - model.at_frame(0));
      cv::Mat l, r;
      scene.render(s, l, r);
      left.push_back(l);
      right.push_back(r);
      truth.push_back(s);
    }
  }
};
const Frames& frames() {
  static const Frames f;
  return f;
}

double g_roi_fps = 0, g_naive_fps = 0, g_roi_err = 0, g_naive_err = 0, g_roi_cpu_fps = 0, g_naive_cpu_fps = 0;

void BM_RoiPipeline(benchmark::State& state) {
  cv::setNumThreads(1);
  const Frames& f = frames();
  mcscan::motion::MotionEstimator est(f.scene.calibration());
  est.set_reference(f.left[0], f.right[0]);
  std::size_t i = 0, n = 0;
  double err = 0;
  for (auto _ : state) {
    const std::size_t k = i++ % f.left.size();
    const auto m = est.estimate(f.left[k], f.right[k]);
    benchmark::DoNotOptimize(m.d_mm);
    if (m.valid) err = std::max(err, (m.d_mm - f.truth[k]).norm());
    ++n;
  }
  state.counters["fps"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
  state.counters["max_err_mm"] = err;
  state.counters["grid_points"] = static_cast<double>(est.grid().size());
  g_roi_err = err;
}

// The naive port: everything over the full frame, every frame.
struct Naive {
  cv::Mat m1l, m2l, m1r, m2r, Q, ref, ref_disp;
  cv::Ptr<cv::StereoSGBM> sgbm = cv::StereoSGBM::create(0, 128, 5, 8 * 25, 32 * 25, 1, 0, 10, 50, 2, cv::StereoSGBM::MODE_SGBM_3WAY);
  std::vector<cv::Point2f> grid;
  std::vector<cv::Vec3f> p0;
  double f = 0, B = 0, cx = 0, cy = 0;
  explicit Naive(const mcscan::io::StereoCalibration& c, const cv::Mat& l, const cv::Mat& r, const cv::Rect& roi) {
    cv::Mat R1, R2, P1, P2;
    cv::stereoRectify(c.M1, c.D1, c.M2, c.D2, c.image_size, c.R, c.T, R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, 0);
    cv::initUndistortRectifyMap(c.M1, c.D1, R1, P1, c.image_size, CV_16SC2, m1l, m2l);
    cv::initUndistortRectifyMap(c.M2, c.D2, R2, P2, c.image_size, CV_16SC2, m1r, m2r);
    f = P1.at<double>(0, 0);
    cx = P1.at<double>(0, 2);
    cy = P1.at<double>(1, 2);
    B = std::abs(P2.at<double>(0, 3)) / f;
    cv::Mat rr;
    cv::remap(l, ref, m1l, m2l, cv::INTER_LINEAR);
    cv::remap(r, rr, m1r, m2r, cv::INTER_LINEAR);
    cv::Mat d16;
    sgbm->compute(ref, rr, d16);
    for (int y = roi.y + 3; y < roi.y + roi.height; y += 6)
      for (int x = roi.x + 3; x < roi.x + roi.width; x += 6) {
        grid.emplace_back(float(x), float(y));
        p0.push_back(point(x, y, d16.at<short>(y, x) / 16.0f));
      }
  }
  cv::Vec3f point(float x, float y, float d) const {
    if (!(d > 0)) return {NAN, NAN, NAN};
    const float Z = float(f * B / d);
    return {float((x - cx) * Z / f), float((y - cy) * Z / f), Z};
  }
  Eigen::Vector3d estimate(const cv::Mat& l, const cv::Mat& r) {
    cv::Mat cl, cr, ff, fb, d16;
    cv::remap(l, cl, m1l, m2l, cv::INTER_LINEAR);
    cv::remap(r, cr, m1r, m2r, cv::INTER_LINEAR);
    cv::calcOpticalFlowFarneback(ref, cl, ff, 0.5, 3, 15, 3, 5, 1.1, 0);
    cv::calcOpticalFlowFarneback(cl, ref, fb, 0.5, 3, 15, 3, 5, 1.1, 0);
    sgbm->compute(cl, cr, d16);
    std::vector<double> dx, dy, dz;
    for (std::size_t i = 0; i < grid.size(); ++i) {
      const cv::Point2f q = grid[i];
      const cv::Point2f pt = q + ff.at<cv::Point2f>(int(q.y), int(q.x));
      const int xi = cvRound(pt.x), yi = cvRound(pt.y);
      if (xi < 0 || yi < 0 || xi >= l.cols || yi >= l.rows) continue;
      const cv::Point2f back = pt + fb.at<cv::Point2f>(yi, xi) - q;
      if (back.dot(back) > 0.25f || std::isnan(p0[i][0])) continue;
      const cv::Vec3f p = point(pt.x, pt.y, d16.at<short>(yi, xi) / 16.0f);
      if (std::isnan(p[0])) continue;
      dx.push_back(p[0] - p0[i][0]);
      dy.push_back(p[1] - p0[i][1]);
      dz.push_back(p[2] - p0[i][2]);
    }
    auto med = [](std::vector<double>& v) {
      if (v.empty()) return double(NAN);
      std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
      return v[v.size() / 2];
    };
    return {med(dx), med(dy), med(dz)};
  }
};

void BM_NaivePort(benchmark::State& state) {
  cv::setNumThreads(1);
  const Frames& f = frames();
  mcscan::motion::MotionEstimator est(f.scene.calibration());
  est.set_reference(f.left[0], f.right[0]);
  Naive naive(f.scene.calibration(), f.left[0], f.right[0], est.roi_rectified());
  std::size_t i = 0, n = 0;
  double err = 0;
  for (auto _ : state) {
    const std::size_t k = i++ % f.left.size();
    const Eigen::Vector3d d = naive.estimate(f.left[k], f.right[k]);
    benchmark::DoNotOptimize(d);
    if (d.allFinite()) err = std::max(err, (d - f.truth[k]).norm());
    i += 4;  // spread the few iterations over the breathing cycle
    ++n;
  }
  state.counters["fps"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
  state.counters["max_err_mm"] = err;
  g_naive_err = err;
}

class RateCapture : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const auto& r : runs) {
      const double fps = r.iterations / (r.real_accumulated_time > 0 ? r.real_accumulated_time : 1);
      const double cpu = r.iterations / (r.cpu_accumulated_time > 0 ? r.cpu_accumulated_time : 1);
      if (r.benchmark_name().find("RoiPipeline") != std::string::npos) { g_roi_fps = fps; g_roi_cpu_fps = cpu; }
      if (r.benchmark_name().find("NaivePort") != std::string::npos) { g_naive_fps = fps; g_naive_cpu_fps = cpu; }
    }
    ConsoleReporter::ReportRuns(runs);
  }
};

}  // namespace

BENCHMARK(BM_RoiPipeline)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2.0);
BENCHMARK(BM_NaivePort)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(8);

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  frames();  // render outside the timing
  RateCapture rep;
  benchmark::RunSpecifiedBenchmarks(&rep);
  benchmark::Shutdown();
  if (g_roi_fps > 0 && g_naive_fps > 0) {
    std::printf("\nmotion estimation 720x576, 1 thread (forward-backward check on):\n");
    std::printf("  ROI pipeline: %.1f frames/s of CPU time, %.1f frames/s wall clock (max error %.3f mm)\n", g_roi_cpu_fps,
                g_roi_fps, g_roi_err);
    std::printf("  naive port:   %.1f frames/s of CPU time, %.1f frames/s wall clock (max error %.3f mm)\n", g_naive_cpu_fps,
                g_naive_fps, g_naive_err);
    std::printf("  speed-up:     %.1fx (CPU time), %.1fx (wall clock)\n", g_roi_cpu_fps / g_naive_cpu_fps, g_roi_fps / g_naive_fps);
    std::printf("  (wall clock < CPU rate means the machine was shared: the process got less than one core)\n");
  }
  return 0;
}

namespace {
void BM_PartFarneback(benchmark::State& state) {
  cv::setNumThreads(1);
  const Frames& f = frames();
  const int levels = static_cast<int>(state.range(0)), iters = static_cast<int>(state.range(1));
  const int win = static_cast<int>(state.range(2));
  cv::Mat a = f.left[0](cv::Rect(230, 176, 176, 147)).clone(), b = f.left[5](cv::Rect(230, 176, 176, 147)).clone(), flow;
  for (auto _ : state) cv::calcOpticalFlowFarneback(a, b, flow, 0.5, levels, win, iters, 5, 1.1, 0);
}
BENCHMARK(BM_PartFarneback)->Args({3, 3, 15})->Args({3, 2, 15})->Args({3, 1, 15})->Args({2, 3, 15})->Args({3, 3, 9})->Args({1, 3, 15})->Unit(benchmark::kMillisecond);
void BM_PartSgbm(benchmark::State& state) {
  cv::setNumThreads(1);
  const Frames& f = frames();
  const int nd = static_cast<int>(state.range(0));
  auto s = cv::StereoSGBM::create(32, nd, 5, 200, 800, 1, 0, 10, 50, 2, cv::StereoSGBM::MODE_SGBM_3WAY);
  cv::Rect band(270 - nd - 40, 210, 180 + nd + 40, 150);
  cv::Mat a = f.left[0](band).clone(), b = f.right[0](band).clone(), d;
  for (auto _ : state) s->compute(a, b, d);
}
BENCHMARK(BM_PartSgbm)->Arg(16)->Arg(32)->Arg(128)->Unit(benchmark::kMillisecond);
}  // namespace
