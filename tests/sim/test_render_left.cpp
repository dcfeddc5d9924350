// render_left gives the left image render() gives, and a later stereo render after left-only
// frames still matches one that rendered every frame.
#include "mcscan/sim/scene.h"
#include "mcscan/sim/stereo_renderer.h"
#include "mcscan_test.h"

using namespace mcscan;

TEST(RenderLeft, MatchesTheLeftImageOfAStereoRenderAndKeepsTheRightEyeCorrect) {
  sim::SceneOptions so;
  so.profile = 1;
  const sim::Scene scene(so);
  const io::StereoCalibration calib = sim::make_endoscope_calibration(sim::EndoscopeOptions{});
  sim::StereoRenderer a(scene, calib), b(scene, calib);
  cv::Mat la, ra, lb, rb;
  a.render(0.0, la, ra);
  b.render(0.0, lb, rb);
  for (int t = 1; t <= 10; ++t) {
    a.render_left(t, la);
    b.render(t, lb, rb);
    EXPECT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0) << "frame " << t;
  }
  // After ten left-only frames (a quarter of a 3 s breathing cycle) the right eye is right again.
  a.render(11.0, la, ra);
  b.render(11.0, lb, rb);
  EXPECT_EQ(cv::norm(la, lb, cv::NORM_INF), 0.0);
  EXPECT_LE(cv::norm(ra, rb, cv::NORM_INF), 3.0);
  cv::Mat da, db;
  cv::absdiff(a.depth(1), b.depth(1), da);
  cv::patchNaNs(da, 0.0);
  EXPECT_LT(cv::norm(da, cv::NORM_INF), 0.05);  // mm
}
