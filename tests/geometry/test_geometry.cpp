#include <random>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/geometry/us_image.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::geometry;
using mcscan::test::IsNearPose;
using mcscan::test::IsNearVector;

namespace {
Isometry3d random_pose(std::mt19937& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  return make_isometry(Vector3d(n(rng), n(rng), n(rng)), 50.0 * Vector3d(n(rng), n(rng), n(rng)));
}
}  // namespace

TEST(Transforms, InverseComposesToIdentity) {
  std::mt19937 rng(1);
  for (int i = 0; i < 200; ++i) {
    const Isometry3d b_from_a = random_pose(rng);
    EXPECT_THAT(Isometry3d(b_from_a * b_from_a.inverse()), IsNearPose(Isometry3d::Identity(), 1e-12, 1e-9));
    EXPECT_THAT(Isometry3d(b_from_a.inverse() * b_from_a), IsNearPose(Isometry3d::Identity(), 1e-12, 1e-9));
  }
}

TEST(Transforms, CompositionChainMapsPointsThroughFrames) {
  std::mt19937 rng(2);
  for (int i = 0; i < 200; ++i) {
    const Isometry3d b_from_a = random_pose(rng), c_from_b = random_pose(rng), d_from_c = random_pose(rng);
    const Vector3d p_in_a = 10.0 * Vector3d::Random();
    const Vector3d p_in_d = d_from_c * (c_from_b * (b_from_a * p_in_a));
    const Isometry3d d_from_a = d_from_c * c_from_b * b_from_a;
    EXPECT_THAT(Vector3d(d_from_a * p_in_a), IsNearVector(p_in_d, 1e-9));
    // (d_from_a)^-1 == a_from_b * b_from_c * c_from_d
    EXPECT_THAT(Isometry3d(d_from_a.inverse()),
                IsNearPose(Isometry3d(b_from_a.inverse() * c_from_b.inverse() * d_from_c.inverse()), 1e-12, 1e-9));
  }
}

TEST(Transforms, MatrixRoundTripAndRowMajorText) {
  std::mt19937 rng(3);
  const Isometry3d t = random_pose(rng);
  const Isometry3d back = isometry_from_matrix(matrix_from_isometry(t));
  EXPECT_THAT(back, IsNearPose(t, 1e-12, 1e-12));
  const Matrix4d m = parse_matrix_row_major(format_matrix_row_major(t.matrix()));
  EXPECT_LT((m - t.matrix()).cwiseAbs().maxCoeff(), 1e-8);
  // Row-major: the 4th number is the x translation.
  const Matrix4d p = parse_matrix_row_major("1 0 0 5  0 1 0 6  0 0 1 7  0 0 0 1");
  EXPECT_DOUBLE_EQ(p(0, 3), 5.0);
  EXPECT_DOUBLE_EQ(p(2, 3), 7.0);
}

TEST(Transforms, RejectsNonRigidAndMalformedMatrices) {
  Matrix4d m = Matrix4d::Identity();
  m(0, 0) = 2.0;
  EXPECT_THROW(isometry_from_matrix(m, "M"), InvalidArgument);
  m = Matrix4d::Identity();
  m(3, 0) = 1.0;
  EXPECT_THROW(isometry_from_matrix(m), InvalidArgument);
  m = Matrix4d::Identity();
  m(0, 0) = -1.0;  // reflection
  EXPECT_THROW(isometry_from_matrix(m), InvalidArgument);
  EXPECT_THROW(parse_matrix_row_major("1 0 0"), InvalidArgument);
  EXPECT_THROW(parse_matrix_row_major("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 x"), InvalidArgument);
  EXPECT_THROW(parse_matrix_row_major("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 1"), InvalidArgument);
  EXPECT_THROW(parse_matrix_row_major("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 nan"), InvalidArgument);
}

TEST(Transforms, RotationAndTranslationError) {
  const Isometry3d a = make_isometry(Vector3d(0, 0, 0.3), Vector3d(1, 2, 3));
  const Isometry3d b = make_isometry(Vector3d(0, 0, 0.3 + 0.01), Vector3d(1, 2, 7));
  EXPECT_NEAR(rotation_error_rad(a, b), 0.01, 1e-12);
  EXPECT_NEAR(translation_error_mm(a, b), 4.0, 1e-12);
  EXPECT_NEAR(rotation_error_rad(a, a), 0.0, 1e-15);
  const PoseError e = pose_error(a, b);
  EXPECT_NEAR(e.rotation_deg, 0.01 * 180 / M_PI, 1e-9);
}

TEST(Transforms, InterpolationHitsEndpointsAndMidpoint) {
  const Isometry3d a = make_isometry(Vector3d(0, 0, 0), Vector3d(0, 0, 0));
  const Isometry3d b = make_isometry(Vector3d(0, 0, 1.0), Vector3d(10, 0, 0));
  EXPECT_THAT(interpolate(a, b, 0.0), IsNearPose(a, 1e-12, 1e-12));
  EXPECT_THAT(interpolate(a, b, 1.0), IsNearPose(b, 1e-12, 1e-12));
  const Isometry3d mid = interpolate(a, b, 0.5);
  EXPECT_NEAR(rotation_error_rad(a, mid), 0.5, 1e-12);
  EXPECT_NEAR(mid.translation().x(), 5.0, 1e-12);
}

TEST(UsImage, ScaledMappingRoundTripsAndMatrixFormMatches) {
  const Isometry3d plane = make_isometry(Vector3d(0.1, -0.2, 0.3), Vector3d(-20, 1, 3));
  const TransducerFromUsImage t(plane, 0.08, 0.1);
  const UsPixel px{120.5, 300.0};
  const Vector3d p_in_d = t * px;
  const UsPixel back = t.pixel_of(p_in_d);
  EXPECT_NEAR(back.u, px.u, 1e-9);
  EXPECT_NEAR(back.v, px.v, 1e-9);
  EXPECT_NEAR(t.out_of_plane_mm(p_in_d), 0.0, 1e-9);
  const Eigen::Vector4d h = t.matrix() * Eigen::Vector4d(px.u, px.v, 0, 1);
  EXPECT_THAT(Vector3d(h.head<3>()), IsNearVector(p_in_d, 1e-9));
  const TransducerFromUsImage u = TransducerFromUsImage::from_matrix(t.matrix());
  EXPECT_NEAR(u.spacing_u_mm(), 0.08, 1e-12);
  EXPECT_NEAR(u.spacing_v_mm(), 0.1, 1e-12);
  EXPECT_THAT(u.transducer_from_us_plane(), IsNearPose(plane, 1e-9, 1e-9));
  // A pixel 10 columns over is 10 * spacing_u mm away.
  EXPECT_NEAR((t * UsPixel{130.5, 300.0} - p_in_d).norm(), 0.8, 1e-9);
}

TEST(UsImage, RejectsShearAndZeroSpacing) {
  Matrix4d m = Matrix4d::Identity();
  m(0, 1) = 0.5;
  EXPECT_THROW(TransducerFromUsImage::from_matrix(m), InvalidArgument);
  m = Matrix4d::Identity();
  m(0, 0) = 0;
  EXPECT_THROW(TransducerFromUsImage::from_matrix(m), InvalidArgument);
  EXPECT_THROW(TransducerFromUsImage(Isometry3d::Identity(), 0.0, 1.0), InvalidArgument);
}
