// A simulator that breathes like a person and looks like a real endoscope: scene motion from a
// recorded breathing trace, the endoscope's nuisances (highlights, motion blur, JPEG, illumination
// drift) and tissue that yields under the pressed probe (render and ultrasound agree).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/motion/pca.h"
#include "mcscan/motion/trace.h"
#include "mcscan/sim/indentation.h"
#include "mcscan/sim/probe_overlay.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan/sim/ultrasound_sim.h"
#include "mcscan_test.h"

namespace mcscan::sim {
namespace {

const std::string kTrace = "data/breathing/201205101522-LAC-1-N-138-6.csv";

double correlation(const std::vector<double>& a, const std::vector<double>& b) {
  const double ma = std::accumulate(a.begin(), a.end(), 0.0) / a.size();
  const double mb = std::accumulate(b.begin(), b.end(), 0.0) / b.size();
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  return sab / std::sqrt(saa * sbb);
}

TEST(TraceMotion, FollowsTheRecordedTraceResampledAndScaled) {
  SceneOptions o;
  o.motion_trace = test::shared(kTrace).string();
  o.motion_trace_amplitude_mm = 4.0;
  const Scene s(o);
  // The applied offset is the trace's principal-axis projection, resampled to 25 fps.
  const motion::DisplacementTrace tr = motion::read_trace(o.motion_trace);
  const std::vector<double> proj = motion::principal_motion(tr.d_mm).projection_mm;
  std::vector<double> a, b;
  for (int k = 0; k < 25 * 120; k += 3) {
    const double t = tr.t_s.front() + k / 25.0;
    const auto it = std::upper_bound(tr.t_s.begin(), tr.t_s.end(), t);
    if (it == tr.t_s.end()) break;
    const std::size_t i1 = static_cast<std::size_t>(it - tr.t_s.begin()), i0 = i1 - 1;
    const double w = (t - tr.t_s[i0]) / (tr.t_s[i1] - tr.t_s[i0]);
    a.push_back(s.offset_mm(k));
    b.push_back(proj[i0] + w * (proj[i1] - proj[i0]));
  }
  ASSERT_GT(a.size(), 900u);
  EXPECT_GT(std::abs(correlation(a, b)), 0.9999);
  // Cycles: a person's, not a metronome's: ~3-8 s periods that vary from cycle to cycle.
  const std::vector<double> ex = s.exhale_frames(0, 25 * 120);
  ASSERT_GE(ex.size(), 12u);
  std::vector<double> periods;
  for (std::size_t k = 1; k < ex.size(); ++k) periods.push_back((ex[k] - ex[k - 1]) / 25.0);
  const double mean = std::accumulate(periods.begin(), periods.end(), 0.0) / periods.size();
  double var = 0;
  for (double p : periods) var += (p - mean) * (p - mean);
  const double cv = std::sqrt(var / periods.size()) / mean;
  EXPECT_GT(mean, 2.5);
  EXPECT_LT(mean, 8.0);
  EXPECT_GT(cv, 0.03) << "real breathing varies from cycle to cycle";
  EXPECT_NEAR(s.truth().tau_frames / 25.0, mean, 0.15 * mean);
  EXPECT_DOUBLE_EQ(s.truth().b_mm, 4.0);
  // Exhale is offset ~0, the median inhale trough ~ -4 mm.
  std::vector<double> at_exhale, troughs;
  for (std::size_t k = 0; k + 1 < ex.size(); ++k) {
    at_exhale.push_back(s.offset_mm(ex[k]));
    double lo = 1e9;
    for (double t = ex[k]; t < ex[k + 1]; t += 1.0) lo = std::min(lo, s.offset_mm(t));
    troughs.push_back(lo);
  }
  std::nth_element(at_exhale.begin(), at_exhale.begin() + at_exhale.size() / 2, at_exhale.end());
  std::nth_element(troughs.begin(), troughs.begin() + troughs.size() / 2, troughs.end());
  EXPECT_NEAR(at_exhale[at_exhale.size() / 2], 0.0, 0.4);
  EXPECT_NEAR(troughs[troughs.size() / 2], -4.0, 0.6);
  EXPECT_GE(s.max_excursion_mm(), 4.0);
  for (double t = 0; t < 25 * 100; t += 7.0) EXPECT_LE(std::abs(s.offset_mm(t)), s.max_excursion_mm() + 1e-9);
}

TEST(TraceMotion, PastTheEndPlaysBackwardWithoutAJump) {
  SceneOptions o;
  o.motion_trace = test::shared(kTrace).string();
  const Scene s(o);
  const motion::DisplacementTrace tr = motion::read_trace(o.motion_trace);
  const double end = std::floor((tr.t_s.back() - tr.t_s.front()) * 25.0) - 1;
  double worst = 0;
  for (double t = end - 50; t < end + 50; t += 0.5) worst = std::max(worst, std::abs(s.offset_mm(t + 0.5) - s.offset_mm(t)));
  EXPECT_LT(worst, 0.2);
  EXPECT_NEAR(s.offset_mm(end + 10), s.offset_mm(end - 10), 0.15);
}

TEST(TraceMotion, SamplesExhaleWhereTheBreathDwellsWhateverTheSign) {
  // Eq. (1) with n = 3 (long exhale plateau), 4 s period, 10 Hz, given upside down and shifted.
  motion::BreathingModel m;
  m.z0_mm = 3.0;
  m.b_mm = 7.0;
  m.tau_frames = 40.0;
  m.phi_rad = 0.3;
  m.n = 3;
  m.fps = 10.0;
  for (double sign : {1.0, -1.0}) {
    SceneOptions o;
    for (int i = 0; i < 600; ++i) {
      o.motion_trace_t_s.push_back(i / 10.0);
      o.motion_trace_mm.push_back(sign * m.at_frame(i) + 20.0);
    }
    o.motion_trace_amplitude_mm = 7.0;
    const Scene s(o);
    for (double t = 0; t < 25 * 50; t += 5) {
      const double want = m.at_frame(t * 10.0 / 25.0) - m.z0_mm;
      EXPECT_NEAR(s.offset_mm(t), want, 0.05) << sign << " " << t;
    }
    EXPECT_NEAR(s.truth().tau_frames, 100.0, 2.0);  // 4 s at 25 fps
    const auto ex = s.exhale_frames(0, 1000);
    ASSERT_GE(ex.size(), 9u);
    for (double e : ex) EXPECT_NEAR(s.offset_mm(e), 0.0, 0.05);
    EXPECT_NEAR(s.inhale_fraction(m.inhale_frames(0, 100).front() * 2.5), 1.0, 0.02);
  }
}

TEST(TraceMotion, BadOptionsNameTheField) {
  auto field_of = [](const SceneOptions& o) {
    try {
      Scene{o};
    } catch (const InvalidArgument& e) {
      return e.field();
    }
    return std::string("no throw");
  };
  SceneOptions o;
  o.motion_trace_mm = {1, 2, 3};
  o.motion_trace_t_s = {0, 1, 2};
  EXPECT_EQ(field_of(o), "motion_trace_mm");  // too short
  o.motion_trace_mm.assign(20, 1.0);
  o.motion_trace_t_s.assign(19, 0.0);
  EXPECT_EQ(field_of(o), "motion_trace_t_s");
  for (int i = 0; i < 20; ++i) o.motion_trace_t_s.assign(20, 0.0), o.motion_trace_t_s[i] = i;
  for (int i = 0; i < 20; ++i) o.motion_trace_t_s[i] = i * 0.5;
  EXPECT_EQ(field_of(o), "motion_trace");  // does not move
  o.motion_trace_mm[3] = NAN;
  EXPECT_EQ(field_of(o), "motion_trace_mm");
  SceneOptions p;
  p.motion_trace = test::shared(kTrace).string();
  p.motion_trace_start_s = 1e4;
  EXPECT_EQ(field_of(p), "motion_trace_start_s");
  SceneOptions q;
  q.motion_blur = 1.5;
  EXPECT_EQ(field_of(q), "motion_blur");
  q = {};
  q.jpeg_quality = 101;
  EXPECT_EQ(field_of(q), "jpeg_quality");
  q = {};
  q.illumination_drift = 0.9;
  EXPECT_EQ(field_of(q), "illumination_drift");
  q = {};
  q.motion_blur_samples = 1;
  EXPECT_EQ(field_of(q), "motion_blur_samples");
  SceneOptions missing;
  missing.motion_trace = "/nonexistent/trace.csv";
  EXPECT_THROW(Scene{missing}, FileError);
}

// ---- the endoscope's nuisances ----

SceneOptions quiet() {
  SceneOptions o;
  o.image_noise_sigma = 0.0;
  o.profile = 3;
  o.axis = Axis::X;
  return o;
}

cv::Mat render_left(const SceneOptions& o, double t) {
  const Scene s(o);
  StereoRenderer r(s, make_endoscope_calibration({}));
  cv::Mat l;
  r.render_left(t, l);
  return l;
}

double sharpness(const cv::Mat& bgr) {
  cv::Mat g, lap;
  cv::cvtColor(bgr, g, cv::COLOR_BGR2GRAY);
  cv::Laplacian(g, lap, CV_64F);
  cv::Scalar m, sd;
  cv::meanStdDev(lap, m, sd);
  return sd[0];
}

TEST(Nuisances, MotionBlurSmearsOnlyWhileTheTissueMoves) {
  // A fast breath (1.6 s, 12 mm) so that the tissue moves several pixels in one exposure.
  SceneOptions o = quiet();
  for (int i = 0; i < 400; ++i) {
    o.motion_trace_t_s.push_back(i / 25.0);
    o.motion_trace_mm.push_back(6.0 * std::cos(2.0 * M_PI * i / 40.0));
  }
  o.motion_trace_amplitude_mm = 12.0;
  const double t_fast = 10.0, t_still = 20.0;  // quarter cycle: fastest; half cycle: turning
  SceneOptions b = o;
  b.motion_blur = 1.0;
  b.motion_blur_samples = 7;
  const cv::Mat sharp_fast = render_left(o, t_fast), blur_fast = render_left(b, t_fast);
  const cv::Mat sharp_still = render_left(o, t_still), blur_still = render_left(b, t_still);
  EXPECT_LT(sharpness(blur_fast), 0.8 * sharpness(sharp_fast));
  EXPECT_GT(sharpness(blur_still), 0.9 * sharpness(sharp_still));
  // The blurred frame is still centred on the frame time (ground truth unchanged).
  EXPECT_GT(cv::PSNR(blur_still, sharp_still), 35.0);
}

TEST(Nuisances, JpegQualityTradesFidelity) {
  SceneOptions o = quiet();
  const cv::Mat ref = render_left(o, 10.0);
  auto psnr = [&](int q) {
    SceneOptions j = o;
    j.jpeg_quality = q;
    return cv::PSNR(ref, render_left(j, 10.0));
  };
  const double p90 = psnr(90), p20 = psnr(20);
  EXPECT_GT(p90, 36.0);
  EXPECT_LT(p90, 99.0);  // not lossless
  EXPECT_LT(p20, p90 - 4.0);
}

TEST(Nuisances, IlluminationDriftsSlowly) {
  SceneOptions o = quiet();
  o.illumination_drift = 0.2;
  o.illumination_period_s = 20.0;
  SceneOptions flat = quiet();
  const double quarter = 25.0 * 20.0 / 4.0;
  const double ratio = cv::mean(render_left(o, quarter))[1] / cv::mean(render_left(flat, quarter))[1];
  EXPECT_NEAR(ratio, 1.2, 0.02);
  EXPECT_NEAR(cv::mean(render_left(o, 0.0))[1] / cv::mean(render_left(flat, 0.0))[1], 1.0, 0.01);
}

TEST(Nuisances, HighlightsSlideOverTheTissue) {
  // The light is at the endoscope tip: as the tissue moves, its highlight moves to another part
  // of the tissue (a texture point stays put in S; the highlight does not).
  SceneOptions matte = quiet();
  SceneOptions shiny = matte;
  shiny.specular = 0.8;
  const Scene s(shiny), sm(matte);
  const io::StereoCalibration c = make_endoscope_calibration({});
  const double t0 = s.exhale_frames(0, 200).front(), t1 = s.truth().inhale_frames(t0, t0 + 200).front();
  StereoRenderer rs(s, c), rm(sm, c);
  auto highlight_in_surface = [&](double t) {
    cv::Mat ls, lm, d, g;
    rs.render_left(t, ls);
    rm.render_left(t, lm);
    cv::subtract(ls, lm, d);
    cv::cvtColor(d, g, cv::COLOR_BGR2GRAY);
    cv::threshold(g, g, 20, 255, cv::THRESH_TOZERO);
    const cv::Moments m = cv::moments(g);
    EXPECT_GT(m.m00, 1000.0);
    const cv::Point2f px(static_cast<float>(m.m10 / m.m00), static_cast<float>(m.m01 / m.m00));
    std::vector<cv::Point2f> ray;
    cv::undistortPoints(std::vector<cv::Point2f>{px}, ray, c.M1, c.D1);
    const float z = rs.depth(0).at<float>(cvRound(px.y), cvRound(px.x));
    const Eigen::Vector3d p_cam(ray[0].x * z, ray[0].y * z, z);
    return Eigen::Vector3d(s.cam_from_surface(t).inverse() * p_cam);
  };
  const Eigen::Vector3d h0 = highlight_in_surface(t0), h1 = highlight_in_surface(t1);
  EXPECT_GT((h1 - h0).head<2>().norm(), 1.0) << h0.transpose() << " / " << h1.transpose();
}

// ---- tissue that yields under the pressed probe ----

Indenter pressed(const Scene& s, double x, double y, double press_mm) {
  return Indenter::from_probe(ultrasound::LinearProbe{}, transducer_on_surface(s, x, y, 0.0, press_mm));
}

TEST(Indentation, TheSurfaceYieldsToTheFacePlaneAndRecoversAroundIt) {
  const Scene s(quiet());
  const Indenter ind = pressed(s, 2.0, 1.0, 2.0);
  const Eigen::Isometry3d& sft = ind.surface_from_transducer;
  // Under the face: the surface is on the face plane.
  for (double u : {-15.0, -5.0, 0.0, 7.0, 15.0})
    for (double v : {-4.0, 0.0, 4.0}) {
      const Eigen::Vector3d p = sft * Eigen::Vector3d(u, v, 0.0);
      const double h = s.height_mm(p.x(), p.y());
      const double hi = indented_height(ind, p.x(), p.y(), h);
      if (h > p.z()) EXPECT_NEAR(hi, p.z(), 1e-9) << u << " " << v;
      else EXPECT_DOUBLE_EQ(hi, h);
    }
  // Centre: pressed by ~2 mm; far away: untouched; never raised.
  const Eigen::Vector3d c = sft.translation();
  EXPECT_NEAR(s.height_mm(c.x(), c.y()) - indented_height(ind, c.x(), c.y(), s.height_mm(c.x(), c.y())), 2.0, 0.3);
  for (double x = -40; x <= 40; x += 1.7)
    for (double y = -30; y <= 30; y += 1.3) {
      const double h = s.height_mm(x, y);
      Eigen::Vector2d g = s.height_gradient(x, y);
      const double hi = indented_height(ind, x, y, h, &g);
      EXPECT_LE(hi, h);
      const Eigen::Vector3d q = sft.inverse() * Eigen::Vector3d(x, y, h);
      if (std::abs(q.x()) > 35 || std::abs(q.y()) > 25) EXPECT_DOUBLE_EQ(hi, h);
      // The analytic gradient of the pressed surface.
      const double e = 1e-5;
      const double hx = (indented_height(ind, x + e, y, s.height_mm(x + e, y)) - indented_height(ind, x - e, y, s.height_mm(x - e, y))) / (2 * e);
      if (hi < h - 1e-3) EXPECT_NEAR(g.x(), hx, 1e-3) << x << " " << y;
    }
  Indenter off = ind;
  off.active = false;
  EXPECT_DOUBLE_EQ(indented_height(off, c.x(), c.y(), 3.0), 3.0);
  Indenter bad = ind;
  bad.falloff_mm = 0;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

// With the probe pressed (the 8-pixel kernel applies the indentation on the rows it can reach):
// the same bytes as the scalar path alone, for the probe at several places (centre, image
// edges) over a breathing cycle, colour and grey.
TEST(Indentation, SimdKernelAroundThePressedProbeGivesTheBytesOfTheScalarPath) {
  SceneOptions so = quiet();
  so.image_noise_sigma = 2.0;
  const Scene s(so);
  EndoscopeOptions eo;
  eo.width = 333;  // an odd width: a scalar tail after the last block
  eo.height = 200;
  eo.focal_px = 360;
  const io::StereoCalibration calib = make_endoscope_calibration(eo);
  for (const ColorMode colour : {ColorMode::Bgr, ColorMode::Grey})
    for (const Eigen::Vector2d at : {Eigen::Vector2d(2.0, 1.0), Eigen::Vector2d(-25.0, 8.0), Eigen::Vector2d(30.0, -12.0)}) {
      const Eigen::Isometry3d cam_from_transducer = s.cam_from_surface(0.0) * transducer_on_surface(s, at.x(), at.y(), 0.3, 2.0);
      auto indenter = [&](double tt) {
        return Indenter::from_probe(ultrasound::LinearProbe{}, s.cam_from_surface(tt).inverse() * cam_from_transducer);
      };
      RenderOptions ro;
      ro.color = colour;
      StereoRenderer simd(s, calib, ro), scalar(s, calib, ro);
      simd.set_indenter(indenter);
      scalar.set_indenter(indenter);
      scalar.set_simd(false);
      for (int t = 0; t < 10; ++t) {
        const double tf = 12.5 * t + 0.25;
        cv::Mat la, ra, lb, rb;
        simd.render(tf, la, ra);
        scalar.render(tf, lb, rb);
        ASSERT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0) << "left, frame " << t << " at " << at.transpose();
        ASSERT_EQ(cv::norm(ra, rb, cv::NORM_INF), 0.0) << "right, frame " << t << " at " << at.transpose();
        ASSERT_EQ(std::memcmp(simd.depth(0).data, scalar.depth(0).data, simd.depth(0).total() * 4), 0);
        ASSERT_EQ(std::memcmp(simd.depth(1).data, scalar.depth(1).data, simd.depth(1).total() * 4), 0);
      }
      EXPECT_EQ(simd.stats().newton_rays, scalar.stats().newton_rays);
      EXPECT_EQ(simd.stats().full_marches, scalar.stats().full_marches);
    }
}

// A session's frames at 720x576 with the probe pressed 3 mm in the middle of the view (the
// indentation's reach covers every row): the 8-pixel kernel shades all but the first frame's
// pixels and its images and depths are those of the scalar path, left-only frames too.
TEST(Indentation, FullSizeFramesUnderThePressedProbeTakeTheKernelAndKeepTheScalarBytes) {
  SceneOptions so = quiet();
  so.image_noise_sigma = 2.0;
  const Scene s(so);
  const io::StereoCalibration calib = make_endoscope_calibration({});
  const Eigen::Isometry3d cam_from_transducer = s.cam_from_surface(0.0) * transducer_on_surface(s, 1.0, -2.0, 0.2, 3.0);
  auto indenter = [&](double tt) {
    return Indenter::from_probe(ultrasound::LinearProbe{}, s.cam_from_surface(tt).inverse() * cam_from_transducer);
  };
  StereoRenderer simd(s, calib), scalar(s, calib);
  simd.set_indenter(indenter);
  scalar.set_indenter(indenter);
  scalar.set_simd(false);
  const double px = 720.0 * 576.0;
  for (int t = 0; t < 6; ++t) {
    const double tf = 7.0 * t + 0.5;
    cv::Mat la, ra, lb, rb;
    const std::size_t before = simd.stats().simd_pixels;
    if (t == 3) {
      simd.render_left(tf, la);
      scalar.render_left(tf, lb);
    } else {
      simd.render(tf, la, ra);
      scalar.render(tf, lb, rb);
      ASSERT_EQ(cv::norm(ra, rb, cv::NORM_INF), 0.0) << "right, frame " << t;
      ASSERT_EQ(std::memcmp(simd.depth(1).data, scalar.depth(1).data, simd.depth(1).total() * 4), 0) << t;
    }
    ASSERT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0) << "left, frame " << t;
    ASSERT_EQ(std::memcmp(simd.depth(0).data, scalar.depth(0).data, simd.depth(0).total() * 4), 0) << t;
    // The probe dents the tissue in view: some pixels differ from the free surface.
    if (t == 0) {
      StereoRenderer free_r(s, calib);
      cv::Mat lf, rf;
      free_r.render(tf, lf, rf);
      EXPECT_GT(cv::countNonZero(cv::abs(simd.depth(0) - free_r.depth(0)) > 0.5), 2000);
    }
    // After the first (fully marched) frame every pixel of an eye goes through the kernel.
    const std::size_t eyes = t == 3 ? 1 : 2;
    if (t > 0 && t != 4) EXPECT_EQ(simd.stats().simd_pixels - before, static_cast<std::size_t>(eyes * px)) << t;
  }
  EXPECT_EQ(scalar.stats().simd_pixels, 0u);
  EXPECT_EQ(simd.stats().newton_rays, scalar.stats().newton_rays);
  EXPECT_EQ(simd.stats().full_marches, scalar.stats().full_marches);
}

TEST(Indentation, RenderedSurfaceAndUltrasoundAgreeUnderThePressedProbe) {
  const Scene s(quiet());
  const io::StereoCalibration calib = make_endoscope_calibration({});
  const double t = 30.0;
  // The probe pressed 2 mm at (2, 1), the tissue at time t.
  const Eigen::Isometry3d sft = transducer_on_surface(s, 2.0, 1.0, 0.0, 2.0);
  const Eigen::Isometry3d cam_from_transducer = s.cam_from_surface(t) * sft;
  StereoRenderer free_r(s, calib), pressed_r(s, calib), reference(s, calib);
  auto indenter = [&](double tt) {
    return Indenter::from_probe(ultrasound::LinearProbe{}, s.cam_from_surface(tt).inverse() * cam_from_transducer);
  };
  pressed_r.set_indenter(indenter);
  reference.set_indenter(indenter);
  reference.set_always_march(true);
  reference.set_simd(false);
  cv::Mat l0, r0, l1, r1, l2, r2;
  free_r.render(t - 1, l0, r0);
  free_r.render(t, l0, r0);
  pressed_r.render(t - 1, l1, r1);  // incremental frames, as a session renders
  pressed_r.render(t, l1, r1);
  reference.render(t, l2, r2);
  // The fast path (AVX rows away from the probe, Newton from the last frame) gives the pressed
  // surface of the full reference march everywhere: the rows it skips cannot be reached.
  for (int e = 0; e < 2; ++e) {
    cv::Mat a = pressed_r.depth(e), b = reference.depth(e), diff;
    cv::absdiff(a, b, diff);
    cv::patchNaNs(diff, 0.0);
    double mx = 0;
    cv::minMaxLoc(diff, nullptr, &mx);
    EXPECT_LT(mx, 0.01) << "eye " << e;
  }
  // Along the face (its centre line and the body's edges): the rendered surface is on the face.
  const cv::Mat& depth = pressed_r.depth(0);
  const cv::Mat& free_depth = free_r.depth(0);
  int on_face = 0, pressed_px = 0;
  for (double u = -18; u <= 18; u += 3)
    for (double v : {-5.0, 0.0, 5.0}) {
      const Eigen::Vector3d p = cam_from_transducer * Eigen::Vector3d(u, v, 0.0);
      std::vector<cv::Point2f> px;
      cv::projectPoints(std::vector<cv::Point3f>{cv::Point3f(p.x(), p.y(), p.z())}, cv::Mat::zeros(3, 1, CV_64F),
                        cv::Mat::zeros(3, 1, CV_64F), calib.M1, calib.D1, px);
      const cv::Point q(cvRound(px[0].x), cvRound(px[0].y));
      if (q.x < 0 || q.y < 0 || q.x >= depth.cols || q.y >= depth.rows) continue;
      // Depth at the pixel vs the face point's z (the pixel centre is within 0.5 px of it).
      const Eigen::Vector3d pf = s.cam_from_surface(t).inverse() * p;
      const bool pressed_here = s.height_mm(pf.x(), pf.y()) > pf.z() + 0.3;
      if (pressed_here) {
        EXPECT_NEAR(depth.at<float>(q), p.z(), 0.15) << u << " " << v;
        EXPECT_GT(depth.at<float>(q), free_depth.at<float>(q) + 0.2) << u << " " << v;
        ++pressed_px;
      }
      ++on_face;
    }
  EXPECT_GE(on_face, 30);
  EXPECT_GE(pressed_px, 10);
  // The ultrasound image at the same pose: tissue from the face down (contact), over the columns
  // where the render has the surface on the face.
  UltrasoundSimOptions uo;
  uo.contact_tolerance_mm = 0.5;
  const UltrasoundSimulator us(Phantom::from_scene(s), uo);
  const cv::Mat img = us.render(sft, 1);
  EXPECT_GT(us.contact_fraction(sft), 0.4);  // the flat face on the dome: its ends lift off
  const cv::Mat top = img(cv::Rect(img.cols / 4, 0, img.cols / 2, img.rows / 40));
  EXPECT_GT(cv::mean(top)[0], 60.0);
  // Far from the probe the pressed render is the free render.
  cv::Mat same;
  cv::compare(l1(cv::Rect(0, 0, 720, 40)), l0(cv::Rect(0, 0, 720, 40)), same, cv::CMP_NE);
  EXPECT_EQ(cv::countNonZero(same.reshape(1)), 0);
}

}  // namespace
}  // namespace mcscan::sim
