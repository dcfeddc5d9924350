#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/stereo/disparity.h"
#include "mcscan/stereo/rectifier.h"
#include "ideal_stereo.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::stereo;

namespace {

const std::string kData = "/usr/share/doc/opencv-doc/examples/data/";

// The Middlebury aloe pair is rectified: the ideal calibration.
using test::ideal_calibration;

// Real chessboard stereo pairs of the OpenCV sample (9x6 inner corners), calibrated once.
struct Chessboards {
  io::StereoCalibration calib;
  std::vector<cv::Mat> left, right;
  double rms = 0;
};

const Chessboards& chessboards() {
  static const Chessboards cb = [] {
    Chessboards c;
    const cv::Size pattern(9, 6);
    std::vector<std::vector<cv::Point2f>> pl, pr;
    std::vector<std::vector<cv::Point3f>> obj;
    std::vector<cv::Point3f> board;
    for (int y = 0; y < pattern.height; ++y)
      for (int x = 0; x < pattern.width; ++x) board.emplace_back(float(x), float(y), 0.f);  // square = 1 unit
    cv::Size size;
    for (int i = 1; i <= 14; ++i) {
      if (i == 10) continue;  // not shipped
      const std::string n = (i < 10 ? "0" : "") + std::to_string(i);
      cv::Mat l = cv::imread(kData + "left" + n + ".jpg", cv::IMREAD_GRAYSCALE);
      cv::Mat r = cv::imread(kData + "right" + n + ".jpg", cv::IMREAD_GRAYSCALE);
      if (l.empty() || r.empty()) continue;
      size = l.size();
      std::vector<cv::Point2f> cl, cr;
      if (!cv::findChessboardCorners(l, pattern, cl) || !cv::findChessboardCorners(r, pattern, cr)) continue;
      const cv::TermCriteria tc(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 30, 0.01);
      cv::cornerSubPix(l, cl, {11, 11}, {-1, -1}, tc);
      cv::cornerSubPix(r, cr, {11, 11}, {-1, -1}, tc);
      pl.push_back(cl);
      pr.push_back(cr);
      obj.push_back(board);
      c.left.push_back(l);
      c.right.push_back(r);
    }
    cv::Mat M1 = cv::initCameraMatrix2D(obj, pl, size, 0), M2 = cv::initCameraMatrix2D(obj, pr, size, 0);
    cv::Mat D1, D2, R, T, E, F;
    c.rms = cv::stereoCalibrate(obj, pl, pr, M1, D1, M2, D2, size, R, T, E, F,
                                cv::CALIB_FIX_ASPECT_RATIO | cv::CALIB_ZERO_TANGENT_DIST | cv::CALIB_USE_INTRINSIC_GUESS |
                                    cv::CALIB_SAME_FOCAL_LENGTH | cv::CALIB_FIX_K3,
                                cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 100, 1e-5));
    c.calib.image_size = size;
    c.calib.M1 = M1;
    c.calib.D1 = D1;
    c.calib.M2 = M2;
    c.calib.D2 = D2;
    c.calib.R = R;
    c.calib.T = T;
    return c;
  }();
  return cb;
}

}  // namespace

TEST(Rectifier, RealChessboardPairsAreRowAlignedAndTriangulateTheSquareSize) {
  const Chessboards& cb = chessboards();
  ASSERT_GE(cb.left.size(), 8u);
  ASSERT_LT(cb.rms, 1.0) << "stereoCalibrate RMS";
  const StereoRectifier rect(cb.calib);
  const cv::Rect full(cv::Point(0, 0), rect.size());
  std::vector<double> dys;
  std::vector<double> sq;
  for (std::size_t i = 0; i < cb.left.size(); ++i) {
    cv::Mat l, r;
    EXPECT_EQ(rect.rectify_left(cb.left[i], full, l), full);
    rect.rectify_right(cb.right[i], full, r);
    std::vector<cv::Point2f> cl, cr;
    if (!cv::findChessboardCorners(l, {9, 6}, cl) || !cv::findChessboardCorners(r, {9, 6}, cr)) continue;
    cv::cornerSubPix(l, cl, {11, 11}, {-1, -1}, {cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 30, 0.01});
    cv::cornerSubPix(r, cr, {11, 11}, {-1, -1}, {cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 30, 0.01});
    std::vector<Eigen::Vector3d> p;
    for (std::size_t k = 0; k < cl.size(); ++k) {
      dys.push_back(std::abs(cl[k].y - cr[k].y));
      p.push_back(rect.point_cam(cl[k].x, cl[k].y, cl[k].x - cr[k].x));
    }
    for (int y = 0; y < 6; ++y)
      for (int x = 0; x + 1 < 9; ++x) sq.push_back((p[y * 9 + x + 1] - p[y * 9 + x]).norm());
    // The rectified point maps back to the raw corner.
    const auto raw = rect.raw_left_points({cl[0]});
    const auto back = rect.rectify_left_points(raw);
    EXPECT_NEAR(back[0].x, cl[0].x, 1e-2);
    EXPECT_NEAR(back[0].y, cl[0].y, 1e-2);
  }
  ASSERT_GT(sq.size(), 100u);
  std::sort(sq.begin(), sq.end());
  std::sort(dys.begin(), dys.end());
  std::cout << "calibration RMS " << cb.rms << " px; rectified row offset median " << dys[dys.size() / 2] << " p95 "
            << dys[dys.size() * 95 / 100] << " max " << dys.back() << " px; median square " << sq[sq.size() / 2] << "\n";
  EXPECT_LT(dys[dys.size() / 2], 0.5) << "rectified corners must share rows";
  EXPECT_LT(dys[dys.size() * 95 / 100], 1.5);
  EXPECT_NEAR(sq[sq.size() / 2], 1.0, 0.02) << "median square size (calibration unit)";
}

// raw_right_rect_read / raw_left_rect_read name every raw pixel a window's remap reads: the real
// chessboard photos with everything outside that rect painted over rectify to the same bytes,
// and the rect is tight (painting one more column or row inside it changes them).
TEST(Rectifier, RawRectReadHoldsEveryPixelTheRemapReads) {
  const Chessboards& cb = chessboards();
  ASSERT_GE(cb.right.size(), 1u);
  ASSERT_GE(cb.left.size(), 1u);
  const StereoRectifier rect(cb.calib);
  for (const bool left : {false, true}) {
    const cv::Mat& raw = left ? cb.left[0] : cb.right[0];
    auto read_of = [&](const cv::Rect& w) { return left ? rect.raw_left_rect_read(w) : rect.raw_right_rect_read(w); };
    auto rectify = [&](const cv::Mat& img, const cv::Rect& w, cv::Mat& out) {
      return left ? rect.rectify_left(img, w, out) : rect.rectify_right(img, w, out);
    };
    for (const cv::Rect window : {cv::Rect(100, 80, 160, 120), cv::Rect(0, 0, 90, 70), cv::Rect(500, 380, 300, 200)}) {
      const cv::Rect read = read_of(window);
      ASSERT_FALSE(read.empty());
      EXPECT_EQ(read & cv::Rect(cv::Point(0, 0), raw.size()), read);
      cv::Mat painted(raw.size(), raw.type(), cv::Scalar::all(255));
      raw(read).copyTo(painted(read));
      cv::Mat a, b;
      rectify(raw, window, a);
      rectify(painted, window, b);
      EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0) << (left ? "left " : "right ") << window;
      // Tight: its first column is read (painting it over changes the window).
      cv::Mat trimmed = painted.clone();
      trimmed(cv::Rect(read.x, read.y, 1, read.height)).setTo(cv::Scalar::all(255));
      rectify(trimmed, window, b);
      EXPECT_GT(cv::norm(a, b, cv::NORM_INF), 0.0) << (left ? "left " : "right ") << window;
    }
    EXPECT_TRUE(read_of(cv::Rect(-50, -50, 10, 10)).empty());
  }
  EXPECT_NE(rect.raw_left_rect_read(cv::Rect(100, 80, 160, 120)), rect.raw_right_rect_read(cv::Rect(100, 80, 160, 120)));
}

TEST(Rectifier, RejectsBadCalibrationAndWrongImageSize) {
  auto c = ideal_calibration({640, 480}, 500, 5);
  c.T = cv::Mat::zeros(3, 1, CV_64F);
  EXPECT_THROW(StereoRectifier{c}, InvalidArgument);
  const StereoRectifier ok(ideal_calibration({640, 480}, 500, 5));
  cv::Mat out;
  EXPECT_THROW(ok.rectify_left(cv::Mat::zeros(100, 100, CV_8U), {0, 0, 10, 10}, out), InvalidArgument);
}

TEST(BandDisparity, AloeBandMatchesMiddleburyGroundTruthAndFullFrame) {
  cv::Mat L = cv::imread(kData + "aloeL.jpg"), R = cv::imread(kData + "aloeR.jpg");
  cv::Mat GT = cv::imread(kData + "aloeGT.png", cv::IMREAD_GRAYSCALE);
  ASSERT_FALSE(L.empty());
  ASSERT_FALSE(GT.empty());
  // Half resolution keeps the test fast; GT disparities halve too.
  cv::resize(L, L, {}, 0.5, 0.5, cv::INTER_AREA);
  cv::resize(R, R, {}, 0.5, 0.5, cv::INTER_AREA);
  cv::resize(GT, GT, L.size(), 0, 0, cv::INTER_NEAREST);
  const StereoRectifier rect(ideal_calibration(L.size(), 800, 10));
  DisparitySettings ds;
  ds.num_disparities = 128;
  BandDisparity band(rect, ds);
  const cv::Rect roi(L.cols / 2 - 80, L.rows / 2 - 60, 160, 120);
  cv::Rect got;
  const cv::Mat d = band.compute(L, R, roi, &got);
  ASSERT_EQ(got, roi);
  ASSERT_EQ(d.size(), roi.size());
  // The full-frame SGBM on the same settings, for comparison.
  auto sgbm = cv::StereoSGBM::create(0, 128, 5, 8 * 25, 32 * 25, 1, 0, 10, 50, 2, cv::StereoSGBM::MODE_SGBM_3WAY);
  cv::Mat gl, gr, full16;
  cv::cvtColor(L, gl, cv::COLOR_BGR2GRAY);
  cv::cvtColor(R, gr, cv::COLOR_BGR2GRAY);
  sgbm->compute(gl, gr, full16);
  int n = 0, good_gt = 0, same_full = 0, valid = 0;
  std::vector<double> ratio;
  for (int y = 0; y < roi.height; ++y)
    for (int x = 0; x < roi.width; ++x) {
      const uchar g = GT.at<uchar>(y + roi.y, x + roi.x);
      if (g == 0) continue;  // unknown in GT
      ++n;
      const float v = d.at<float>(y, x);
      if (std::isnan(v)) continue;
      ++valid;
      const double gt = g / 2.0;  // aloeGT holds full-size disparities (px); halved with the resize
      ratio.push_back(v / gt);
      if (std::abs(v - gt) <= 1.0) ++good_gt;
      if (std::abs(v - full16.at<short>(y + roi.y, x + roi.x) / 16.0f) <= 0.5f) ++same_full;
    }
  std::sort(ratio.begin(), ratio.end());
  std::cout << "valid " << valid << "/" << n << " within 1px of GT " << good_gt << " same as full " << same_full
            << " median ratio " << ratio[ratio.size() / 2] << "\n";
  EXPECT_GT(valid, 0.7 * n);
  EXPECT_GT(good_gt, 0.85 * valid) << "band disparity within 1 px of the Middlebury ground truth";
  EXPECT_GT(same_full, 0.95 * valid) << "restricting SGBM to the band must not change the result";
  EXPECT_NEAR(ratio[ratio.size() / 2], 1.0, 0.02);
}

TEST(BandDisparity, SampleDisparityHandlesHolesAndEdges) {
  cv::Mat d(4, 4, CV_32F, cv::Scalar(10.0f));
  d.at<float>(1, 1) = NAN;
  EXPECT_FLOAT_EQ(sample_disparity(d, 1.5f, 1.5f), 10.0f);
  d.at<float>(1, 2) = 14.0f;
  EXPECT_TRUE(std::isnan(sample_disparity(d, 1.5f, 1.5f))) << "neighbours disagree by > 1 px";
  EXPECT_TRUE(std::isnan(sample_disparity(d, 3.5f, 0.0f))) << "outside";
  DisparitySettings s;
  s.num_disparities = 20;
  EXPECT_THROW(s.validate(), InvalidArgument);
  const StereoRectifier rect(ideal_calibration({320, 240}, 300, 5));
  BandDisparity band(rect);
  EXPECT_THROW(band.compute(cv::Mat::zeros(240, 320, CV_8U), cv::Mat::zeros(240, 320, CV_8U), {400, 10, 20, 20}),
               InvalidArgument);
}
