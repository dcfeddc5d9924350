#include <cstdlib>
#include <opencv2/core.hpp>
#include <fstream>
#include <iostream>
#include <random>
#include <set>
#include <string>

#include "mcscan/core/error.h"
#include "mcscan/motion/breathing_model.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/online_update.h"
#include <opencv2/calib3d.hpp>
#include "mcscan/motion/pca.h"
#include "mcscan/motion/trace.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::motion;

namespace {

struct Synth {
  std::vector<double> t;
  std::vector<Eigen::Vector3d> d;
};

Synth synth(const BreathingModel& m, const Eigen::Vector3d& dir, int frames, double noise_mm, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0.0, noise_mm);
  Synth s;
  const double z_ref = m.at_frame(0);
  for (int i = 0; i < frames; ++i) {
    s.t.push_back(i);
    s.d.push_back(dir * (m.at_frame(i) - z_ref) + Eigen::Vector3d(g(rng), g(rng), g(rng)));
  }
  return s;
}

BreathingModel truth(double tau = 125, double b = 3, double phi = 0.7, int n = 3) {
  BreathingModel m;
  m.tau_frames = tau;
  m.b_mm = b;
  m.phi_rad = phi;
  m.n = n;
  m.z0_mm = 2.0;
  return m;
}

// The dominant period of a uniformly resampled series by an FFT (independent of the library's).
double fft_period_s(const DisplacementTrace& tr, const std::vector<double>& z) {
  const double dt = 1.0 / tr.fps;
  const double T = tr.t_s.back() - tr.t_s.front();
  const int N = static_cast<int>(T / dt);
  std::vector<double> u(N);
  std::size_t j = 0;
  double mean = 0;
  for (int i = 0; i < N; ++i) {
    const double t = tr.t_s.front() + i * dt;
    while (j + 2 < tr.t_s.size() && tr.t_s[j + 1] < t) ++j;
    const double a = (t - tr.t_s[j]) / (tr.t_s[j + 1] - tr.t_s[j]);
    u[i] = (1 - a) * z[j] + a * z[j + 1];
    mean += u[i];
  }
  mean /= N;
  const int P = cv::getOptimalDFTSize(8 * N);
  cv::Mat in = cv::Mat::zeros(1, P, CV_64F), out;
  for (int i = 0; i < N; ++i) in.at<double>(0, i) = u[i] - mean;
  cv::dft(in, out, cv::DFT_COMPLEX_OUTPUT);
  double best = -1;
  int bi = 0;
  for (int k = 1; k < P / 2; ++k) {
    const double f = k / (P * dt);
    if (f < 1.0 / 20.0 || f > 1.5) continue;  // breathing: 0.67 .. 20 s
    const auto c = out.at<cv::Vec2d>(0, k);
    const double p = c[0] * c[0] + c[1] * c[1];
    if (p > best) { best = p; bi = k; }
  }
  return P * dt / bi;
}

}  // namespace

TEST(Pca, RecoversDirectionAndExplainedVariance) {
  const Eigen::Vector3d dir = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  const auto s = synth(truth(), dir, 300, 0.02, 1);
  const PcaResult p = principal_motion(s.d);
  EXPECT_NEAR(std::abs(p.direction_cam.dot(dir)), 1.0, 1e-4);
  EXPECT_NEAR(p.direction_cam.norm(), 1.0, 1e-12);
  EXPECT_GT(p.explained_variance, 0.99);
  EXPECT_GE(p.eigenvalues_mm2[0], p.eigenvalues_mm2[1]);
  EXPECT_GE(p.eigenvalues_mm2[1], p.eigenvalues_mm2[2]);
  ASSERT_EQ(p.projection_mm.size(), s.d.size());
  EXPECT_DOUBLE_EQ(p.projection_mm[0], p.direction_cam.dot(s.d[0]));
}

TEST(Pca, RejectsTooFewSamples) {
  EXPECT_THROW(principal_motion({Eigen::Vector3d::Zero()}), InvalidArgument);
}

TEST(Fit, RecoversAllFourParametersFromDataAlone) {
  const BreathingModel m = truth(125, 3, 0.7);
  const Eigen::Vector3d dir = Eigen::Vector3d(0.2, 0.1, -1).normalized();
  const auto s = synth(m, dir, 300, 0.03, 2);  // 12 s at 25 fps, 2.4 cycles
  const MotionFit f = fit_motion(s.t, s.d, 25.0);
  ASSERT_TRUE(f.fit.converged) << f.fit.message;
  EXPECT_NEAR(f.fit.model.tau_frames, 125, 0.3);
  EXPECT_NEAR(f.fit.model.b_mm, 3, 0.05);
  EXPECT_NEAR(f.fit.model.phi_rad, 0.7, 0.02);
  // b > 0 with the direction pointing so that inhale is z0 - b: the sign ambiguity is resolved.
  EXPECT_GT(f.pca.direction_cam.dot(dir), 0.99);
  EXPECT_NEAR(f.fit.model.z0_mm, m.z0_mm - m.at_frame(0), 0.05);
  EXPECT_LT(f.fit.rms_residual_mm, 0.05);
  EXPECT_GT(f.fit.r_squared, 0.99);
  EXPECT_FALSE(f.fit.poor_fit);
  // Standard errors exist and are consistent with the actual error.
  EXPECT_GT(f.fit.std_error.tau_frames, 0);
  EXPECT_LT(f.fit.std_error.tau_frames, 0.3);
  EXPECT_GT(f.fit.std_error.b_mm, 0);
  EXPECT_LT(f.fit.std_error.b_mm, 0.05);
  EXPECT_NEAR(f.fit.model.tau_s(), 5.0, 0.02);
}

TEST(Fit, SignAmbiguityGivesPositiveAmplitudeForBothDirections) {
  const BreathingModel m = truth(75, 5, 2.0);
  for (double sgn : {1.0, -1.0}) {
    const auto s = synth(m, sgn * Eigen::Vector3d::UnitX(), 400, 0.02, 3);
    const MotionFit f = fit_motion(s.t, s.d, 25.0);
    ASSERT_TRUE(f.fit.converged) << f.fit.message;
    EXPECT_GT(f.fit.model.b_mm, 4.9);
    EXPECT_GT(f.pca.direction_cam.x() * sgn, 0.99) << "direction must follow the inhale sign";
    EXPECT_NEAR(f.fit.model.tau_frames, 75, 0.2);
  }
}

// The two signs are fitted on two threads when the thread budget allows: the same fit as one
// thread, bit for bit (MCSCAN_THREADS chooses the budget).
TEST(Fit, TwoThreadsGiveTheSameFitAsOne) {
  const char* had = std::getenv("MCSCAN_THREADS");
  const std::string saved = had ? had : "";
  const auto s = synth(truth(110, 4, 1.2), Eigen::Vector3d(0.3, -0.5, 0.8).normalized(), 300, 0.03, 5);
  setenv("MCSCAN_THREADS", "1", 1);
  const MotionFit one = fit_motion(s.t, s.d, 25.0);
  setenv("MCSCAN_THREADS", "2", 1);
  const MotionFit two = fit_motion(s.t, s.d, 25.0);
  if (had) setenv("MCSCAN_THREADS", saved.c_str(), 1);
  else unsetenv("MCSCAN_THREADS");
  ASSERT_TRUE(one.fit.converged) << one.fit.message;
  EXPECT_EQ(one.fit.model.tau_frames, two.fit.model.tau_frames);
  EXPECT_EQ(one.fit.model.b_mm, two.fit.model.b_mm);
  EXPECT_EQ(one.fit.model.phi_rad, two.fit.model.phi_rad);
  EXPECT_EQ(one.fit.model.z0_mm, two.fit.model.z0_mm);
  EXPECT_EQ(one.fit.model.n, two.fit.model.n);
  EXPECT_EQ(one.fit.bic, two.fit.bic);
  EXPECT_EQ(one.pca.direction_cam, two.pca.direction_cam);
}

TEST(Fit, AutomaticNPicksTheTrueAsymmetry) {
  for (int n : {1, 2, 4}) {
    const auto s = synth(truth(100, 4, 1.2, n), Eigen::Vector3d::UnitY(), 400, 0.02, 4 + n);
    FitSettings st;
    st.n = 0;
    const MotionFit f = fit_motion(s.t, s.d, 25.0, st);
    ASSERT_TRUE(f.fit.converged) << f.fit.message;
    EXPECT_EQ(f.fit.model.n, n);
    EXPECT_EQ(f.fit.rms_by_n.size(), 4u);
    EXPECT_NEAR(f.fit.model.tau_frames, 100, 0.3);
  }
}

TEST(Fit, FewerThanTwoCyclesIsNotConverged) {
  const auto s = synth(truth(125, 3, 0.3), Eigen::Vector3d::UnitZ(), 180, 0.02, 9);  // 1.44 cycles
  const MotionFit f = fit_motion(s.t, s.d, 25.0);
  EXPECT_FALSE(f.fit.converged);
  EXPECT_THAT(f.fit.message, ::testing::HasSubstr("cycles"));
}

TEST(Fit, NoMotionIsNotConverged) {
  const auto s = synth(truth(125, 0.0, 0.3), Eigen::Vector3d::UnitZ(), 300, 0.005, 10);
  const MotionFit f = fit_motion(s.t, s.d, 25.0);
  EXPECT_FALSE(f.fit.converged);
  EXPECT_THAT(f.fit.message, ::testing::HasSubstr("no motion"));
}

TEST(Fit, PureNoiseIsNotConverged) {
  const auto s = synth(truth(125, 0.0, 0.3), Eigen::Vector3d::UnitZ(), 300, 1.0, 11);
  const MotionFit f = fit_motion(s.t, s.d, 25.0);
  EXPECT_FALSE(f.fit.converged) << "R^2 " << f.fit.r_squared;
  std::cout << "noise: R^2 " << f.fit.r_squared << " " << f.fit.message << "\n";
}

TEST(Fit, SettingsValidateNamesField) {
  FitSettings s;
  s.n = 9;
  try {
    s.validate();
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "n");
  }
  EXPECT_THROW(fit_breathing({0, 1}, {0, 1, 2}, 25), InvalidArgument);
}

TEST(Trace, ReadsCsvAndRejectsBadInput) {
  test::TempDir dir;
  {
    std::ofstream f(dir / "a.csv");
    f << "t,x,y,z\n";
    for (int i = 0; i < 20; ++i) f << i * 0.04 << "," << 1 + i << ",2,3\n";
  }
  const auto tr = read_trace((dir / "a.csv").string());
  ASSERT_EQ(tr.d_mm.size(), 20u);
  EXPECT_NEAR(tr.fps, 25.0, 1e-6);
  EXPECT_NEAR(tr.d_mm[5].x(), 5.0, 1e-12);  // displacement from the first sample
  {
    std::ofstream f(dir / "bad.csv");
    f << "t,x,y,z\n0,1,2,3\n0.04,1,zz,3\n";
  }
  try {
    read_trace((dir / "bad.csv").string());
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("line 3"));
  }
  {
    std::ofstream f(dir / "back.csv");
    for (int i = 0; i < 20; ++i) f << (i == 10 ? 0.0 : i * 0.04) << ",1,2,3\n";
  }
  EXPECT_THROW(read_trace((dir / "back.csv").string()), FileError);
  EXPECT_THROW(read_trace((dir / "missing.csv").string()), FileError);
  {  // issue 15: times x 1e300 fitted tau = 5e300 s with exit 0
    std::ofstream f(dir / "huge.csv");
    f << "t,x,y,z\n";
    for (int i = 0; i < 20; ++i) f << i * 0.04e300 << "," << 1 + i << ",2,3\n";
  }
  try {
    read_trace((dir / "huge.csv").string());
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("sampling rate"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("huge.csv"));
  }
}

TEST(Trace, ColumnsByHeaderNameAsInTheSimulatorsGroundTruth) {
  // `simulate recording` writes ground_truth.csv as frame,t_s,dx_mm,dy_mm,dz_mm.
  test::TempDir dir;
  {
    std::ofstream f(dir / "gt.csv");
    f << "frame,t_s,dx_mm,dy_mm,dz_mm\n";
    for (int i = 0; i < 30; ++i) f << i << "," << i * 0.04 << "," << 0.5 * i << ",-1," << 2 + 0.1 * i << "\n";
  }
  const auto tr = read_trace((dir / "gt.csv").string());
  ASSERT_EQ(tr.d_mm.size(), 30u);
  EXPECT_NEAR(tr.fps, 25.0, 1e-6);
  EXPECT_NEAR(tr.d_mm[10].x(), 5.0, 1e-12);
  EXPECT_NEAR(tr.d_mm[10].y(), 0.0, 1e-12);
  EXPECT_NEAR(tr.d_mm[10].z(), 1.0, 1e-12);
  {
    std::ofstream f(dir / "noz.csv");
    f << "frame,t_s,dx_mm,dy_mm,speed\n0,0,0,0,0\n";
  }
  try {
    read_trace((dir / "noz.csv").string());
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("no columns t"));
  }
}

// ---- issue 13: robust learning ----

TEST(Trace, ClockResetSplitsTheFileIntoSegmentsAndAGlitchIsDropped) {
  test::TempDir dir;
  {  // 40 rows, one corrupted stamp at row 25 of 300 (dropped), then the clock restarts at row 200
    std::ofstream f(dir / "reset.csv");
    f << "t,x,y,z\n";
    for (int i = 0; i < 300; ++i) {
      const double t = i == 25 ? 0.3 : (i < 200 ? i * 0.1 : (i - 200) * 0.1);
      f << t << "," << std::sin(i * 0.3) << ",0," << (i < 200 ? 0 : 50) << "\n";
    }
  }
  const auto seg = read_trace_segments((dir / "reset.csv").string());
  ASSERT_EQ(seg.size(), 2u);
  EXPECT_EQ(seg[0].t_s.size(), 199u) << "the corrupted stamp is dropped, not a segment";
  EXPECT_EQ(seg[1].t_s.size(), 100u);
  EXPECT_NEAR(seg[1].d_mm.back().z(), 0.0, 1e-12) << "displacements from the segment's own first sample";
  EXPECT_EQ(seg[1].first_line, 202);
  const auto tr = read_trace((dir / "reset.csv").string());
  EXPECT_EQ(tr.t_s.size(), 199u);
  EXPECT_EQ(tr.segments, 2u);
  ASSERT_FALSE(tr.warnings.empty());
  EXPECT_THAT(tr.warnings.back(), ::testing::HasSubstr("segments"));
  bool glitch = false, reset = false;
  for (const auto& w : tr.warnings) {
    glitch |= w.find("line 27") != std::string::npos && w.find("dropped") != std::string::npos;
    reset |= w.find("resets") != std::string::npos;
  }
  EXPECT_TRUE(glitch);
  EXPECT_TRUE(reset);
  for (std::size_t i = 1; i < tr.t_s.size(); ++i) ASSERT_GT(tr.t_s[i], tr.t_s[i - 1]);
}

TEST(Fit, DriftingBaselineDoesNotCaptureThePeriod) {
  // 10 Hz, a 6 s breath of 4 mm on a wander of 10 mm over 90 s plus a ramp: the spectral peak of
  // the whole trace is the drift.
  for (double tau_s : {3.5, 6.0}) {
    BreathingModel m = truth(tau_s * 10, 4, 0.5, 3);
    m.fps = 10;
    std::vector<double> t, z;
    std::mt19937 rng(5);
    std::normal_distribution<double> g(0, 0.1);
    for (int i = 0; i < 1200; ++i) {
      t.push_back(i);
      z.push_back(m.at_frame(i) + 10 * std::sin(2 * M_PI * i / 900.0) + 0.01 * i + g(rng));
    }
    FitSettings s;
    s.n = 0;
    const FitResult f = fit_breathing(t, z, 10, s);
    ASSERT_TRUE(f.converged) << f.message;
    EXPECT_NEAR(f.model.tau_frames, tau_s * 10, 0.05 * tau_s * 10) << "tau " << tau_s << " s";
    // Over a short window the drift is nearly linear: the drift term takes it and the fit is exact.
    const std::vector<double> tw(t.begin(), t.begin() + 200), zw(z.begin(), z.begin() + 200);
    const FitResult w = fit_breathing(tw, zw, 10, s);
    ASSERT_TRUE(w.converged) << w.message;
    EXPECT_NEAR(w.model.tau_frames, tau_s * 10, 0.02 * tau_s * 10);
    EXPECT_NEAR(w.model.b_mm, 4, 0.5);  // the wander is not quite linear over 20 s
    EXPECT_NE(w.drift_mm_per_frame, 0.0);
    EXPECT_GT(w.r_squared, 0.95);
  }
}

TEST(Fit, TwoCycleRecordingsGiveTheRightModelOrSaySo) {
  // The case: about two cycles (1.9-2.1), every phase. A converged, well-fitting result
  // must be right (tau and b within 5 %); anything else must be flagged (not converged / poor fit).
  int exact = 0, flagged = 0, total = 0;
  for (double cycles : {1.9, 1.95, 1.99, 2.0, 2.05, 2.1})
    for (double phi : {0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 2.8}) {
      const BreathingModel m = truth(50, 3, phi, 3);
      const auto s = synth(m, Eigen::Vector3d(0.2, 0.3, 0.9).normalized(), static_cast<int>(cycles * 50) + 1, 0.02,
                           static_cast<unsigned>(100 * phi + cycles * 10));
      const MotionFit f = fit_motion(s.t, s.d, 25.0);
      ++total;
      if (f.fit.converged && !f.fit.poor_fit) {
        EXPECT_NEAR(f.fit.model.tau_frames, 50, 2.5) << cycles << " cycles, phi " << phi;
        EXPECT_NEAR(f.fit.model.b_mm, 3, 0.15) << cycles << " cycles, phi " << phi;
        ++exact;
      } else {
        ++flagged;
      }
    }
  std::cout << "two-cycle recordings: " << exact << " exact, " << flagged << " flagged of " << total << "\n";
  EXPECT_GE(exact, total * 3 / 4) << "two cycles of data are enough for the exact model";
}

TEST(Fit, AutoNKeepsTheExactCandidateAndDefaultNDoesNotHideABias) {
  // Noise-free n = 3: auto must return n = 3 with a (near) zero residual, never another n.
  const auto s3 = synth(truth(60, 3, 1.0, 3), Eigen::Vector3d::UnitZ(), 200, 1e-6, 1);
  FitSettings a;
  a.n = 0;
  const MotionFit f3 = fit_motion(s3.t, s3.d, 25.0, a);
  ASSERT_TRUE(f3.fit.converged) << f3.fit.message;
  EXPECT_EQ(f3.fit.model.n, 3);
  EXPECT_LT(f3.fit.rms_residual_mm, 1e-3);
  // n = 1 motion: auto is exact.
  const auto s1 = synth(truth(60, 3, 1.0, 1), Eigen::Vector3d::UnitZ(), 200, 0.01, 2);
  const MotionFit f1 = fit_motion(s1.t, s1.d, 25.0, a);
  ASSERT_TRUE(f1.fit.converged) << f1.fit.message;
  EXPECT_EQ(f1.fit.model.n, 1);
  EXPECT_NEAR(f1.fit.model.b_mm, 3, 0.03);
}

TEST(Fit, SelectionIsByCriterionNotByConvergence) {
  // Both signs are fitted; the sign with the lower BIC is kept even when the other passed more
  // gates. On clean data the kept fit has the lower residual of the two.
  const auto s = synth(truth(80, 3, 0.9, 2), Eigen::Vector3d::UnitX(), 300, 0.02, 3);
  PcaResult p = principal_motion(s.d);
  const FitResult pos = fit_breathing(s.t, p.projection_mm, 25.0);
  p.flip();
  const FitResult neg = fit_breathing(s.t, p.projection_mm, 25.0);
  const MotionFit f = fit_motion(s.t, s.d, 25.0);
  EXPECT_DOUBLE_EQ(f.fit.bic, std::min(pos.bic, neg.bic));
  EXPECT_LE(f.fit.rms_residual_mm, std::min(pos.rms_residual_mm, neg.rms_residual_mm) + 1e-12);
}

class RealBreathing : public ::testing::TestWithParam<const char*> {};

TEST_P(RealBreathing, PeriodMatchesSpectrumWithin5Percent) {
  const auto path = test::shared(std::string("data/breathing/") + GetParam());
  ASSERT_TRUE(std::filesystem::exists(path)) << path;
  const DisplacementTrace tr = read_trace(path.string());
  EXPECT_LE(tr.warnings.size(), 1u);
  EXPECT_GT(tr.fps, 8.0);
  EXPECT_LT(tr.fps, 12.0);
  for (const auto& d : tr.d_mm) ASSERT_LT(d.norm(), 100.0) << "the all-zero trailing row must be dropped";
  const MotionFit f = fit_motion(tr.t_frames(), tr.d_mm, tr.fps);
  ASSERT_TRUE(f.fit.converged) << f.fit.message;
  const double spectral_s = fft_period_s(tr, f.pca.projection_mm);
  EXPECT_NEAR(f.fit.model.tau_s(), spectral_s, 0.05 * spectral_s);
  EXPECT_TRUE(std::isfinite(f.fit.rms_residual_mm));
  EXPECT_GT(f.fit.rms_residual_mm, 0.0);
  std::cout << GetParam() << ": tau " << f.fit.model.tau_s() << " s (spectrum " << spectral_s << " s), b "
            << f.fit.model.b_mm << " mm, rms " << f.fit.rms_residual_mm << " mm, R^2 " << f.fit.r_squared
            << (f.fit.poor_fit ? " POOR: " + f.fit.message : "") << "\n";
  if (f.fit.r_squared < 0.8) {
    EXPECT_TRUE(f.fit.poor_fit);
  }
  // Issue 13: the right period (within 5 % of the data's cycle period) or a poor fit, said.
  const double cycle = f.fit.data_cycles.period_mean_frames;
  EXPECT_TRUE(std::abs(f.fit.model.tau_frames / cycle - 1) < 0.05 || f.fit.poor_fit)
      << "tau " << f.fit.model.tau_frames << " cycles " << cycle;
  // A learning window of ~3 cycles (20 s) from the start, and one in the middle: fitted well, and
  // within 5 % of that window's cycle period.
  for (double start_s : {0.0, 60.0}) {
    std::vector<double> t;
    std::vector<Eigen::Vector3d> d;
    for (std::size_t i = 0; i < tr.t_s.size(); ++i)
      if (tr.t_s[i] - tr.t_s[0] >= start_s && tr.t_s[i] - tr.t_s[0] < start_s + 20) {
        t.push_back((tr.t_s[i] - tr.t_s[0]) * tr.fps);
        d.push_back(tr.d_mm[i]);
      }
    FitSettings a;
    a.n = 0;
    const MotionFit w = fit_motion(t, d, tr.fps, a);
    ASSERT_TRUE(w.fit.converged) << w.fit.message;
    const double c = w.fit.data_cycles.period_mean_frames;
    std::cout << "  window from " << start_s << " s: tau " << w.fit.model.tau_s() << " s, cycles " << c / tr.fps
              << " s, n " << w.fit.model.n << ", R^2 " << w.fit.r_squared << "\n";
    EXPECT_TRUE(std::abs(w.fit.model.tau_frames / c - 1) < 0.05 || w.fit.poor_fit) << start_s;
    EXPECT_GT(w.fit.r_squared, 0.8) << start_s;
  }
}

INSTANTIATE_TEST_SUITE_P(Shared, RealBreathing,
                         ::testing::Values("201205101522-LAC-1-N-138-6.csv", "201205181211-UAC-1-N-320-6.csv"));

TEST(OnlineUpdate, PhaseErrorShrinksAfterUpdateWithPeriod2PercentOff) {
  // Truth: tau 125 frames. The learned model has tau 2% too long; its phase drifts away.
  BreathingModel tr = truth(125, 4, 0.6);
  const double z_ref = tr.at_frame(0);
  BreathingModel learned = tr;
  learned.tau_frames = 125 * 1.02;
  learned.z0_mm = tr.z0_mm - z_ref;  // learned relative to the reference frame
  BreathingModel truth_rel = tr;
  truth_rel.z0_mm = learned.z0_mm;

  const cv::Matx33d K(800, 0, 360, 0, 800, 288, 0, 0, 1);
  const Eigen::Vector3d dir = Eigen::Vector3d(0.2, -0.3, 1.0).normalized();
  // A curved tissue patch around 120 mm in front of the camera.
  std::vector<cv::Point3f> ref;
  for (int i = -3; i <= 3; ++i)
    for (int j = -3; j <= 3; ++j)
      ref.emplace_back(4.0f * i, 3.0f * j, 120.0f + 0.05f * (i * i + j * j));
  std::mt19937 rng(7);
  std::normal_distribution<double> px(0.0, 0.2);
  OnlinePhaseUpdater up(learned, dir, K);
  const double t_end = 1000;
  for (int t = 0; t <= t_end; ++t) {
    const Eigen::Vector3d shift = dir * (tr.at_frame(t) - z_ref);
    std::vector<cv::Point3f> now;
    for (const auto& p : ref) now.emplace_back(p.x + float(shift.x()), p.y + float(shift.y()), p.z + float(shift.z()));
    std::vector<cv::Point2f> img;
    cv::projectPoints(now, cv::Vec3d::zeros(), cv::Vec3d::zeros(), K, cv::Mat(), img);
    for (auto& q : img) q += cv::Point2f(float(px(rng)), float(px(rng)));
    img[3] += cv::Point2f(25, -18);  // an outlier for RANSAC
    const RegionPose pose = up.add_frame(t, img, ref);
    ASSERT_TRUE(pose.found) << pose.message;
    if (t % 100 == 0) {
      EXPECT_NEAR(pose.z_mm, tr.at_frame(t) - z_ref, 0.25) << "frame " << t;
    }
  }
  EXPECT_LE(up.window_size(), static_cast<std::size_t>(2 * learned.tau_frames) + 1);
  const double t_check = t_end + 60;  // the next half cycle, predicted
  const double before = std::abs(phase_error_rad(learned, truth_rel, t_check));
  const PhaseUpdate u = up.update();
  ASSERT_TRUE(u.converged) << u.message;
  const double after = std::abs(phase_error_rad(u.model, truth_rel, t_check));
  std::cout << "phase error before " << before << " rad, after " << after << " rad; rms " << u.rms_before_mm
            << " -> " << u.rms_after_mm << " mm\n";
  EXPECT_GT(before, 0.4);
  EXPECT_LT(after, 0.35 * before);
  EXPECT_LT(u.rms_after_mm, 0.5 * u.rms_before_mm);
  EXPECT_EQ(u.model.tau_frames, learned.tau_frames) << "only phi may change";
  EXPECT_EQ(u.model.b_mm, learned.b_mm);
  // Predicted vs true motion over the next cycle.
  double err_before = 0, err_after = 0;
  for (int t = t_end; t < t_end + 125; ++t) {
    err_before = std::max(err_before, std::abs(learned.at_frame(t) - truth_rel.at_frame(t)));
    err_after = std::max(err_after, std::abs(u.model.at_frame(t) - truth_rel.at_frame(t)));
  }
  EXPECT_LT(err_after, 0.5 * err_before);
}

// The session's region: ~40 corners of a 64 px patch (5 mm of tissue at 65 mm, nearly flat)
// moving 3 mm along a direction mostly along the optical axis, seen through the endoscope's
// distortion with 0.05 px of tracking noise. Its displacement along the direction must be the
// tissue's: a 6-DOF PnP of such a patch projected on the direction traded the depth translation
// against a tilt (the session's region measured 1.17 times the tissue's motion, 0.4-1.6 region
// by region on rendered frames).
TEST(OnlineUpdate, RegionDisplacementAlongTheDirectionIsTheTissueMotionForASmallFlatPatch) {
  const cv::Matx33d K(780, 0, 362, 0, 781, 290, 0, 0, 1);
  const cv::Mat dist = (cv::Mat_<double>(1, 5) << -0.10, 0.05, 0, 0, 0);
  const Eigen::Vector3d dir = Eigen::Vector3d(-0.287, 0.465, -0.838).normalized();
  BreathingModel m = truth(165, 3, 0.4);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-32, 32);
  std::normal_distribution<double> px(0.0, 0.05);
  for (const cv::Point2d centre : {cv::Point2d(132, 132), cv::Point2d(332, 332), cv::Point2d(532, 132)}) {
    // The patch: a gently tilted surface at ~65 mm, its points on the rays of random pixels.
    std::vector<cv::Point2f> ref_px;
    for (int i = 0; i < 40; ++i) ref_px.emplace_back(float(centre.x + u(rng)), float(centre.y + u(rng)));
    std::vector<cv::Point2f> rays;
    cv::undistortPoints(ref_px, rays, cv::Mat(K), dist);
    std::vector<cv::Point3f> ref;
    for (const auto& r : rays) {
      const double z = 65.0 + 8.0 * r.y + 3.0 * r.x;
      ref.emplace_back(float(r.x * z), float(r.y * z), float(z));
    }
    OnlinePhaseUpdater up(m, dir, K, dist);
    double e2 = 0, mt = 0, tt = 0;
    int frames = 0;
    for (int t = 0; t < 330; t += 3) {
      const double z = m.at_frame(t) - m.at_frame(0);
      std::vector<cv::Point3f> now;
      for (const auto& p : ref) now.emplace_back(p.x + float(z * dir.x()), p.y + float(z * dir.y()), p.z + float(z * dir.z()));
      std::vector<cv::Point2f> img;
      cv::projectPoints(now, cv::Vec3d::zeros(), cv::Vec3d::zeros(), K, dist, img);
      for (auto& q : img) q += cv::Point2f(float(px(rng)), float(px(rng)));
      img[5] += cv::Point2f(6, -4);  // a point caught by a highlight
      const RegionPose pose = up.add_frame(t, img, ref);
      ASSERT_TRUE(pose.found) << pose.message;
      e2 += (pose.z_mm - z) * (pose.z_mm - z), mt += pose.z_mm * z, tt += z * z, ++frames;
    }
    const double rms = std::sqrt(e2 / frames), scale = mt / tt;
    std::cout << "patch at " << centre << ": z error " << rms << " mm RMS, scale " << scale << "\n";
    EXPECT_LT(rms, 0.03) << centre;
    EXPECT_NEAR(scale, 1.0, 0.01) << centre;
  }
}

TEST(OnlineUpdate, RejectsTooFewPointsAndShortWindow) {
  BreathingModel m = truth();
  OnlinePhaseUpdater up(m, Eigen::Vector3d::UnitZ(), cv::Matx33d(800, 0, 360, 0, 800, 288, 0, 0, 1));
  const RegionPose p = up.add_frame(0, {{1, 2}, {3, 4}}, {{0, 0, 100}, {1, 0, 100}});
  EXPECT_FALSE(p.found);
  EXPECT_THAT(p.message, ::testing::HasSubstr("need >= 6"));
  EXPECT_THROW(up.add_frame(1, {{1, 2}}, {}), InvalidArgument);
  const PhaseUpdate u = up.update();
  EXPECT_FALSE(u.converged);
  EXPECT_FALSE(u.message.empty());
  EXPECT_THROW(OnlinePhaseUpdater(m, Eigen::Vector3d::Zero(), cv::Matx33d::eye()), InvalidArgument);
}

#include "mcscan/motion/motion_estimator.h"
#include "synthetic_stereo.h"

TEST(MotionEstimator, RecoversPlaneTranslationInAllAxes) {
  const test::PlaneScene scene;
  cv::Mat l, r;
  scene.render(Eigen::Vector3d::Zero(), l, r);
  {  // reference 3D points lie on the plane Z = depth + tilt * Y
    MotionEstimator est(scene.calibration());
    est.set_reference(l, r);
    std::vector<double> err;
    for (const auto& p : est.reference_points())
      if (p.allFinite()) err.push_back(p.z() - (scene.depth + scene.tilt * p.y()));
    std::sort(err.begin(), err.end());
    std::cout << "reference depth error median " << err[err.size() / 2] << " p10 " << err[err.size() / 10] << " p90 "
              << err[err.size() * 9 / 10] << "\n";
  }
  for (const Eigen::Vector3d& shift : {Eigen::Vector3d(1.5, 0, 0), Eigen::Vector3d(0, -2, 0), Eigen::Vector3d(0, 0, 3),
                                      Eigen::Vector3d(0.4, 0.3, -1.0)}) {
    MotionEstimator est(scene.calibration());
    scene.render(Eigen::Vector3d::Zero(), l, r);
    est.set_reference(l, r);
    EXPECT_TRUE(est.roi_automatic());
    EXPECT_FALSE(est.roi_reason().empty());
    EXPECT_GT(est.grid().size(), 300u);
    FrameMotion m;
    for (int k = 1; k <= 8; ++k) {  // a continuous motion, as breathing is
      scene.render(shift * k / 8.0, l, r);
      m = est.estimate(l, r);
    }
    ASSERT_TRUE(m.valid);
    EXPECT_GT(m.consistent_ratio, 0.8);
    EXPECT_THAT(m.d_mm, test::IsNearVector(shift, 0.05)) << "shift " << shift.transpose() << " got " << m.d_mm.transpose();
  }
}

namespace {
// Two estimates of a frame agree bit for bit (`what` names the frame in a failure).
void expect_same_motion(const FrameMotion& a, const FrameMotion& b, const std::string& what) {
  EXPECT_EQ(a.valid, b.valid) << what;
  EXPECT_EQ(a.consistent_points, b.consistent_points) << what;
  EXPECT_EQ(a.d_mm.x(), b.d_mm.x()) << what;
  EXPECT_EQ(a.d_mm.y(), b.d_mm.y()) << what;
  EXPECT_EQ(a.d_mm.z(), b.d_mm.z()) << what;
}
}  // namespace

// Forward and backward flow on two threads (settings.threads = 2, what estimate_motion does with
// two cores): the same motion, bit for bit, as on one thread.
TEST(MotionEstimator, TwoThreadsGiveTheSameMotionAsOne) {
  const test::PlaneScene scene;
  MotionEstimatorSettings one, two;
  one.threads = 1;
  two.threads = 2;
  MotionEstimator a(scene.calibration(), one), b(scene.calibration(), two);
  cv::Mat l, r;
  scene.render(Eigen::Vector3d::Zero(), l, r);
  a.set_reference(l, r);
  b.set_reference(l, r);
  const Eigen::Vector3d step(0.15, -0.2, 0.3);
  for (int k = 1; k <= 12; ++k) {
    scene.render(step * (k <= 6 ? k : 12 - k), l, r);  // out and back, the window follows
    const FrameMotion ma = a.estimate(l, r), mb = b.estimate(l, r);
    ASSERT_TRUE(ma.valid) << "frame " << k;
    expect_same_motion(ma, mb, "frame " + std::to_string(k));
  }
  MotionEstimatorSettings bad;
  bad.threads = 3;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

// Pipelined (what estimate_motion does): submit(t) returns frame t-1's motion, finish() the last
// one; with two threads frame t's disparity runs on the helper during submit(t + 1). The same
// motions, in order, bit for bit, as estimate() on one thread.
TEST(MotionEstimator, PipelinedSubmitGivesTheSameMotionsInOrder) {
  const test::PlaneScene scene;
  MotionEstimatorSettings one;
  one.threads = 1;
  for (int threads : {1, 2}) {
    MotionEstimatorSettings piped;
    piped.threads = threads;
    MotionEstimator a(scene.calibration(), one), b(scene.calibration(), piped);
    cv::Mat l, r;
    scene.render(Eigen::Vector3d::Zero(), l, r);
    a.set_reference(l, r);
    b.set_reference(l, r);
    std::vector<FrameMotion> expected, got;
    const Eigen::Vector3d step(-0.2, 0.15, -0.3);
    for (int k = 1; k <= 10; ++k) {
      scene.render(step * (k <= 5 ? k : 10 - k), l, r);
      expected.push_back(a.estimate(l, r));
      const auto prev = b.submit(l, r);
      EXPECT_EQ(prev.has_value(), k > 1) << "frame " << k;
      if (prev) got.push_back(*prev);
      EXPECT_THROW(b.estimate(l, r), InvariantError) << "a frame is pending";
    }
    const auto last = b.finish();
    ASSERT_TRUE(last.has_value());
    got.push_back(*last);
    EXPECT_FALSE(b.finish().has_value());
    ASSERT_EQ(got.size(), expected.size());
    for (std::size_t k = 0; k < got.size(); ++k) {
      ASSERT_TRUE(expected[k].valid) << "frame " << k + 1;
      expect_same_motion(got[k], expected[k], std::to_string(threads) + " threads, frame " + std::to_string(k + 1));
    }
    const ThreadTimes t = b.thread_times();
    if (threads == 2) EXPECT_GT(t.helper_cpu_s, 0.0) << "the helper did the disparities";
    else EXPECT_EQ(t.helper_cpu_s, 0.0);
    // A new reference in the middle of a pipeline: the pending frame is dropped, estimates go on.
    scene.render(step, l, r);
    b.submit(l, r);
    b.set_reference(l, r);
    EXPECT_FALSE(b.finish().has_value());
    EXPECT_TRUE(b.estimate(l, r).valid);
  }
}

// left_raw_next_read names every left pixel the next estimate reads (the learning phase has only
// those shaded): left images painted over outside it give the same motions, bit for bit, on one
// and two threads, while the window follows the tissue; painting inside it changes the motion.
TEST(MotionEstimator, LeftPixelsOutsideTheNextReadAreNotRead) {
  const test::PlaneScene scene;
  for (int threads : {1, 2}) {
    cv::Mat l, r;
    scene.render(Eigen::Vector3d::Zero(), l, r);
    const cv::Rect image(cv::Point(0, 0), l.size());
    MotionEstimatorSettings st;
    st.threads = threads;
    MotionEstimator a(scene.calibration(), st), b(scene.calibration(), st);
    EXPECT_EQ(b.left_raw_next_read(), image) << "before the reference: the whole image";
    a.set_reference(l, r);
    b.set_reference(l, r);
    std::set<std::pair<int, int>> corners;
    const Eigen::Vector3d step(0.5, -0.4, 0.3);  // ~2 px a frame: the window moves
    for (int k = 1; k <= 10; ++k) {
      scene.render(step * (k <= 5 ? k : 10 - k), l, r);
      const cv::Rect read = b.left_raw_next_read();
      ASSERT_FALSE(read.empty());
      EXPECT_LT(read.area(), image.area() / 2);
      corners.insert({read.x, read.y});
      cv::Mat painted(l.size(), l.type(), cv::Scalar::all(255));
      l(read).copyTo(painted(read));
      const FrameMotion ma = a.estimate(l, r), mb = b.estimate(painted, r);
      ASSERT_TRUE(ma.valid) << "frame " << k;
      expect_same_motion(ma, mb, std::to_string(threads) + " threads, frame " + std::to_string(k));
    }
    EXPECT_GT(corners.size(), 2u) << "the window should have followed the motion";
    // Tight: painting the read rect's middle row over changes the motion.
    MotionEstimator c(scene.calibration(), st);
    scene.render(Eigen::Vector3d::Zero(), l, r);
    a.set_reference(l, r);
    c.set_reference(l, r);
    scene.render(step, l, r);
    const cv::Rect read = c.left_raw_next_read();
    cv::Mat painted = l.clone();
    painted(cv::Rect(read.x, read.y + read.height / 2, read.width, 4)).setTo(cv::Scalar::all(255));
    const FrameMotion ma = a.estimate(l, r), mc = c.estimate(painted, r);
    EXPECT_TRUE(ma.d_mm != mc.d_mm || ma.consistent_points != mc.consistent_points);
  }
}

TEST(MotionEstimator, BadRoiGetsAClearError) {
  const test::PlaneScene scene;
  cv::Mat l, r;
  scene.render(Eigen::Vector3d::Zero(), l, r);
  MotionEstimatorSettings s;
  s.roi = cv::Rect(700, 500, 100, 100);
  MotionEstimator outside(scene.calibration(), s);
  try {
    outside.set_reference(l, r);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "roi");
    EXPECT_THAT(e.what(), ::testing::HasSubstr("outside"));
  }
  // A flat grey region has nothing to track.
  cv::Mat flat_l = l.clone(), flat_r = r.clone();
  flat_l(cv::Rect(200, 150, 300, 250)).setTo(128);
  flat_r(cv::Rect(180, 150, 340, 250)).setTo(128);
  s.roi = cv::Rect(300, 220, 100, 100);
  MotionEstimator flat(scene.calibration(), s);
  try {
    flat.set_reference(flat_l, flat_r);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("no texture"));
  }
  MotionEstimator ok(scene.calibration());
  EXPECT_THROW(ok.set_reference(l(cv::Rect(0, 0, 320, 240)).clone(), r), InvalidArgument);
}

// ---- CLI: mcscan fit-motion ----
#include <nlohmann/json.hpp>

namespace {
struct CliRun {
  int code = -1;
  std::string out, err;
};
CliRun run_mcscan(const std::string& args, const test::TempDir& dir) {
  const auto o = dir / "stdout.txt", e = dir / "stderr.txt";
  const std::string cmd = test::mcscan_bin() + " " + args + " >" + o.string() + " 2>" + e.string();
  const int rc = std::system(cmd.c_str());
  CliRun r;
  r.code = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  r.out = slurp(o);
  r.err = slurp(e);
  return r;
}
nlohmann::json read_json(const std::filesystem::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}
}  // namespace

TEST(FitMotionCli, RealBreathingTraceWritesJsonCsvAndPlots) {
  test::TempDir dir;
  const auto trace = test::shared("data/breathing/201205101522-LAC-1-N-138-6.csv");
  const CliRun r = run_mcscan("fit-motion --trace " + trace.string() + " --json " + (dir / "f.json").string() + " --csv " +
                               (dir / "f.csv").string() + " --plot " + (dir / "f.png").string(),
                           dir);
  // The default learning window (3 cycles) of a person's breathing is fitted well: exit 0.
  ASSERT_EQ(r.code, 0) << r.out << r.err;
  const auto j = read_json(dir / "f.json");
  for (const char* k : {"tau_frames", "tau_s", "b_mm", "z0_mm", "phi_rad", "n", "direction_cam", "explained_variance",
                        "rms_residual_mm", "frames", "inlier_ratio_mean", "converged", "stderr"})
    EXPECT_TRUE(j.contains(k)) << k;
  for (const char* k : {"tau_frames", "b_mm", "z0_mm", "phi_rad"}) EXPECT_TRUE(j["stderr"][k].is_number()) << k;
  EXPECT_TRUE(j["converged"].get<bool>());
  // Within 5 % of the cycle period of the window and of the whole trace.
  EXPECT_NEAR(j["tau_s"].get<double>(), j["cycles_window"]["period_median_s"].get<double>(),
              0.05 * j["cycles_window"]["period_median_s"].get<double>());
  EXPECT_NEAR(j["tau_s"].get<double>(), j["cycles_trace"]["period_median_s"].get<double>(),
              0.05 * j["cycles_trace"]["period_median_s"].get<double>());
  EXPECT_GT(j["cycles_trace"]["cycles"].get<double>(), 15);
  EXPECT_GT(j["cycles_trace"]["period_cv"].get<double>(), 0.02) << "per-cycle variability is reported";
  EXPECT_GT(j["r_squared"].get<double>(), 0.8);
  EXPECT_FALSE(j["poor_fit"].get<bool>());
  EXPECT_TRUE(j["inlier_ratio_mean"].is_null()) << "a file trace has no tracking";
  const cv::Mat png = cv::imread((dir / "f.png").string());
  EXPECT_FALSE(png.empty());
  std::ifstream csv(dir / "f.csv");
  std::string header;
  std::getline(csv, header);
  EXPECT_EQ(header, "frame,t_s,dx_mm,dy_mm,dz_mm,z_mm,model_mm,consistent_points,consistent_ratio");
  int rows = 0;
  for (std::string line; std::getline(csv, line);) ++rows;
  EXPECT_EQ(rows, j["frames"].get<int>());
  // SVG; one model for the whole 138 s of irregular breathing: a poor fit, said, exit 4.
  const CliRun s = run_mcscan("fit-motion --trace " + trace.string() + " --window all --plot " + (dir / "f.svg").string() +
                               " --json " + (dir / "g.json").string(), dir);
  ASSERT_EQ(s.code, 4) << s.out << s.err;
  EXPECT_THAT(s.out, ::testing::HasSubstr("poor fit")) << "real breathing is irregular; the summary must say so";
  EXPECT_TRUE(read_json(dir / "g.json")["poor_fit"].get<bool>());
  EXPECT_FALSE(read_json(dir / "g.json")["poor_fit_reason"].get<std::string>().empty());
  std::ifstream svg(dir / "f.svg");
  std::string text((std::istreambuf_iterator<char>(svg)), std::istreambuf_iterator<char>());
  EXPECT_THAT(text, ::testing::HasSubstr("<polyline"));
  EXPECT_EQ(read_json(dir / "g.json")["rms_by_n"].size(), 4u);
}

TEST(FitMotionCli, BadInputGetsClearMessages) {
  test::TempDir dir;
  CliRun r = run_mcscan("fit-motion --trace " + (dir / "missing.csv").string(), dir);
  EXPECT_EQ(r.code, 2);  // a missing input file is a command-line error
  EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("missing.csv"));
  r = run_mcscan("fit-motion --trace " + test::shared("data/breathing/201205101522-LAC-1-N-138-6.csv").string() + " --n 9", dir);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("--n"));
  r = run_mcscan("fit-motion", dir);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("RECORDING"));
  r = run_mcscan("fit-motion " + (dir / "no_such_recording").string(), dir);
  EXPECT_EQ(r.code, 2);
  EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("no_such_recording"));
  {  // a trace with no motion: converged false with the reason, exit 3
    std::ofstream f(dir / "still.csv");
    for (int i = 0; i < 300; ++i) f << i * 0.04 << ",1,2,3\n";
  }
  r = run_mcscan("fit-motion --trace " + (dir / "still.csv").string() + " --json " + (dir / "s.json").string(), dir);
  EXPECT_EQ(r.code, 3);
  EXPECT_THAT(r.out, ::testing::HasSubstr("no motion"));
  const auto j = read_json(dir / "s.json");
  EXPECT_FALSE(j["converged"].get<bool>());
  EXPECT_THAT(j["message"].get<std::string>(), ::testing::HasSubstr("no motion"));
}

#include "mcscan/io/recording_writer.h"

namespace {
// A breathing textured plane written as a recording folder (PNG streams), with its true model.
struct PlaneRecording {
  BreathingModel model;
  Eigen::Vector3d dir = Eigen::Vector3d(0.3, -0.4, 0.866).normalized();
};
PlaneRecording write_plane_recording(const std::filesystem::path& dir, int frames, double tau, double b = 2.0,
                                     const Eigen::Vector3d& dir_cam = Eigen::Vector3d(0.3, -0.4, 0.866)) {
  PlaneRecording pr;
  pr.model = truth(tau, b, 0.4);
  pr.dir = dir_cam.normalized();
  const test::PlaneScene scene;
  io::RecordingWriterOptions o;
  o.dir = dir.string();
  o.fps = 25;
  o.format = io::StreamFormat::Png;
  o.grey = true;
  o.source = "test_motion plane scene";
  io::RecordingWriter w(o, scene.calibration());
  cv::Mat l, r;
  for (int i = 0; i < frames; ++i) {
    scene.render(pr.dir * (pr.model.at_frame(i) - pr.model.at_frame(0)), l, r);
    w.write(l, r);
  }
  w.finish();
  return pr;
}
}  // namespace

TEST(FitMotionCli, RecordingOfABreathingPlaneRecoversTheModel) {
  test::TempDir dir;
  const auto rec = dir / "rec";
  const PlaneRecording pr = write_plane_recording(rec, 100, 40.0);  // 2.5 cycles
  const CliRun r = run_mcscan("fit-motion " + rec.string() + " --quiet --json " + (dir / "f.json").string() + " --csv " +
                                  (dir / "f.csv").string() + " --roi-image " + (dir / "roi.png").string(),
                              dir);
  ASSERT_EQ(r.code, 0) << r.out << r.err;
  EXPECT_THAT(r.out, ::testing::HasSubstr("chosen automatically"));
  const auto j = read_json(dir / "f.json");
  EXPECT_TRUE(j["converged"].get<bool>()) << j["message"];
  EXPECT_NEAR(j["tau_frames"].get<double>(), 40.0, 0.2);
  EXPECT_NEAR(j["b_mm"].get<double>(), 2.0, 0.05);
  const Eigen::Vector3d d(j["direction_cam"][0].get<double>(), j["direction_cam"][1].get<double>(),
                          j["direction_cam"][2].get<double>());
  EXPECT_GT(d.dot(pr.dir), 0.999) << "direction and its sign (inhale = z0 - b)";
  EXPECT_GT(j["inlier_ratio_mean"].get<double>(), 0.8);
  EXPECT_EQ(j["frames"].get<int>(), 100);
  EXPECT_EQ(j["roi"].size(), 4u);
  EXPECT_FALSE(cv::imread((dir / "roi.png").string()).empty());

  // Bad input on the same recording.
  CliRun b = run_mcscan("fit-motion " + rec.string() + " --quiet --roi 700,500,100,100", dir);
  EXPECT_EQ(b.code, 2);  // --roi outside the image: a bad option value
  EXPECT_THAT(b.out + b.err, ::testing::HasSubstr("outside"));
  b = run_mcscan("fit-motion " + rec.string() + " --quiet --roi 1,2,3", dir);
  EXPECT_NE(b.code, 0);
  EXPECT_THAT(b.out + b.err, ::testing::HasSubstr("--roi"));
  // Calibration without M1.
  {
    std::ifstream in(rec / "calibration.yaml");
    std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const auto a = text.find("M1:"), e = text.find("D1:");
    ASSERT_NE(a, std::string::npos);
    ASSERT_NE(e, std::string::npos);
    std::ofstream(rec / "calibration.yaml") << text.substr(0, a) + text.substr(e);
  }
  b = run_mcscan("fit-motion " + rec.string() + " --quiet", dir);
  EXPECT_EQ(b.code, 1);
  EXPECT_THAT(b.out + b.err, ::testing::HasSubstr("M1"));
}

TEST(FitMotionCli, RecordingWithLeftRightCountMismatchOrTooFewCycles) {
  test::TempDir dir;
  const auto rec = dir / "rec";
  write_plane_recording(rec, 40, 40.0);  // one cycle only
  CliRun r = run_mcscan("fit-motion " + rec.string() + " --quiet --json " + (dir / "f.json").string(), dir);
  EXPECT_EQ(r.code, 3) << r.out << r.err;
  EXPECT_THAT(read_json(dir / "f.json")["message"].get<std::string>(), ::testing::HasSubstr("cycles"));
  // Drop one right frame: the streams disagree.
  std::vector<std::filesystem::path> rights;
  for (const auto& e : std::filesystem::directory_iterator(rec / "right")) rights.push_back(e.path());
  ASSERT_FALSE(rights.empty());
  std::sort(rights.begin(), rights.end());
  std::filesystem::remove(rights.back());
  r = run_mcscan("fit-motion " + rec.string() + " --quiet", dir);
  EXPECT_EQ(r.code, 1);
  EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("right"));
}

TEST(FitMotionCli, FastMotionWithARelaxedConsistencyCheckIsRightOrPoorFit) {
  // Issue 13: fast motion (~11 px/frame) with a relaxed --fb-threshold returned b -50 % and the
  // direction 27 deg off as converged. Now: the right model, or a clear poor-fit / failure.
  test::TempDir dir;
  const auto rec = dir / "rec";
  const double B = 7.0;  // mm; tau 25 frames, n 3, mostly lateral: 11.4 px/frame at the fastest
  const PlaneRecording pr = write_plane_recording(rec, 75, 25.0, B, Eigen::Vector3d(0.7, -0.5, 0.5));
  const test::PlaneScene scene;
  double peak_px = 0;  // image motion of the plane's centre between frames
  for (int i = 1; i < 75; ++i) {
    const Eigen::Vector3d a = pr.dir * (pr.model.at_frame(i - 1) - pr.model.at_frame(0));
    const Eigen::Vector3d b = pr.dir * (pr.model.at_frame(i) - pr.model.at_frame(0));
    const Eigen::Vector2d pa(scene.f * a.x() / (scene.depth + a.z()), scene.f * a.y() / (scene.depth + a.z()));
    const Eigen::Vector2d pb(scene.f * b.x() / (scene.depth + b.z()), scene.f * b.y() / (scene.depth + b.z()));
    peak_px = std::max(peak_px, (pb - pa).norm());
  }
  ASSERT_GT(peak_px, 10.0) << "the case needs ~11 px/frame";
  // Measured: the default and 3 px lose the tracking in 64-67 of 75 frames (exit 2, "tracking
  // failed"); 20 px keeps enough points for a fit that says it is poor (exit 4: R^2 0.63, the
  // fitted period disagrees with the data's cycles).
  for (const std::string& fb : {std::string(), std::string(" --fb-threshold 3"), std::string(" --fb-threshold 20")}) {
    const CliRun r = run_mcscan("fit-motion " + rec.string() + " --quiet" + fb + " --json " + (dir / "f.json").string(), dir);
    SCOPED_TRACE(std::string("fb") + fb + ": exit " + std::to_string(r.code) + " " + r.out + r.err);
    if (r.code == 1 || r.code == 2) {  // tracking failed: a clear message, no model
      EXPECT_THAT(r.out + r.err, ::testing::HasSubstr("tracking failed"));
      continue;
    }
    const auto j = read_json(dir / "f.json");
    const Eigen::Vector3d d(j["direction_cam"][0].get<double>(), j["direction_cam"][1].get<double>(),
                            j["direction_cam"][2].get<double>());
    const bool right = std::abs(j["b_mm"].get<double>() - B) < 0.05 * B && std::abs(d.dot(pr.dir)) > std::cos(3 * M_PI / 180) &&
                       std::abs(j["tau_frames"].get<double>() - 25.0) < 1.25;
    std::cout << "fast motion" << fb << ": exit " << r.code << ", b " << j["b_mm"] << " mm, tau " << j["tau_frames"]
              << ", direction off " << std::acos(std::min(1.0, std::abs(d.dot(pr.dir)))) * 180 / M_PI << " deg, poor_fit "
              << j["poor_fit"] << " (" << j.value("poor_fit_reason", "") << ")\n";
    if (right) {
      EXPECT_TRUE(r.code == 0 || r.code == 4);
    } else {
      EXPECT_NE(r.code, 0) << "a wrong model must not exit 0";
      EXPECT_TRUE(j["poor_fit"].get<bool>() || !j["converged"].get<bool>());
    }
  }
}
