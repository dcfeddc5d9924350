// tissue_feedback "measured": the residual line against the model, its gates and its fade.
#include <cmath>

#include "mcscan/core/error.h"
#include "mcscan/live/measured_tissue.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::live;

namespace {
const MeasuredTissue::Model kModel = [](double t) { return 1.5 * std::sin(t / 20.0); };
}

TEST(MeasuredTissue, ResidualLineFollowsTheTissueWhereTheModelMissesIt) {
  MeasuredTissue m;
  EXPECT_EQ(m.residual(0, kModel), std::make_pair(0.0, 0.0));  // nothing measured: the model
  for (int t = 0; t < 10; ++t) EXPECT_TRUE(m.add(t, kModel(t) + 0.02 * t, kModel));  // the breath drifts off the model
  const auto [r, slope] = m.residual(10, kModel);
  EXPECT_NEAR(r, 0.2, 1e-9);
  EXPECT_NEAR(slope, 0.02, 1e-9);
  EXPECT_EQ(m.accepted(), 10u);
}

TEST(MeasuredTissue, RejectsAFrameThatDisagreesWithTheLineAndTheModel) {
  MeasuredTissue m;
  for (int t = 0; t < 5; ++t) m.add(t, kModel(t) + 0.1, kModel);
  EXPECT_FALSE(m.add(5, kModel(5) + 0.9, kModel));  // a highlight dragged the region: 0.8 mm off the line
  EXPECT_NEAR(m.residual(5, kModel).first, 0.1, 1e-9);
  EXPECT_TRUE(m.add(6, kModel(6) + 0.11, kModel));
  MeasuredTissueOptions o;
  o.max_residual_mm = 1.0;
  MeasuredTissue g(o);
  EXPECT_FALSE(g.add(0, kModel(0) + 1.2, kModel));  // farther from the model than a breath departs
  EXPECT_EQ(g.rejected(), 1u);
  EXPECT_EQ(g.residual(0, kModel).first, 0.0);
}

TEST(MeasuredTissue, RelocksWhenConsistentMeasurementsKeepDisagreeing) {
  MeasuredTissue m;  // relock_after 3
  for (int t = 0; t < 5; ++t) m.add(t, kModel(t), kModel);
  EXPECT_FALSE(m.add(5, kModel(5) + 0.6, kModel));
  EXPECT_FALSE(m.add(6, kModel(6) + 0.6, kModel));
  EXPECT_TRUE(m.add(7, kModel(7) + 0.6, kModel));  // three in a row that agree with each other
  EXPECT_NEAR(m.residual(7, kModel).first, 0.6, 1e-9);
  // Scattered ones never relock.
  MeasuredTissue s;
  for (int t = 0; t < 5; ++t) s.add(t, kModel(t), kModel);
  for (int t = 5; t < 20; ++t) EXPECT_FALSE(s.add(t, kModel(t) + (t % 2 ? 0.5 : 1.6), kModel)) << t;
}

TEST(MeasuredTissue, WithoutFreshMeasurementsTheResidualFadesToTheModelWithoutAJump) {
  MeasuredTissue m;  // max_age 3, fade 12 frames
  for (int t = 0; t < 3; ++t) m.add(t, kModel(t) + 0.5, kModel);
  EXPECT_NEAR(m.residual(5, kModel).first, 0.5, 1e-9);  // carried over the max age
  const double just_after = m.residual(5.01, kModel).first;
  EXPECT_NEAR(just_after, 0.5, 0.001);  // continuous
  EXPECT_NEAR(m.residual(5 + 12, kModel).first, 0.5 / std::exp(1.0), 1e-9);
  EXPECT_LT(std::abs(m.residual(100, kModel).first), 0.001);
  // A later measurement starts a new line (the old one is stale), without the gate.
  EXPECT_TRUE(m.add(100, kModel(100) - 0.7, kModel));
  EXPECT_NEAR(m.residual(100, kModel).first, -0.7, 1e-9);
}

TEST(MeasuredTissue, OptionsAndInputsAreChecked) {
  MeasuredTissueOptions o;
  o.gate_mm = 0;
  EXPECT_THROW(MeasuredTissue{o}, InvalidArgument);
  o = {};
  o.frames = 0;
  EXPECT_THROW(MeasuredTissue{o}, InvalidArgument);
  MeasuredTissue m;
  EXPECT_THROW(m.add(NAN, 0, kModel), InvalidArgument);
}
