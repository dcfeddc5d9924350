// The simulated stereo endoscope: calibration, geometry of the rendered images (disparity at a
// known depth = f B / Z on rectified images, depth buffer against an independent ray/surface
// intersection, distortion against cv::projectPoints), occlusion-safe incremental rendering,
// shading and noise.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan_test.h"

namespace mcscan::sim {
namespace {

SceneOptions quiet(SceneKind kind = SceneKind::Phantom, int variant = 1, std::uint64_t seed = 1) {
  SceneOptions o;
  o.kind = kind;
  o.variant = variant;
  o.seed = seed;
  o.image_noise_sigma = 0.0;
  o.profile = 3;
  return o;
}

// Independent reference: first intersection of a ray (in C) with the scene's analytic surface at
// time t, by dense stepping and bisection on the Scene's own height function (no baked grid).
double intersect(const Scene& s, const Eigen::Vector3d& origin_cam, const Eigen::Vector3d& dir_cam, double t) {
  const Eigen::Isometry3d surface_from_cam = s.cam_from_surface(t).inverse();
  const Eigen::Vector3d o = surface_from_cam * origin_cam, d = surface_from_cam.linear() * dir_cam.normalized();
  auto f = [&](double r) {
    const Eigen::Vector3d p = o + r * d;
    return p.z() - (s.height_mm(p.x(), p.y()) + s.deformation_mm(p.x(), p.y(), t));
  };
  double a = 20.0;
  for (double b = a + 0.05; b < 200.0; a = b, b += 0.05) {
    if (f(b) < 0) {
      for (int i = 0; i < 60; ++i) {
        const double m = 0.5 * (a + b);
        (f(m) > 0 ? a : b) = m;
      }
      return 0.5 * (a + b);
    }
  }
  return std::nan("");
}

Eigen::Matrix3d to_eigen3(const cv::Mat& m) {
  Eigen::Matrix3d e;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) e(i, j) = m.at<double>(i, j);
  return e;
}

/// A small endoscope (width x height px, focal length f px) for fast renderer tests.
io::StereoCalibration small_endoscope(int width, int height, double focal_px) {
  EndoscopeOptions eo;
  eo.width = width;
  eo.height = height;
  eo.focal_px = focal_px;
  return make_endoscope_calibration(eo);
}

TEST(Endoscope, CalibrationIsDaVinciSdLike) {
  const io::StereoCalibration c = make_endoscope_calibration({});
  EXPECT_EQ(c.image_size, cv::Size(720, 576));
  EXPECT_NEAR(c.baseline_mm(), 5.0, 1e-9);
  EXPECT_NEAR(c.M1.at<double>(0, 0), 780.0, 10.0);
  EXPECT_LT(c.D1.at<double>(0, 0), 0.0);
  EXPECT_LT(std::abs(c.D1.at<double>(0, 0)), 0.2);
  EXPECT_TRUE(c.has_rectification());
  EXPECT_NO_THROW(c.validate());
  // Right camera about +5 mm along x of the left one.
  const Eigen::Vector3d centre = -to_eigen3(c.R).transpose() *
                                 Eigen::Vector3d(c.T.at<double>(0), c.T.at<double>(1), c.T.at<double>(2));
  EXPECT_NEAR(centre.x(), 5.0, 0.01);
  // Deterministic for the seed, different for another.
  EXPECT_EQ(cv::norm(c.M1, make_endoscope_calibration({}).M1, cv::NORM_INF), 0.0);
  EndoscopeOptions other;
  other.seed = 2;
  EXPECT_GT(cv::norm(c.M1, make_endoscope_calibration(other).M1, cv::NORM_INF), 0.0);
  EndoscopeOptions bad;
  bad.baseline_mm = 0;
  try {
    make_endoscope_calibration(bad);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "baseline_mm");
  }
}

class RendererGeometry : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scene_ = new Scene(quiet());
    calib_ = new io::StereoCalibration(make_endoscope_calibration({}));
    renderer_ = new StereoRenderer(*scene_, *calib_);
    left_ = new cv::Mat;
    right_ = new cv::Mat;
    renderer_->render(0.0, *left_, *right_);
  }
  static void TearDownTestSuite() {
    delete renderer_;
    delete calib_;
    delete scene_;
    delete left_;
    delete right_;
  }
  static Scene* scene_;
  static io::StereoCalibration* calib_;
  static StereoRenderer* renderer_;
  static cv::Mat *left_, *right_;
};
Scene* RendererGeometry::scene_ = nullptr;
io::StereoCalibration* RendererGeometry::calib_ = nullptr;
StereoRenderer* RendererGeometry::renderer_ = nullptr;
cv::Mat* RendererGeometry::left_ = nullptr;
cv::Mat* RendererGeometry::right_ = nullptr;

TEST_F(RendererGeometry, ImagesAreBgrAndTheTissueFillsTheView) {
  ASSERT_EQ(left_->type(), CV_8UC3);
  ASSERT_EQ(left_->size(), cv::Size(720, 576));
  const cv::Mat& depth = renderer_->depth(0);
  int tissue = 0;
  for (int v = 0; v < 576; v += 8)
    for (int u = 0; u < 720; u += 8) {
      const float z = depth.at<float>(v, u);
      ASSERT_TRUE(std::isfinite(z));
      EXPECT_GT(z, 40.0f);
      EXPECT_LT(z, 95.0f);
      tissue += z < 66.0f;
    }
  EXPECT_GT(tissue, 0.3 * (576 / 8) * (720 / 8));
  cv::Scalar mean = cv::mean(*left_);
  EXPECT_GT(mean[2], 60.0);  // reddish tissue, not black or saturated
  EXPECT_LT(mean[2], 220.0);
}

TEST_F(RendererGeometry, DepthBufferMatchesAnIndependentIntersectionAndOpenCvProjection) {
  const cv::Mat& depth = renderer_->depth(0);
  std::vector<cv::Point3d> pts;
  std::vector<cv::Point2d> pix;
  for (int v = 20; v < 576; v += 37)
    for (int u = 15; u < 720; u += 41) {
      std::vector<cv::Point2d> in{cv::Point2d(u, v)}, und;
      cv::undistortPoints(in, und, calib_->M1, calib_->D1, cv::noArray(), cv::noArray(),
                          cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-14));
      const Eigen::Vector3d ray(und[0].x, und[0].y, 1.0);
      const double r = intersect(*scene_, Eigen::Vector3d::Zero(), ray, 0.0);
      ASSERT_TRUE(std::isfinite(r));
      const Eigen::Vector3d p = r * ray.normalized();
      EXPECT_NEAR(depth.at<float>(v, u), p.z(), 0.01) << "pixel " << u << "," << v;
      pts.emplace_back(p.x(), p.y(), p.z());
      pix.emplace_back(u, v);
    }
  // Rendering through the distorted model: projecting the 3D points with OpenCV's forward model
  // returns the pixels they were rendered at.
  std::vector<cv::Point2d> proj;
  cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), calib_->M1, calib_->D1, proj);
  double worst = 0;
  for (std::size_t i = 0; i < pix.size(); ++i) worst = std::max(worst, cv::norm(proj[i] - pix[i]));
  EXPECT_LT(worst, 1e-3);
}

TEST_F(RendererGeometry, RectifiedDisparityMatchesFocalTimesBaselineOverDepth) {
  const cv::Size size = calib_->image_size;
  cv::Mat m1x, m1y, m2x, m2y, lr, rr, lg, rg;
  cv::initUndistortRectifyMap(calib_->M1, calib_->D1, calib_->R1, calib_->P1, size, CV_32FC1, m1x, m1y);
  cv::initUndistortRectifyMap(calib_->M2, calib_->D2, calib_->R2, calib_->P2, size, CV_32FC1, m2x, m2y);
  cv::remap(*left_, lr, m1x, m1y, cv::INTER_LINEAR);
  cv::remap(*right_, rr, m2x, m2y, cv::INTER_LINEAR);
  cv::cvtColor(lr, lg, cv::COLOR_BGR2GRAY);
  cv::cvtColor(rr, rg, cv::COLOR_BGR2GRAY);
  const double f = calib_->P1.at<double>(0, 0), cx = calib_->P1.at<double>(0, 2), cy = calib_->P1.at<double>(1, 2);
  const double cx2 = calib_->P2.at<double>(0, 2);
  const double B = -calib_->P2.at<double>(0, 3) / calib_->P2.at<double>(0, 0);
  EXPECT_NEAR(B, 5.0, 1e-6);
  const Eigen::Matrix3d R1 = to_eigen3(calib_->R1);

  std::vector<double> errors;
  const int half = 10;
  for (int v = 80; v < size.height - 80; v += 30)
    for (int u = 120; u < size.width - 80; u += 30) {
      // True depth of the rectified left pixel: ray back into C, intersect the scene.
      const Eigen::Vector3d ray_rect((u - cx) / f, (v - cy) / f, 1.0);
      const Eigen::Vector3d ray_cam = R1.transpose() * ray_rect;
      const double r = intersect(*scene_, Eigen::Vector3d::Zero(), ray_cam, 0.0);
      if (!std::isfinite(r)) continue;
      const Eigen::Vector3d p_rect = R1 * (r * ray_cam.normalized());
      const double expected = f * B / p_rect.z() + (cx - cx2);  // f B / Z (cx == cx2 with ZERO_DISPARITY)
      // Measured: normalised cross-correlation along the rectified row, parabolic sub-pixel peak.
      const cv::Rect tpl_rect(u - half, v - half, 2 * half + 1, 2 * half + 1);
      const int d_lo = static_cast<int>(expected) - 12, d_hi = static_cast<int>(expected) + 12;
      const int x0 = u - d_hi - half, x1 = u - d_lo + half;
      if (x0 < 0) continue;
      cv::Mat score;
      cv::matchTemplate(rg(cv::Rect(x0, v - half, x1 - x0 + 1, 2 * half + 1)), lg(tpl_rect), score, cv::TM_CCOEFF_NORMED);
      cv::Point best;
      double best_val;
      cv::minMaxLoc(score, nullptr, &best_val, nullptr, &best);
      if (best.x == 0 || best.x == score.cols - 1 || best_val < 0.9) continue;
      const float a = score.at<float>(0, best.x - 1), b = score.at<float>(0, best.x), c = score.at<float>(0, best.x + 1);
      const double sub = best.x + 0.5 * (a - c) / (a - 2 * b + c);
      const double measured = u - (x0 + half + sub);
      errors.push_back(std::abs(measured - expected));
    }
  ASSERT_GT(errors.size(), 150u);
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2], p90 = errors[errors.size() * 9 / 10];
  EXPECT_LT(median, 0.15) << "median |disparity - f B / Z| (px)";
  EXPECT_LT(p90, 0.5) << "90th percentile |disparity - f B / Z| (px)";
  RecordProperty("disparity_median_error_px", std::to_string(median));
  RecordProperty("disparity_p90_error_px", std::to_string(p90));
  std::printf("disparity vs f B / Z on %zu rectified patches: median %.3f px, p90 %.3f px, max %.3f px\n",
              errors.size(), median, p90, errors.back());
}

TEST(Renderer, IncrementalRenderingEqualsFullRayMarchingAtEveryPhase) {
  for (auto kind : {SceneKind::Phantom, SceneKind::ExVivo}) {
    SceneOptions o = quiet(kind);
    o.deformation_mm = 1.0;
    o.axis = Axis::X;
    const Scene scene(o);
    const io::StereoCalibration calib = small_endoscope(240, 192, 260);
    StereoRenderer fast(scene, calib), reference(scene, calib);
    reference.set_always_march(true);
    cv::Mat l, r, lref, rref;
    // Walk through a full cycle frame by frame (inhale included), compare every 20th frame.
    for (int t = 0; t <= 130; ++t) {
      fast.render(t, l, r);
      if (t % 20 != 0) continue;
      reference.render(t, lref, rref);
      for (int eye = 0; eye < 2; ++eye) {
        cv::Mat dz;
        cv::absdiff(fast.depth(eye), reference.depth(eye), dz);
        double max_dz;
        cv::minMaxLoc(dz, nullptr, &max_dz);
        EXPECT_LT(max_dz, 0.02) << "frame " << t << " eye " << eye;
      }
      cv::Mat diff;
      cv::absdiff(l, lref, diff);
      EXPECT_LE(cv::countNonZero(diff.reshape(1) > 2), 0) << "frame " << t;
    }
    EXPECT_GT(fast.stats().newton_rays, 10 * fast.stats().full_marches / 2);
  }
}

// The Newton start is the previous hit moved by the breathing offset's change (first order):
// with frames 3 apart on the fastest profile (the surface moves up to ~0.4 mm between them) one
// surface sample settles almost every ray (the unmoved start needs two for most), and depths
// and images stay those of full ray marching.
TEST(Renderer, MotionPredictedStartSettlesInOneSampleAndKeepsTheMarchedDepths) {
  const Scene scene(quiet(SceneKind::Phantom));
  const io::StereoCalibration calib = small_endoscope(240, 192, 260);
  StereoRenderer fast(scene, calib), reference(scene, calib);
  reference.set_always_march(true);
  cv::Mat l, r, lref, rref;
  fast.render(0.0, l, r);
  const RenderStats before = fast.stats();
  for (int t = 3; t <= 60; t += 3) fast.render(t, l, r);
  const std::size_t rays = fast.stats().newton_rays - before.newton_rays;
  const std::size_t samples = fast.stats().newton_samples - before.newton_samples;
  ASSERT_GT(rays, 10u * 240u * 192u);
  EXPECT_LT(static_cast<double>(samples) / static_cast<double>(rays), 1.05) << "surface samples per Newton ray";
  reference.render(60.0, lref, rref);
  for (int eye = 0; eye < 2; ++eye) {
    cv::Mat dz;
    cv::absdiff(fast.depth(eye), reference.depth(eye), dz);
    double max_dz;
    cv::minMaxLoc(dz, nullptr, &max_dz);
    EXPECT_LT(max_dz, 0.02) << "eye " << eye;
  }
  cv::Mat diff;
  cv::absdiff(l, lref, diff);
  EXPECT_LE(cv::countNonZero(diff.reshape(1) > 2), 0);
}

TEST(Renderer, SpecularHighlightMovesWithTheLightNotTheTissue) {
  // Ex vivo: texture is painted on the tissue and moves with it; the highlight is where the
  // surface reflects the endoscope's light into the eye, so on the tissue it slides to another
  // place when the tissue moves.
  SceneOptions o = quiet(SceneKind::ExVivo);
  o.axis = Axis::X;
  const Scene scene(o);
  const io::StereoCalibration calib = small_endoscope(360, 288, 390);
  StereoRenderer renderer(scene, calib);
  const double t_in = scene.truth().inhale_frames(1, 200).front();
  const double t_ex = scene.exhale_frames(0, 200).front();
  auto highlight_on_tissue = [&](double t, double* peak) {
    cv::Mat l, r, g;
    renderer.render(t, l, r);
    cv::cvtColor(l, g, cv::COLOR_BGR2GRAY);
    cv::GaussianBlur(g, g, cv::Size(9, 9), 3);
    double mx;
    cv::minMaxLoc(g, nullptr, &mx);
    *peak = mx;
    const cv::Moments m = cv::moments(g > 0.92 * mx, true);
    const cv::Point2d c(m.m10 / m.m00, m.m01 / m.m00);
    std::vector<cv::Point2d> in{c}, und;
    cv::undistortPoints(in, und, calib.M1, calib.D1);
    const Eigen::Vector3d ray(und[0].x, und[0].y, 1.0);
    const double r_hit = intersect(scene, Eigen::Vector3d::Zero(), ray, t);
    return Eigen::Vector3d(scene.cam_from_surface(t).inverse() * (r_hit * ray.normalized()));
  };
  double peak0, peak1;
  const Eigen::Vector3d s0 = highlight_on_tissue(t_ex, &peak0), s1 = highlight_on_tissue(t_in, &peak1);
  EXPECT_GT(peak0, 200.0) << "a specular highlight";
  EXPECT_GT(peak1, 200.0);
  const double moved = (scene.displacement_in_cam(t_in) - scene.displacement_in_cam(t_ex)).norm();
  ASSERT_NEAR(moved, 5.0, 1e-6);
  EXPECT_GT((s1 - s0).head<2>().norm(), 0.15 * moved) << "the highlight would stay put on the tissue if painted on";
}

TEST(Renderer, NoiseIsDeterministicPerTimeAndHasTheRequestedSigma) {
  SceneOptions o = quiet();
  o.image_noise_sigma = 3.0;
  const Scene noisy(o);
  const Scene clean(quiet());
  const io::StereoCalibration calib = small_endoscope(320, 256, 350);
  RenderOptions grey;
  grey.color = ColorMode::Grey;
  StereoRenderer a(noisy, calib, grey), b(noisy, calib, grey), c(clean, calib, grey);
  cv::Mat la, ra, lb, rb, lc, rc, la2, ra2;
  a.render(5, la, ra);
  b.render(5, lb, rb);
  c.render(5, lc, rc);
  ASSERT_EQ(la.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(ra, rb, cv::NORM_INF), 0.0);
  a.render(6, la2, ra2);
  EXPECT_GT(cv::norm(la, la2, cv::NORM_L1), 0.0);
  cv::Mat d;
  cv::subtract(la, lc, d, cv::noArray(), CV_32F);
  cv::Scalar mean, sd;
  cv::meanStdDev(d, mean, sd);
  EXPECT_NEAR(mean[0], 0.0, 0.1);
  EXPECT_NEAR(sd[0], 3.0, 0.2);
  // Left and right noise are independent.
  cv::Mat dr;
  cv::subtract(ra, rc, dr, cv::noArray(), CV_32F);
  EXPECT_LT(std::abs(d.dot(dr)) / (d.total() * 9.0), 0.05);
}

TEST(Renderer, TwoThreadsGiveTheSameImagesAndOverlaySeesTheDepth) {
  const Scene scene(quiet(SceneKind::Phantom, 2));
  const io::StereoCalibration calib = small_endoscope(320, 256, 350);
  RenderOptions two;
  two.threads = 2;
  StereoRenderer a(scene, calib), b(scene, calib, two);
  int calls = 0;
  b.set_overlay([&](int eye, double, cv::Mat& img, const cv::Mat& depth) {
    ++calls;
    EXPECT_EQ(depth.size(), img.size());
    if (eye == 0) img(cv::Rect(0, 0, 4, 4)).setTo(cv::Scalar(0, 255, 0));
  });
  cv::Mat la, ra, lb, rb;
  a.render(3, la, ra);
  b.render(3, lb, rb);
  EXPECT_EQ(calls, 2);
  EXPECT_EQ(cv::norm(ra, rb, cv::NORM_INF), 0.0);
  EXPECT_EQ(lb.at<cv::Vec3b>(1, 1), cv::Vec3b(0, 255, 0));
  lb(cv::Rect(0, 0, 4, 4)).copyTo(la(cv::Rect(0, 0, 4, 4)));
  EXPECT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0);
  RenderOptions bad;
  bad.threads = 0;
  EXPECT_THROW((StereoRenderer{scene, calib, bad}), InvalidArgument);
}

// Row bands over any number of threads: the same bytes (images, depths) and the same stats as
// one thread, for stereo and left-only frames, colour with noise and grey, the ex vivo scene
// (specular, deformation) included.
TEST(Renderer, AnyThreadCountGivesTheSameImagesDepthsAndStats) {
  const io::StereoCalibration calib = small_endoscope(320, 256, 350);
  for (const SceneKind kind : {SceneKind::Phantom, SceneKind::ExVivo}) {
    SceneOptions so = quiet(kind, kind == SceneKind::Phantom ? 2 : 1);
    so.image_noise_sigma = 2.0;
    const Scene scene(so);
    for (const ColorMode colour : {ColorMode::Bgr, ColorMode::Grey}) {
      RenderOptions one;
      one.color = colour;
      StereoRenderer ref(scene, calib, one);
      std::vector<std::unique_ptr<StereoRenderer>> others;
      for (const int n : {2, 3, 5}) {
        RenderOptions ro = one;
        ro.threads = n;
        others.push_back(std::make_unique<StereoRenderer>(scene, calib, ro));
      }
      for (int t = 0; t < 6; ++t) {
        cv::Mat l0, r0;
        const bool left_only = t == 2 || t == 3;
        if (left_only) ref.render_left(10.0 * t, l0);
        else ref.render(10.0 * t, l0, r0);
        for (auto& other : others) {
          cv::Mat l, r;
          if (left_only) other->render_left(10.0 * t, l);
          else other->render(10.0 * t, l, r);
          ASSERT_EQ(cv::norm(l0, l, cv::NORM_INF), 0.0) << "frame " << t;
          if (!left_only) {
            ASSERT_EQ(cv::norm(r0, r, cv::NORM_INF), 0.0) << "frame " << t;
          }
          for (int e = 0; e < (left_only ? 1 : 2); ++e) {
            // NaN-aware byte comparison of the depth buffers.
            const cv::Mat& a = ref.depth(e);
            const cv::Mat& b = other->depth(e);
            ASSERT_EQ(std::memcmp(a.data, b.data, a.total() * a.elemSize()), 0) << "depth, eye " << e;
          }
          EXPECT_EQ(other->stats().pixels, ref.stats().pixels);
          EXPECT_EQ(other->stats().full_marches, ref.stats().full_marches);
          EXPECT_EQ(other->stats().newton_rays, ref.stats().newton_rays);
          EXPECT_EQ(other->stats().risky_pixels, ref.stats().risky_pixels);
          EXPECT_EQ(other->stats().frames, ref.stats().frames);
        }
      }
      EXPECT_GT(ref.stats().newton_rays, ref.stats().pixels / 4);
    }
  }
}

// The 8-pixel AVX2 kernel and the scalar per-pixel code give the same bytes (images, depths)
// and stats over a breathing cycle, for both scenes (the ex vivo one deforms and has
// highlights), colour and grey with noise, an odd width (scalar tail) and left-only frames.
TEST(Renderer, SimdKernelGivesTheBytesOfTheScalarPath) {
  const io::StereoCalibration calib = small_endoscope(333, 200, 360);
  std::size_t newton = 0;
  for (const SceneKind kind : {SceneKind::Phantom, SceneKind::ExVivo}) {
    SceneOptions so = quiet(kind, kind == SceneKind::Phantom ? 2 : 1);
    so.image_noise_sigma = 2.0;
    const Scene scene(so);
    for (const ColorMode colour : {ColorMode::Bgr, ColorMode::Grey}) {
      RenderOptions ro;
      ro.color = colour;
      StereoRenderer simd(scene, calib, ro), scalar(scene, calib, ro);
      scalar.set_simd(false);
      for (int t = 0; t < 14; ++t) {
        const double tf = 9.0 * t + 0.25;  // 14 phases over about one breathing cycle
        cv::Mat la, ra, lb, rb;
        if (t == 5 || t == 6) {
          simd.render_left(tf, la);
          scalar.render_left(tf, lb);
        } else {
          simd.render(tf, la, ra);
          scalar.render(tf, lb, rb);
          ASSERT_EQ(cv::norm(ra, rb, cv::NORM_INF), 0.0) << "right, frame " << t;
          ASSERT_EQ(std::memcmp(simd.depth(1).data, scalar.depth(1).data, simd.depth(1).total() * 4), 0);
        }
        ASSERT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0) << "left, frame " << t;
        ASSERT_EQ(std::memcmp(simd.depth(0).data, scalar.depth(0).data, simd.depth(0).total() * 4), 0);
      }
      EXPECT_EQ(simd.stats().newton_rays, scalar.stats().newton_rays);
      EXPECT_EQ(simd.stats().full_marches, scalar.stats().full_marches);
      EXPECT_EQ(simd.stats().risky_pixels, scalar.stats().risky_pixels);
      newton += simd.stats().newton_rays;
    }
  }
  EXPECT_GT(newton, 4u * 333u * 200u * 10u);  // most pixels took the Newton path
}

// An eye's region (set_region): its pixels are the bytes of a whole-image render (kernel and
// scalar path, colour and grey with noise, an odd width), the rest black with NaN depth, and
// fewer pixels are cast; a region reaching past the last one marches that frame (depths within
// 0.02 mm, grey within 2 levels of the whole-image render); an empty region renders all again.
TEST(Renderer, RegionOfAnEyeGivesTheBytesOfTheWholeImageThereAndBlackElsewhere) {
  const io::StereoCalibration calib = small_endoscope(333, 200, 360);
  SceneOptions so = quiet(SceneKind::Phantom, 2);
  so.image_noise_sigma = 2.0;
  const Scene scene(so);
  for (const ColorMode colour : {ColorMode::Bgr, ColorMode::Grey})
    for (const bool simd : {true, false}) {
      RenderOptions ro;
      ro.color = colour;
      StereoRenderer whole(scene, calib, ro), part(scene, calib, ro);
      part.set_simd(simd);
      cv::Mat lw, rw, lp, rp;
      whole.render(0.0, lw, rw);
      part.render(0.0, lp, rp);
      part.set_region(1, cv::Rect(37, 21, 150, 90));
      const cv::Rect r = part.region(1);
      EXPECT_EQ(r, cv::Rect(32, 16, 160, 96));  // grown to 16-pixel rows and columns
      EXPECT_EQ(part.region(0), cv::Rect(0, 0, 333, 200));
      auto check_frame = [&](const cv::Rect& r, int t, bool exact) {
        cv::Mat outside(rp.size(), CV_8U, cv::Scalar(255));
        outside(r).setTo(0);
        ASSERT_EQ(cv::norm(lw, lp, cv::NORM_INF), 0.0) << "left, frame " << t;
        const cv::Mat dw = whole.depth(1)(r), dp = part.depth(1)(r);
        if (exact) {
          ASSERT_EQ(cv::norm(rw(r), rp(r), cv::NORM_INF), 0.0) << "right, frame " << t;
          for (int y = 0; y < dw.rows; ++y)
            ASSERT_EQ(std::memcmp(dw.ptr(y), dp.ptr(y), dw.cols * 4), 0) << "depth row " << y << ", frame " << t;
        } else {
          EXPECT_LE(cv::norm(rw(r), rp(r), cv::NORM_INF), 2.0) << "right, frame " << t;
          cv::Mat finite = (dw == dw) & (dp == dp);
          EXPECT_LE(cv::norm(dw, dp, cv::NORM_INF, finite), 0.02) << "depth, frame " << t;
        }
        cv::Mat grey_p;
        if (rp.channels() == 3) cv::cvtColor(rp, grey_p, cv::COLOR_BGR2GRAY);
        else grey_p = rp;
        EXPECT_EQ(cv::countNonZero(grey_p & outside), 0) << "black outside, frame " << t;
        const cv::Mat dfull = part.depth(1);
        EXPECT_EQ(cv::countNonZero((dfull == dfull) & outside), 0) << "NaN depth outside, frame " << t;
      };
      const std::size_t px0 = part.stats().pixels;
      for (int t = 1; t < 8; ++t) {
        whole.render(9.0 * t, lw, rw);
        part.render(9.0 * t, lp, rp);
        check_frame(r, t, true);
      }
      EXPECT_EQ(part.stats().pixels - px0, 7u * (333u * 200u + 160u * 96u));
      // Moved past the pixels rendered last: that frame marches its region, then Newton again.
      part.set_region(1, cv::Rect(60, 40, 150, 90));
      const cv::Rect moved = part.region(1);
      const std::size_t marched = part.stats().full_marches;
      whole.render(80.0, lw, rw);
      part.render(80.0, lp, rp);
      EXPECT_GE(part.stats().full_marches - marched, static_cast<std::size_t>(moved.area()));
      check_frame(moved, 8, false);
      part.set_region(1, cv::Rect());
      EXPECT_EQ(part.region(1), cv::Rect(0, 0, 333, 200));
      whole.render(90.0, lw, rw);
      part.render(90.0, lp, rp);
      EXPECT_LE(cv::norm(rw, rp, cv::NORM_INF), 2.0);
    }
  StereoRenderer any(scene, calib);
  EXPECT_THROW(any.set_region(2, cv::Rect(0, 0, 8, 8)), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::sim
