// Our Farneback flow (shared expansions) against cv::calcOpticalFlowFarneback on real image pairs.
#include <filesystem>
#include <functional>
#include <thread>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "mcscan/core/error.h"
#include "mcscan/motion/farneback.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::motion;

namespace {

const std::string kOpencvData = "/usr/share/doc/opencv-doc/examples/data/";
const std::string kVispCube = "/usr/share/visp-images-data/ViSP-images/cube/";

struct Pair {
  std::string name;
  cv::Mat a, b;
};

// Real pairs: the basketball frames (opencv-doc) whole and as the estimator's window size, and two
// frames of ViSP's cube sequence.
std::vector<Pair> real_pairs() {
  std::vector<Pair> out;
  const cv::Mat b1 = cv::imread(kOpencvData + "basketball1.png", cv::IMREAD_GRAYSCALE);
  const cv::Mat b2 = cv::imread(kOpencvData + "basketball2.png", cv::IMREAD_GRAYSCALE);
  if (!b1.empty() && !b2.empty()) {
    out.push_back({"basketball 640x480", b1, b2});
    const cv::Rect win(250, 180, 170, 141);  // fit-motion's flow window is ~170x141
    out.push_back({"basketball window 170x141", b1(win).clone(), b2(win).clone()});
  }
  const cv::Mat c0 = cv::imread(kVispCube + "image.0000.pgm", cv::IMREAD_GRAYSCALE);
  const cv::Mat c2 = cv::imread(kVispCube + "image.0002.pgm", cv::IMREAD_GRAYSCALE);
  if (!c0.empty() && !c2.empty()) out.push_back({"ViSP cube 0-2", c0, c2});
  return out;
}

double max_diff(const cv::Mat& x, const cv::Mat& y) { return cv::norm(x, y, cv::NORM_INF); }

}  // namespace

// The flow from shared pyramids equals OpenCV's, cold and warm-started, forward and backward,
// for the estimator's settings and for OpenCV's defaults with poly_n 7.
TEST(Farneback, MatchesOpenCvOnRealImages) {
  const auto pairs = real_pairs();
  if (pairs.empty()) GTEST_SKIP() << "opencv-doc and visp-images-data not installed";
  struct Setting {
    FarnebackSettings s;
    int iterations;
  };
  FarnebackSettings wide;
  wide.levels = 4;
  wide.winsize = 21;
  wide.poly_n = 7;
  wide.poly_sigma = 1.5;
  for (const auto& [s, iters] : {Setting{FarnebackSettings{}, 2}, Setting{wide, 3}}) {
    for (const auto& p : pairs) {
      FarnebackPyramid pa, pb;
      pa.build(p.a, s);
      pb.build(p.b, s);
      cv::Mat ours, theirs;
      farneback_flow(pa, pb, ours, iters, false);
      cv::calcOpticalFlowFarneback(p.a, p.b, theirs, s.pyr_scale, s.levels, s.winsize, iters, s.poly_n, s.poly_sigma, 0);
      ASSERT_EQ(ours.size(), p.a.size());
      EXPECT_LE(max_diff(ours, theirs), 1e-4) << p.name << ": cold start";
      EXPECT_GT(cv::norm(theirs, cv::NORM_L1), 0.0) << p.name << ": the pair moves";
      // Warm start (what the estimator does from the second frame) and the backward flow from
      // the same two pyramids.
      cv::Mat ours_b = -ours, theirs_b = -theirs;
      farneback_flow(pb, pa, ours_b, 1, true);
      cv::calcOpticalFlowFarneback(p.b, p.a, theirs_b, s.pyr_scale, s.levels, s.winsize, 1, s.poly_n, s.poly_sigma,
                                   cv::OPTFLOW_USE_INITIAL_FLOW);
      EXPECT_LE(max_diff(ours_b, theirs_b), 1e-4) << p.name << ": backward, warm";
      const cv::Mat same = (ours_b == theirs_b);  // per component
      const double exact = static_cast<double>(cv::countNonZero(same.reshape(1))) / static_cast<double>(2 * ours_b.total());
      RecordProperty(p.name + " identical components", std::to_string(exact));
      EXPECT_GT(exact, 0.99) << p.name;
    }
  }
}

// Two parts of one pyramid expanded separately (two threads) give the same pyramid.
TEST(Farneback, ExpansionInPartsIsTheSame) {
  const auto pairs = real_pairs();
  if (pairs.empty()) GTEST_SKIP() << "opencv-doc and visp-images-data not installed";
  const FarnebackSettings s;
  FarnebackPyramid whole, parts;
  whole.build(pairs[0].a, s);
  parts.prepare(pairs[0].a, s);
  parts.expand(1, 2);
  parts.expand(0, 2);
  ASSERT_EQ(whole.levels(), parts.levels());
  ASSERT_EQ(whole.levels(), 4);  // 640x480: 3 levels above the image
  FarnebackPyramid by_level;  // level by level, coarsest first (the estimator's two-thread order)
  by_level.prepare(pairs[0].a, s);
  for (int k = by_level.levels() - 1; k >= 0; --k) by_level.expand_level(k);
  FarnebackPyramid bands;  // level 0 in row bands, out of order (two threads take bands as they come)
  bands.prepare(pairs[0].a, s);
  for (int k = bands.levels() - 1; k > 0; --k) bands.expand_level(k);
  for (int b : {5, 0, 7, 2, 1, 6, 3, 4}) bands.expand_level(0, b, 8);
  for (int k = 0; k < whole.levels(); ++k) {
    EXPECT_EQ(max_diff(whole.coefficients(k), parts.coefficients(k)), 0.0) << "level " << k;
    EXPECT_EQ(max_diff(whole.coefficients(k), by_level.coefficients(k)), 0.0) << "level " << k;
    EXPECT_EQ(max_diff(whole.coefficients(k), bands.coefficients(k)), 0.0) << "level " << k;
  }
  EXPECT_THROW(bands.expand_level(0, 8, 8), InvalidArgument);
  // The estimator's window size has fewer levels (a level is at least 32 px).
  FarnebackPyramid small;
  small.build(pairs[0].a(cv::Rect(0, 0, 170, 141)), s);
  EXPECT_EQ(small.levels(), 3);
}

// The displacement equations in row bands run by a band runner (here: in reverse order, half of
// them on a second thread): the same flows to the bit, cold and warm-started.
TEST(Farneback, FlowWithBandRunnerIsTheSame) {
  const auto pairs = real_pairs();
  if (pairs.empty()) GTEST_SKIP() << "opencv-doc and visp-images-data not installed";
  const FarnebackSettings s;
  for (const Pair& p : pairs) {
    FarnebackPyramid a, b;
    a.build(p.a, s);
    b.build(p.b, s);
    int calls = 0;
    const BandRunner runner = [&](int n, const std::function<void(int)>& body) {
      ++calls;
      std::thread other([&] {
        for (int i = n - 1; i >= 0; i -= 2) body(i);
      });
      for (int i = n - 2; i >= 0; i -= 2) body(i);
      other.join();
    };
    cv::Mat plain, banded;
    farneback_flow(a, b, plain, 2, false);
    farneback_flow(a, b, banded, 2, false, {}, runner);
    EXPECT_GT(calls, 0) << p.name;
    EXPECT_EQ(max_diff(plain, banded), 0.0) << p.name << " cold";
    farneback_flow(b, a, plain, 1, true);
    farneback_flow(b, a, banded, 1, true, {}, runner);
    EXPECT_EQ(max_diff(plain, banded), 0.0) << p.name << " warm";
  }
}

TEST(Farneback, BadInputGetsAClearError) {
  FarnebackSettings s;
  s.poly_n = 6;
  EXPECT_THROW(s.validate(), InvalidArgument);
  FarnebackPyramid p, q;
  EXPECT_THROW(p.build(cv::Mat(40, 40, CV_8UC3, cv::Scalar::all(0)), {}), InvalidArgument);
  EXPECT_THROW(p.build(cv::Mat(2, 40, CV_8UC1, cv::Scalar::all(0)), {}), InvalidArgument);
  p.build(cv::Mat(64, 64, CV_8UC1, cv::Scalar::all(7)), {});
  q.build(cv::Mat(64, 80, CV_8UC1, cv::Scalar::all(7)), {});
  cv::Mat flow;
  EXPECT_THROW(farneback_flow(p, q, flow, 2, false), InvalidArgument);
  cv::Mat wrong(10, 10, CV_32FC2, cv::Scalar::all(0));
  EXPECT_THROW(farneback_flow(p, p, wrong, 2, true), InvalidArgument);
  EXPECT_THROW(p.expand(2, 2), InvalidArgument);
  EXPECT_THROW(p.expand_level(p.levels()), InvalidArgument);
}
