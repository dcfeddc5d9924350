// Cycles in the data (issue 13): period candidates that cannot lock onto drift, cycle counting
// and per-cycle variability.
#include <random>

#include "mcscan/motion/breathing_model.h"
#include "mcscan/motion/cycles.h"
#include "mcscan/motion/spectrum.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/pca.h"
#include "mcscan/motion/trace.h"
#include "mcscan_test.h"

using namespace mcscan::motion;

namespace {
// Breathing at 10 Hz, period tau_s, on a slow drift (a ramp plus a 90 s wander of 3x the amplitude).
void drifting(double tau_s, double seconds, double drift_mm, std::vector<double>& t, std::vector<double>& z) {
  BreathingModel m;
  m.tau_frames = tau_s * 10, m.b_mm = 4, m.phi_rad = 0.4, m.n = 2, m.fps = 10;
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0, 0.05);
  for (int i = 0; i < seconds * 10; ++i) {
    t.push_back(i);
    z.push_back(m.at_frame(i) + drift_mm * (std::sin(2 * M_PI * i / 900.0) + i / 600.0) + g(rng));
  }
}
}  // namespace

TEST(Cycles, PeriodCandidatesDoNotLockOntoDrift) {
  for (double tau_s : {3.0, 6.0, 9.0}) {
    std::vector<double> t, z;
    drifting(tau_s, 120, 12.0, t, z);
    const auto c = period_candidates(t, z, 15, 150);
    ASSERT_FALSE(c.empty());
    EXPECT_NEAR(c.front(), tau_s * 10, 0.05 * tau_s * 10) << "tau " << tau_s;
    const CycleStats s = detect_cycles(t, z, c.front());
    EXPECT_NEAR(s.period_median_frames, tau_s * 10, 0.05 * tau_s * 10);
    EXPECT_NEAR(s.cycles, 120 / tau_s, 1.5);
    EXPECT_LT(s.period_cv(), 0.05);
    EXPECT_NEAR(s.amplitude_mean_mm, 4.0, 0.5);
  }
}

TEST(Cycles, PureDriftHasNoCandidate) {
  std::vector<double> t, z;
  for (int i = 0; i < 1200; ++i) {
    t.push_back(i);
    z.push_back(5 * std::sin(2 * M_PI * i / 3000.0) + 0.002 * i);
  }
  EXPECT_TRUE(period_candidates(t, z, 15, 150).empty());
}

TEST(Cycles, CountsTheCyclesTheDataShows) {
  BreathingModel m;
  m.tau_frames = 50, m.b_mm = 3, m.n = 3;
  for (double phi : {0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0}) {
    m.phi_rad = phi;
    std::vector<double> t, z;
    for (int i = 0; i < 72; ++i) t.push_back(i), z.push_back(m.at_frame(i));  // 1.44 cycles
    EXPECT_LE(detect_cycles(t, z, 0).cycles, 2) << phi;
    for (int i = 72; i < 200; ++i) t.push_back(i), z.push_back(m.at_frame(i));  // 4 cycles
    const CycleStats s = detect_cycles(t, z, 0);
    EXPECT_GE(s.cycles, 3) << phi;
    EXPECT_LE(s.cycles, 4) << phi;
    EXPECT_NEAR(s.period_median_frames, 50, 1.0);
  }
}

TEST(Cycles, RealTracesPerCycleVariability) {
  for (const char* f : {"201205101522-LAC-1-N-138-6.csv", "201205181211-UAC-1-N-320-6.csv"}) {
    const DisplacementTrace tr = read_trace(mcscan::test::shared(std::string("data/breathing/") + f).string());
    const PcaResult p = principal_motion(tr.d_mm);
    const auto tf = tr.t_frames();
    const auto c = period_candidates(tf, p.projection_mm, 1.5 * tr.fps, 15 * tr.fps);
    ASSERT_FALSE(c.empty()) << f;
    const CycleStats s = detect_cycles(tf, p.projection_mm, c.front());
    std::cout << f << ": " << s.cycles << " cycles, period " << s.period_mean_frames / tr.fps << " +- "
              << s.period_std_frames / tr.fps << " s (" << s.period_min_frames / tr.fps << "-"
              << s.period_max_frames / tr.fps << "), amplitude " << s.amplitude_mean_mm << " +- " << s.amplitude_std_mm
              << " mm; candidates";
    for (double v : c) std::cout << " " << v / tr.fps;
    std::cout << " s\n";
    // A person: 2-10 s breaths with real variation, and the first candidate is the cycle period.
    EXPECT_NEAR(c.front(), s.period_median_frames, 0.1 * s.period_median_frames);
    EXPECT_GT(s.cycles, 10);
    EXPECT_GT(s.period_cv(), 0.02);
    EXPECT_GT(s.amplitude_cv(), 0.02);
  }
}

// The FFT periodogram and autocorrelation (issue 15: linear-time period search) equal the direct
// sums on a real trace, and find the period of a known series.
TEST(Cycles, FftSpectrumAndAutocorrelationEqualTheDirectSums) {
  const DisplacementTrace tr =
      read_trace(mcscan::test::shared("data/breathing/201205101522-LAC-1-N-138-6.csv").string());
  const PcaResult p = principal_motion(tr.d_mm);
  double step = 0;
  const std::vector<double> u = resample_uniform(tr.t_frames(), remove_linear_trend(tr.t_frames(), p.projection_mm), step);
  ASSERT_GT(u.size(), 1000u);
  EXPECT_NEAR(step, 1.0, 0.2);  // ~10 Hz samples, frames at the trace's fps
  const PowerSpectrum ps = power_spectrum(u, step, 15 * tr.fps);
  EXPECT_GE(ps.m, static_cast<int>(8 * u.size()));
  const std::vector<double> r = ps.autocorrelation(200);
  ASSERT_EQ(r.size(), 201u);
  for (std::size_t L : {0u, 1u, 17u, 60u, 200u}) {
    double s = 0;
    for (std::size_t i = 0; i + L < u.size(); ++i) s += u[i] * u[i + L];
    EXPECT_NEAR(r[L], s, 1e-9 * r[0]) << "lag " << L;
  }
  for (int k : {1, 100, 777, ps.m / 2 - 1}) {
    double re = 0, im = 0;
    for (std::size_t i = 0; i < u.size(); ++i) {
      re += u[i] * std::cos(2 * M_PI * k * static_cast<double>(i) / ps.m);
      im -= u[i] * std::sin(2 * M_PI * k * static_cast<double>(i) / ps.m);
    }
    EXPECT_NEAR(ps.power[static_cast<std::size_t>(k)], re * re + im * im, 1e-10 * r[0] * static_cast<double>(u.size()))
        << "bin " << k;  // |U_k|^2 <= n sum u^2
  }
  // A 4.3 s period (43 frames at 10 Hz) on drift and noise, unevenly sampled.
  std::vector<double> t, z;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> jitter(-0.2, 0.2);
  for (int i = 0; i < 3000; ++i) {
    t.push_back(i + jitter(rng));
    z.push_back(3 * std::sin(2 * M_PI * t.back() / 43.0) + 0.001 * i + 0.2 * jitter(rng));
  }
  EXPECT_NEAR(mcscan::motion::dominant_period_frames(t, z, 15, 150), 43.0, 0.2);
}
