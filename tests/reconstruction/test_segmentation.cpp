#include <cstdlib>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "mcscan/core/error.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace mcscan::reconstruction {
namespace {

/// A speckled B-mode-like frame with an elliptical inclusion (darker or brighter than tissue).
cv::Mat speckle_frame(cv::Point2d c, cv::Size2d axes, double angle_deg, bool dark, unsigned seed, cv::Mat* truth = nullptr) {
  cv::Mat mask = cv::Mat::zeros(400, 500, CV_8U);
  cv::ellipse(mask, cv::RotatedRect(c, axes, float(angle_deg)), cv::Scalar(255), cv::FILLED);
  std::mt19937 rng(seed);
  std::exponential_distribution<double> speckle(1.0);  // fully developed speckle: Rayleigh envelope
  cv::Mat img(mask.size(), CV_8U);
  for (int y = 0; y < img.rows; ++y)
    for (int x = 0; x < img.cols; ++x) {
      const double mean = mask.at<uchar>(y, x) ? (dark ? 30 : 150) : 90;
      img.at<uchar>(y, x) = cv::saturate_cast<uchar>(mean * std::sqrt(speckle(rng)) / 0.886);  // E[A] = mean
    }
  if (truth) *truth = mask;
  return img;
}

double iou(const cv::Mat& a, const cv::Mat& b) {
  return double(cv::countNonZero(a & b)) / double(cv::countNonZero(a | b));
}

cv::Mat fill(const FrameContour& c, cv::Size size) {
  cv::Mat m = cv::Mat::zeros(size, CV_8U);
  std::vector<cv::Point> poly;
  for (const auto& p : c.points_px) poly.emplace_back(int(std::lround(p.x())), int(std::lround(p.y())));
  cv::fillPoly(m, std::vector<std::vector<cv::Point>>{poly}, cv::Scalar(255));
  return m;
}

TEST(Segmentation, AutoFindsSpeckledInclusionsOfBothPolarities) {
  for (bool dark : {true, false}) {
    SCOPED_TRACE(dark ? "hypoechoic" : "hyperechoic");
    AutoSegmentOptions opt;
    opt.seed_px = Eigen::Vector2d(250, 200);
    AutoSegmenter seg(opt);
    for (int k = 0; k < 5; ++k) {  // the inclusion drifts and shrinks: tracked from frame to frame
      cv::Mat truth;
      const cv::Mat img = speckle_frame({250.0 + 8 * k, 200.0 - 5 * k}, {140.0 - 10 * k, 90.0 - 6 * k}, 20, dark, 7 + k, &truth);
      const FrameContour c = seg.segment(img, std::size_t(k));
      ASSERT_TRUE(c.found) << c.message;
      EXPECT_GT(iou(fill(c, img.size()), truth), 0.85) << "frame " << k;
    }
  }
}

TEST(Segmentation, AutoReportsMissingInclusion) {
  AutoSegmentOptions opt;
  opt.seed_px = Eigen::Vector2d(250, 200);
  AutoSegmenter seg(opt);
  // Plain speckle, no inclusion: nothing at the seed may pass as a tumour.
  cv::Mat plain = speckle_frame({-100, -100}, {10, 10}, 0, true, 3);
  const FrameContour c = seg.segment(plain, 0);
  EXPECT_FALSE(c.found);
  EXPECT_FALSE(c.message.empty());
  // An uncoupled probe: an almost black frame of electronic noise.
  cv::Mat dark(400, 500, CV_8U);
  cv::randu(dark, 0, 3);
  cv::Mat faint = cv::Mat::zeros(dark.size(), CV_8U);
  cv::circle(faint, {250, 200}, 30, cv::Scalar(5), cv::FILLED);  // a faint blob: 5 grey levels
  dark += faint;
  const FrameContour d = AutoSegmenter(opt).segment(dark, 0);
  EXPECT_FALSE(d.found);
  EXPECT_NE(d.message.find("contrast"), std::string::npos) << d.message;
  opt.seed_px = Eigen::Vector2d(900, 10);
  AutoSegmenter outside(opt);
  EXPECT_THROW(outside.segment(plain, 0), InvalidArgument);
  AutoSegmentOptions bad;
  bad.median_px = 4;
  EXPECT_THROW(AutoSegmenter{bad}, InvalidArgument);
}

TEST(Segmentation, ProstateGlandOnRealTrus) {
  const auto seq = ultrasound::read_sequence(test::shared("data/plus/Prostate10_video.igs.mhd").string());
  std::vector<cv::Mat> images;
  for (const auto& f : seq.frames) images.push_back(f.image);
  AutoSegmentOptions opt;
  opt.seed_px = Eigen::Vector2d(420, 240);  // inside the gland on frame 0
  AutoSegmenter seg(opt);
  const Contours c = segment_frames(images, seg);
  if (const char* keep = std::getenv("MCSCAN_KEEP_OVERLAY")) write_overlay(keep, images, c);
  ASSERT_EQ(c.frames.size(), 10u);
  EXPECT_EQ(c.found_count(), 10u);
  std::vector<cv::Point2d> centres;
  std::vector<double> areas;
  for (const auto& f : c.frames) {
    ASSERT_TRUE(f.found) << "frame " << f.frame << ": " << f.message;
    const cv::Mat m = fill(f, images[0].size());
    const double area_mm2 = cv::countNonZero(m) * 0.3 * 0.3;
    // A prostate phantom's sagittal section: a few cm^2, far from the whole 192 x 144 mm image.
    EXPECT_GT(area_mm2, 500.0) << f.frame;
    EXPECT_LT(area_mm2, 4000.0) << f.frame;
    areas.push_back(area_mm2);
    const cv::Moments mo = cv::moments(m, true);
    centres.emplace_back(mo.m10 / mo.m00, mo.m01 / mo.m00);
  }
  // Neighbouring sections of one gland 0.5 s apart: similar place and size (no leak into the
  // dimmer tissue beyond the dark band next to it).
  for (std::size_t i = 1; i < centres.size(); ++i) {
    EXPECT_LT(cv::norm(centres[i] - centres[i - 1]), 25.0) << i;
    EXPECT_LT(std::abs(std::log(areas[i] / areas[i - 1])), std::log(1.3)) << i;
  }
}

TEST(Segmentation, LabelMasksFolder) {
  test::TempDir dir;
  std::vector<cv::Mat> images;
  std::vector<cv::Mat> truths;
  for (int k = 0; k < 4; ++k) {
    cv::Mat m = cv::Mat::zeros(120, 160, CV_8U);
    cv::circle(m, {80 + 5 * k, 60}, 20 + 3 * k, cv::Scalar(2), cv::FILLED);  // label 2
    cv::circle(m, {20, 20}, 6, cv::Scalar(1), cv::FILLED);                  // another label
    truths.push_back(m == 2);
    if (k != 2) cv::imwrite((dir / ("mask_" + std::to_string(k) + ".png")).string(), m);  // frame 2 has no mask
    images.emplace_back(120, 160, CV_8U, cv::Scalar(0));
  }
  MaskSegmenter seg(dir.path().string(), 2);
  EXPECT_EQ(seg.mask_count(), 3u);
  const Contours c = segment_frames(images, seg);
  EXPECT_EQ(c.found_count(), 3u);
  EXPECT_FALSE(c.frames[2].found);
  for (int k : {0, 1, 3}) EXPECT_GT(iou(fill(c.frames[std::size_t(k)], {160, 120}), truths[std::size_t(k)]), 0.9);
  // Wrong size.
  EXPECT_THROW(MaskSegmenter(dir.path().string()).segment(cv::Mat(50, 50, CV_8U), 0), FileError);
  test::TempDir empty;
  EXPECT_THROW(MaskSegmenter{empty.path().string()}, FileError);
}

TEST(Segmentation, ContoursJsonRoundTripAndBadFiles) {
  test::TempDir dir;
  Contours c;
  c.method = "manual";
  c.width = 100, c.height = 80;
  c.frames.push_back({0, true, {{10, 10}, {40, 12}, {30, 50}}, "ok"});
  c.frames.push_back({1, false, {}, "not visible"});
  write_contours_json((dir / "c.json").string(), c);
  const Contours back = read_contours_json((dir / "c.json").string());
  ASSERT_EQ(back.frames.size(), 2u);
  EXPECT_EQ(back.frames[0].points_px.size(), 3u);
  EXPECT_EQ(back.frames[0].points_px[1], Eigen::Vector2d(40, 12));
  EXPECT_FALSE(back.frames[1].found);
  EXPECT_EQ(back.width, 100);

  auto expect_bad = [&](const std::string& text, const std::string& needle) {
    std::ofstream((dir / "bad.json").string()) << text;
    try {
      read_contours_json((dir / "bad.json").string());
      ADD_FAILURE() << "accepted: " << text;
    } catch (const FileError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("bad.json"), std::string::npos);
    }
  };
  const std::string head = R"({"format":"mcscan-contours","version":1,"frames":[)";
  expect_bad("{", "not valid JSON");
  expect_bad(R"({"format":"x","version":1,"frames":[]})", "format");
  expect_bad(head + R"({"frame":0,"points_px":[[1,1],[2,2]]}]})", "at least 3 points");
  expect_bad(head + R"({"frame":3,"points_px":[]}]})", "frame 3");
  expect_bad(head + R"({"frame":0,"points_px":[[0,0],[10,10],[10,0],[0,16]]}]})", "intersects itself");
  expect_bad(head + R"({"frame":0,"points_px":[[0,0],[1,1],[2,2]]}]})", "no area");
  expect_bad(head + R"({"frame":0,"points_px":[[0,0],"x",[2,2]]}]})", "[u, v]");
  expect_bad(head + R"({"frame":0,"points_px":[[0,0],[5,0],[0,5]]},{"frame":0,"points_px":[[0,0],[5,0],[0,5]]}]})", "twice");
  // Not found with no points is fine.
  std::ofstream((dir / "ok.json").string()) << head + R"({"frame":0,"found":false}]})";
  EXPECT_EQ(read_contours_json((dir / "ok.json").string()).found_count(), 0u);
}

}  // namespace
}  // namespace mcscan::reconstruction
