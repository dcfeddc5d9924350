// The simulated scene: names and validation, poses in the documented ranges, Eq. (1) motion with
// the paper's profiles, jitter, deformation, tumours, determinism.
#include <cmath>
#include <numeric>

#include "mcscan/core/error.h"
#include "mcscan/sim/scene.h"
#include "mcscan_test.h"

namespace mcscan::sim {
namespace {

SceneOptions options(SceneKind kind = SceneKind::Phantom, int variant = 1, int profile = 2, Axis axis = Axis::Z,
                     std::uint64_t seed = 1) {
  SceneOptions o;
  o.kind = kind;
  o.variant = variant;
  o.profile = profile;
  o.axis = axis;
  o.seed = seed;
  return o;
}

TEST(SceneNames, ParseAndFormatRoundTrip) {
  for (const char* n : {"phantom", "phantom2", "exvivo"}) {
    const SceneName s = parse_scene_name(n);
    EXPECT_EQ(format_scene_name(s.kind, s.variant), n);
  }
  EXPECT_EQ(parse_scene_name("phantom1").variant, 1);
  EXPECT_EQ(parse_scene_name("Ex-Vivo").kind, SceneKind::ExVivo);
  EXPECT_EQ(parse_axis("Y"), Axis::Y);
  EXPECT_EQ(to_string(Axis::X), "x");
  try {
    parse_scene_name("liver");
    FAIL() << "no throw";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "scene");
    EXPECT_THAT(e.what(), ::testing::HasSubstr("liver"));
  }
  EXPECT_THROW(parse_axis("w"), InvalidArgument);
}

TEST(SceneOptions, ValidateNamesTheField) {
  auto expect_field = [](SceneOptions o, const std::string& field) {
    try {
      o.validate();
      ADD_FAILURE() << "no throw for " << field;
    } catch (const InvalidArgument& e) {
      EXPECT_EQ(e.field(), field);
    }
  };
  SceneOptions o = options();
  o.profile = 4;
  expect_field(o, "profile");
  o = options();
  o.variant = 3;
  expect_field(o, "variant");
  o = options(SceneKind::ExVivo, 2);
  expect_field(o, "variant");
  o = options();
  o.image_noise_sigma = -1;
  expect_field(o, "image_noise_sigma");
  o = options();
  o.period_jitter = std::nan("");
  expect_field(o, "period_jitter");
  o = options();
  o.deformation_mm = 10;
  expect_field(o, "deformation_mm");
  o = options();
  o.fps = 0;
  expect_field(o, "fps");
  EXPECT_THROW(Scene{o}, InvalidArgument);
}

TEST(Scene, GroundTruthFollowsThePaperProfiles) {
  const double tau[] = {75, 125, 125}, b[] = {3, 3, 5};
  for (int p = 1; p <= 3; ++p) {
    const Scene s(options(SceneKind::Phantom, 1, p));
    const auto& m = s.truth();
    EXPECT_DOUBLE_EQ(m.tau_frames, tau[p - 1]);
    EXPECT_DOUBLE_EQ(m.b_mm, b[p - 1]);
    EXPECT_EQ(m.n, 3);
    EXPECT_DOUBLE_EQ(m.z0_mm, 0.0);
    EXPECT_GE(m.phi_rad, 0.0);
    EXPECT_LT(m.phi_rad, M_PI);
    // Without jitter the applied offset is exactly Eq. (1).
    for (double t = 0; t < 600; t += 7.3) EXPECT_NEAR(s.offset_mm(t), m.at_frame(t), 1e-12);
    // Over 12 s the offset spans [-b, 0]: 0 at exhale, -b at full inhale.
    double lo = 1e9, hi = -1e9;
    for (double t = 0; t < 300; t += 0.05) {
      lo = std::min(lo, s.offset_mm(t));
      hi = std::max(hi, s.offset_mm(t));
    }
    EXPECT_NEAR(hi, 0.0, 1e-9);
    EXPECT_NEAR(lo, -b[p - 1], 1e-5);
    const auto ex = s.exhale_frames(0, 600);
    ASSERT_GE(ex.size(), 4u);
    for (std::size_t i = 1; i < ex.size(); ++i) EXPECT_NEAR(ex[i] - ex[i - 1], tau[p - 1], 1e-9);
    for (double t : ex) EXPECT_NEAR(s.offset_mm(t), 0.0, 1e-12);
    for (double t : m.inhale_frames(0, 600)) EXPECT_NEAR(s.offset_mm(t), -b[p - 1], 1e-9);
  }
}

TEST(Scene, DisplacementIsAlongTheDeviceAxisRelativeToFrameZero) {
  for (Axis axis : {Axis::X, Axis::Y, Axis::Z}) {
    const Scene s(options(SceneKind::Phantom, 1, 3, axis, 7));
    const Eigen::Vector3d d = s.direction_in_cam();
    EXPECT_NEAR(d.norm(), 1.0, 1e-12);
    const int i = axis == Axis::X ? 0 : axis == Axis::Y ? 1 : 2;
    EXPECT_THAT(d, test::IsNearVector(Eigen::Vector3d(s.cam_from_device().col(i)), 1e-12));
    EXPECT_THAT(s.displacement_in_cam(0.0), test::IsNearVector(Eigen::Vector3d::Zero(), 1e-12));
    for (double t : {13.0, 40.0, 99.5}) {
      const Eigen::Vector3d disp = s.displacement_in_cam(t);
      EXPECT_NEAR(disp.cross(d).norm(), 0.0, 1e-12);
      EXPECT_NEAR(disp.dot(d), s.offset_mm(t) - s.offset_mm(0), 1e-12);
      // The rigid pose moves by the same vector: P_t - P_0 for every tissue point.
      const Eigen::Vector3d p0 = s.point_in_cam(3.0, -4.0, 0.0), pt = s.point_in_cam(3.0, -4.0, t);
      EXPECT_THAT(Eigen::Vector3d(pt - p0), test::IsNearVector(disp, 1e-9));
    }
  }
  // The device rotation is part of the scene: different seeds, different directions.
  const Scene a(options(SceneKind::Phantom, 1, 2, Axis::Z, 1)), b(options(SceneKind::Phantom, 1, 2, Axis::Z, 2));
  EXPECT_GT((a.direction_in_cam() - b.direction_in_cam()).norm(), 1e-3);
}

TEST(Scene, TissuePoseIsInTheEndoscopeWorkingRange) {
  for (std::uint64_t seed = 1; seed <= 20; ++seed)
    for (auto kind : {SceneKind::Phantom, SceneKind::ExVivo}) {
      const Scene s(options(kind, 1, 2, Axis::Z, seed));
      const Eigen::Isometry3d& c = s.cam_from_surface_ref();
      const Eigen::Vector3d top = c * s.surface_point(0, 0);
      EXPECT_GE(top.z(), 50.0);
      EXPECT_LE(top.z(), 70.0);
      // Tilt: angle between the surface normal at the origin (toward the camera) and -z of C.
      const Eigen::Vector3d n = c.linear() * Eigen::Vector3d::UnitZ();
      const double tilt = std::acos(std::clamp(-n.z(), -1.0, 1.0)) * 180.0 / M_PI;
      EXPECT_GE(tilt, 15.0 - 1e-9);
      EXPECT_LE(tilt, 25.0 + 1e-9);
      EXPECT_NEAR(c.linear().determinant(), 1.0, 1e-12);
    }
}

TEST(Scene, SurfaceNormalMatchesTheHeightField) {
  const Scene s(options(SceneKind::Phantom, 2));
  for (double x = -28; x <= 28; x += 7)
    for (double y = -22; y <= 22; y += 5.5) {
      const double e = 1e-5;
      const double gx = (s.height_mm(x + e, y) - s.height_mm(x - e, y)) / (2 * e);
      const double gy = (s.height_mm(x, y + e) - s.height_mm(x, y - e)) / (2 * e);
      EXPECT_NEAR(s.height_gradient(x, y).x(), gx, 1e-6);
      EXPECT_NEAR(s.height_gradient(x, y).y(), gy, 1e-6);
      const Eigen::Vector3d n = s.surface_normal(x, y);
      EXPECT_NEAR(n.norm(), 1.0, 1e-12);
      EXPECT_GT(n.z(), 0.0);
      EXPECT_NEAR(n.x() / n.z(), -gx, 1e-6);
      EXPECT_LE(s.height_gradient(x, y).norm(), s.max_slope());
    }
  // Organ about 60 x 50 mm on a flat tray.
  EXPECT_TRUE(s.on_tissue(0, 0));
  EXPECT_FALSE(s.on_tissue(40, 0));
  EXPECT_DOUBLE_EQ(s.height_mm(45, 40), s.tray_height_mm());
  EXPECT_GT(s.height_mm(0, 0) - s.tray_height_mm(), 8.0);
}

TEST(Scene, AlbedoIsDeterministicTexturedAndDarkerForExVivo) {
  const Scene a(options()), b(options()), c(options(SceneKind::Phantom, 1, 2, Axis::Z, 99));
  const Scene ex(options(SceneKind::ExVivo));
  double diff_seed = 0, sum_p = 0, sum_e = 0, sq_p = 0, sq_e = 0;
  int n = 0;
  for (double x = -15; x <= 15; x += 0.37)
    for (double y = -12; y <= 12; y += 0.41) {
      EXPECT_EQ(a.albedo(x, y), b.albedo(x, y));
      diff_seed += std::abs(a.albedo(x, y) - c.albedo(x, y));
      const double p = a.albedo(x, y), e = ex.albedo(x, y);
      EXPECT_GE(p, 0.0);
      EXPECT_LE(p, 1.0);
      sum_p += p;
      sq_p += p * p;
      sum_e += e;
      sq_e += e * e;
      ++n;
    }
  EXPECT_GT(diff_seed / n, 0.02);
  const double mean_p = sum_p / n, mean_e = sum_e / n;
  const double sd_p = std::sqrt(sq_p / n - mean_p * mean_p), sd_e = std::sqrt(sq_e / n - mean_e * mean_e);
  EXPECT_GT(sd_p, 0.05) << "phantom texture too weak for stereo / optical flow";
  EXPECT_GT(sd_e, 0.03);
  EXPECT_LT(sd_e, sd_p) << "ex vivo has less texture";
  // Darker: albedo times tint (the red channel dominates for both).
  EXPECT_LT(mean_e * ex.material().tint_bgr.mean(), 0.7 * mean_p * a.material().tint_bgr.mean());
  EXPECT_GT(ex.material().specular, 5 * a.material().specular);
}

TEST(Scene, TumoursAreInsideTheTissueAndDifferBetweenPhantoms) {
  for (auto [kind, variant] : {std::pair{SceneKind::Phantom, 1}, {SceneKind::Phantom, 2}, {SceneKind::ExVivo, 1}}) {
    const Scene s(options(kind, variant));
    ASSERT_FALSE(s.tumours().empty());
    for (const Tumour& t : s.tumours()) {
      EXPECT_GE(2 * t.radii_mm.minCoeff(), 8.0);
      EXPECT_LE(2 * t.radii_mm.maxCoeff(), 15.0 + 1e-9);
      const Eigen::Vector3d c = t.surface_from_tumour.translation();
      const double depth = s.height_mm(c.x(), c.y()) - c.z();
      EXPECT_GE(depth, 8.0);
      EXPECT_LE(depth, 20.0);
      EXPECT_TRUE(t.contains(c));
      EXPECT_TRUE(s.on_tissue(c.x(), c.y()));
      // Every surface point above the tumour is outside it (the tumour is buried).
      for (double dx = -8; dx <= 8; dx += 1)
        for (double dy = -8; dy <= 8; dy += 1)
          EXPECT_FALSE(t.contains(s.surface_point(c.x() + dx, c.y() + dy)));
    }
  }
  const Scene p1(options(SceneKind::Phantom, 1)), p2(options(SceneKind::Phantom, 2));
  EXPECT_GT((p1.tumours()[0].radii_mm - p2.tumours()[0].radii_mm).norm() +
                (p1.tumours()[0].surface_from_tumour.translation() - p2.tumours()[0].surface_from_tumour.translation()).norm(),
            1.0);
  EXPECT_GT(std::abs(p1.height_mm(10, 10) - p2.height_mm(10, 10)), 0.1) << "the two phantoms differ in shape";
}

TEST(Scene, JitterVariesPeriodAndAmplitudePerCycle) {
  SceneOptions o = options(SceneKind::Phantom, 1, 2);
  o.period_jitter = 0.05;
  o.amplitude_jitter = 0.1;
  const Scene s(o);
  const auto ex = s.exhale_frames(0, 125 * 400);
  ASSERT_GT(ex.size(), 300u);
  std::vector<double> periods;
  for (std::size_t i = 1; i < ex.size(); ++i) periods.push_back(ex[i] - ex[i - 1]);
  const double mean = std::accumulate(periods.begin(), periods.end(), 0.0) / periods.size();
  double var = 0;
  for (double p : periods) var += (p - mean) * (p - mean);
  const double sd = std::sqrt(var / periods.size());
  EXPECT_NEAR(mean, 125.0, 2.0);
  EXPECT_NEAR(sd / 125.0, 0.05, 0.015);
  // Amplitude: the minimum of each cycle differs from cycle to cycle; still 0 at every exhale.
  std::vector<double> minima;
  for (std::size_t i = 1; i < 40; ++i) {
    double lo = 0;
    for (double t = ex[i - 1]; t < ex[i]; t += 0.25) lo = std::min(lo, s.offset_mm(t));
    minima.push_back(-lo);
    EXPECT_NEAR(s.offset_mm(ex[i]), 0.0, 1e-9);
  }
  const auto [mn, mx] = std::minmax_element(minima.begin(), minima.end());
  EXPECT_GT(*mx - *mn, 0.3);
  EXPECT_NEAR(std::accumulate(minima.begin(), minima.end(), 0.0) / minima.size(), 3.0, 0.3);
  // The reported ground truth stays the nominal model.
  EXPECT_DOUBLE_EQ(s.truth().tau_frames, 125.0);
  EXPECT_DOUBLE_EQ(s.truth().b_mm, 3.0);
}

TEST(Scene, DeformationIsSmallSmoothAndBreathes) {
  SceneOptions o = options(SceneKind::ExVivo, 1, 3);
  o.deformation_mm = 0.8;
  const Scene s(o);
  const auto ex = s.exhale_frames(0, 400);
  const auto in = s.truth().inhale_frames(0, 400);
  ASSERT_FALSE(ex.empty());
  ASSERT_FALSE(in.empty());
  EXPECT_NEAR(s.deformation_mm(0, 0, ex[0]), 0.0, 1e-12);
  double peak = 0;
  for (double x = -30; x <= 30; x += 1)
    for (double y = -25; y <= 25; y += 1) {
      const double d = s.deformation_mm(x, y, in[0]);
      EXPECT_GE(d, 0.0);
      EXPECT_LE(d, 0.8 + 1e-12);
      peak = std::max(peak, d);
      // point_in_cam = rigid pose * (x, y, h + deformation)
      const Eigen::Vector3d expect = s.cam_from_surface(in[0]) * Eigen::Vector3d(x, y, s.height_mm(x, y) + d);
      EXPECT_THAT(s.point_in_cam(x, y, in[0]), test::IsNearVector(expect, 1e-9));
    }
  EXPECT_GT(peak, 0.6);
  EXPECT_DOUBLE_EQ(s.deformation_mm(40, 0, in[0]), 0.0) << "the tray does not deform";
}

}  // namespace
}  // namespace mcscan::sim
