#include <algorithm>
#include <cmath>
#include "mcscan/core/error.h"
#include "mcscan/reconstruction/loft.h"
#include "mcscan_test.h"
#include "synthetic.h"

namespace mcscan::reconstruction {
namespace {

TEST(Loft, EllipsoidVolumeAndOrientation) {
  const auto pose = geometry::make_isometry({0.2, 0.4, -0.1}, {30, 10, 70});
  const auto slices = test::ellipsoid_slices(7, 5, 9, -8.5, 8.5, 35, 300, pose);
  const Mesh m = loft(slices, {64});
  const MeshProperties p = analyse(m);
  EXPECT_TRUE(p.closed);
  EXPECT_TRUE(p.outward);
  EXPECT_FALSE(p.self_intersecting);
  const double exact = test::ellipsoid_volume_between(7, 5, 9, -8.5, 8.5);
  EXPECT_NEAR(p.volume_mm3, exact, 0.01 * exact);
  EXPECT_LT((p.centroid - pose.translation()).norm(), 0.01);
}

TEST(Loft, DenseJitteredSweepIsThinnedToTheSliceSpacing) {
  // A sweep sampled every 0.16 mm (4 mm/s at 25 Hz) with 0.25 mm of per-slice segmentation
  // jitter: the default thinning (slices >= 0.5 mm apart) lofts a clean closed mesh of the right
  // volume from about a third of the slices.
  auto slices = test::ellipsoid_slices(6, 5, 7, -6.8, 6.8, 86, 160);
  test::jitter_slices(slices, 0.25, 0.0075, 7);
  LoftOptions all;
  all.min_slice_spacing_mm = 0.0;
  const Mesh dense = loft(slices, all), thinned = loft(slices, {});
  EXPECT_GE(dense.vertices.size(), 86u * 64u);  // every ring (64 points each) kept
  EXPECT_LT(thinned.vertices.size(), dense.vertices.size() / 2);
  EXPECT_GT(thinned.vertices.size(), dense.vertices.size() / 4);
  const MeshProperties p = analyse(thinned);
  EXPECT_TRUE(p.closed);
  EXPECT_FALSE(p.self_intersecting);
  const double exact = test::ellipsoid_volume_between(6, 5, 7, -6.8, 6.8);
  EXPECT_NEAR(p.volume_mm3, exact, 0.05 * exact);
  LoftOptions bad;
  bad.min_slice_spacing_mm = -1;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

TEST(Loft, SlicesThatTurnWithTheProbeAreThinnedUntilTheyDoNotCross) {
  // A sphere (r = 5 mm) swept every 0.16 mm by a probe that tilts 20 degrees about the x axis
  // within 0.8 mm mid-sweep (it follows the surface normal, as in a session's scan): slices 0.5 mm
  // apart at their centres cross near the rim; the loft keeps only slices whose planes do not.
  const double r = 5.0;
  std::vector<Contour3d> slices;
  for (double z = -4.6; z <= 4.6; z += 0.16) {
    const double tilt = 20.0 * M_PI / 180.0 * std::clamp((z + 0.4) / 0.8, 0.0, 1.0);
    const Eigen::Vector3d n(0.0, std::sin(tilt), std::cos(tilt));
    const Eigen::Vector3d ex = Eigen::Vector3d::UnitX(), ey = n.cross(ex);
    const double d = z * n.z(), rho = std::sqrt(r * r - d * d);
    Contour3d c;
    for (int i = 0; i < 90; ++i) {
      const double a = 2.0 * M_PI * i / 90.0;
      c.push_back(d * n + rho * (std::cos(a) * ex + std::sin(a) * ey));
    }
    slices.push_back(c);
  }
  const MeshProperties p = analyse(loft(slices, {}));
  EXPECT_TRUE(p.closed);
  EXPECT_FALSE(p.self_intersecting);
  EXPECT_GT(p.volume_mm3, 0.85 * 4.0 / 3.0 * M_PI * r * r * r);  // caps cut the poles off a little
}

TEST(Loft, AlignsReversedAndShiftedContours) {
  auto slices = test::ellipsoid_slices(7, 5, 9, -8, 8, 17, 120);
  for (std::size_t k = 0; k < slices.size(); ++k) {
    auto& c = slices[k];
    std::rotate(c.begin(), c.begin() + (37 * k) % c.size(), c.end());  // start points differ
    if (k % 2) std::reverse(c.begin(), c.end());                        // and so do directions
  }
  const MeshProperties p = analyse(loft(slices, {64}));
  EXPECT_TRUE(p.closed);
  EXPECT_FALSE(p.self_intersecting);  // a twisted loft would fold over itself
  const double exact = test::ellipsoid_volume_between(7, 5, 9, -8, 8);
  EXPECT_NEAR(p.volume_mm3, exact, 0.015 * exact);
}

TEST(Loft, ConcaveContoursGetValidCaps) {
  // A crescent prism: the vertex centroid lies in the notch, so a centroid fan would fold over.
  // The disc r = 10 minus the disc r = 6 centred at (8, 0); the circles meet at (8, +-6).
  Contour3d crescent;
  const double a0 = std::atan2(6.0, 8.0);
  for (int i = 0; i < 80; ++i) {
    const double t = a0 + (2 * M_PI - 2 * a0) * i / 80;
    crescent.emplace_back(10 * std::cos(t), 10 * std::sin(t), 0);
  }
  for (int i = 0; i < 40; ++i) {  // (8, -6) -> (2, 0) -> (8, 6) along the inner circle
    const double t = 1.5 * M_PI - M_PI * i / 40;
    crescent.emplace_back(8 + 6 * std::cos(t), 6 * std::sin(t), 0);
  }
  Eigen::Vector3d n = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < crescent.size(); ++i) n += 0.5 * crescent[i].cross(crescent[(i + 1) % crescent.size()]);
  std::vector<Contour3d> slices;
  for (int k = 0; k <= 10; ++k) {
    Contour3d c = crescent;
    for (auto& p : c) p.z() = k;
    slices.push_back(c);
  }
  const MeshProperties p = analyse(loft(slices, {256}));
  EXPECT_TRUE(p.closed);
  EXPECT_TRUE(p.outward);
  EXPECT_FALSE(p.self_intersecting);
  EXPECT_NEAR(p.volume_mm3, n.norm() * 10, 0.02 * n.norm() * 10);
}

TEST(Wrap, EllipsoidIsWatertightAndCloseInSize) {
  const auto slices = test::ellipsoid_slices(7, 5, 9, -8.5, 8.5, 35, 300);
  const WrapResult w = wrap(slices);
  const MeshProperties p = analyse(w.mesh);
  EXPECT_TRUE(p.closed);
  EXPECT_FALSE(p.self_intersecting);
  EXPECT_NEAR(w.alpha_mm, 1.5 * 0.5, 1e-6);
  const double exact = test::ellipsoid_volume_between(7, 5, 9, -8.5, 8.5);
  EXPECT_NEAR(p.volume_mm3, exact, 0.05 * exact);
  EXPECT_LT(p.centroid.norm(), 0.1);
}

TEST(Wrap, DenseJitteredSweepIsOneSolidNotAHollowShell) {
  // Slices 0.16 mm apart with 0.25 mm of contour jitter (an automatic segmentation of a slow
  // sweep): with a small alpha the ball slips between neighbouring contours and carves the inside
  // (a hollow shell); the sections' interior points keep the wrap one solid.
  auto slices = test::ellipsoid_slices(6, 5, 7, -6.8, 6.8, 86, 160);
  test::jitter_slices(slices, 0.25, 0.0, 11);
  const double exact = test::ellipsoid_volume_between(6, 5, 7, -6.8, 6.8);
  WrapOptions opt;
  opt.alpha_mm = 0.87;
  const MeshProperties p = analyse(wrap(slices, opt).mesh);
  EXPECT_TRUE(p.closed);
  // The outer shell wraps the jitter's envelope (~0.3 mm beyond the true surface): a little
  // larger than the ellipsoid; a hollow shell would be a fraction of it.
  EXPECT_GT(p.volume_mm3, 0.95 * exact);
  EXPECT_LT(p.volume_mm3, 1.25 * exact);
}

TEST(Loft, BadContoursAreRejected) {
  auto slices = test::ellipsoid_slices(7, 5, 9, -8, 8, 5, 40);
  EXPECT_THROW(loft({slices[0]}), InvalidArgument);  // one slice
  auto two = slices;
  two[2].resize(2);
  EXPECT_THROW(loft(two), InvalidArgument);  // fewer than 3 points
  auto empty = slices;
  empty[1].clear();
  EXPECT_THROW(loft(empty), InvalidArgument);
  auto flat = slices;
  for (auto& p : flat[3]) p = flat[3][0] + (p - flat[3][0]).dot(Eigen::Vector3d::UnitX()) * Eigen::Vector3d::UnitX();
  EXPECT_THROW(loft(flat), InvalidArgument);  // collinear: no area
  auto bow = slices;  // a figure-of-eight
  std::swap(bow[2][5], bow[2][25]);
  try {
    loft(bow);
    FAIL() << "expected InvalidArgument";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "slice 2");
    EXPECT_NE(std::string(e.what()).find("intersects itself"), std::string::npos);
  }
  auto nan = slices;
  nan[0][0].x() = std::nan("");
  EXPECT_THROW(loft(nan), InvalidArgument);
  EXPECT_THROW(loft(slices, {3}), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::reconstruction
