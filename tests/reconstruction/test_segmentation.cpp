#include <cstdlib>
#include <fstream>
#include <iostream>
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

// The real Prostate10 TRUS sweep against the gland outlined once on every frame
// (tests/data/segmentation/prostate10_gland, README there): segment_sweep seeded as the session
// seeds it (the reference's middle frame, its centroid) follows the gland through all 10 frames.
struct ProstateReference {
  std::vector<cv::Mat> images;
  Contours reference;
};
const ProstateReference& prostate_reference() {
  static const ProstateReference r = [] {
    ProstateReference p;
    const auto seq = ultrasound::read_sequence(test::shared("data/plus/Prostate10_video.igs.mhd").string());
    for (const auto& f : seq.frames) p.images.push_back(f.image);
    MaskSegmenter masks((test::source_dir() / "tests/data/segmentation/prostate10_gland").string());
    p.reference = segment_frames(p.images, masks);
    return p;
  }();
  return r;
}

// Measured on the reference masks (issue 13 item 6): found in 10 of 10 frames, Dice mean 0.94
// (min 0.92), centroid error 6 px mean (10 px max): the region contour follows the gland's outline
// in every frame. Before: the active ellipse with its edge-based free boundary, Dice 0.81 (min
// 0.74), an ellipse larger than the gland on most frames; sweep_region_contour = false now gives
// 0.85 (min 0.77): the check below that this test fails without the region contour.
SegmentationScore prostate_sweep_score(const AutoSegmentOptions& opt, std::vector<FrameContour>* got_out = nullptr) {
  const ProstateReference& p = prostate_reference();
  const cv::Moments m = cv::moments(fill(p.reference.frames[5], p.images[0].size()), true);
  const std::vector<FrameContour> got = segment_sweep(p.images, 5, Eigen::Vector2d(m.m10 / m.m00, m.m01 / m.m00), opt);
  if (got_out) *got_out = got;
  return score_segmentation(p.reference.frames, got, 640, 480);
}

TEST(Segmentation, SweepFollowsTheRealProstateGlandInEveryFrame) {
  const ProstateReference& p = prostate_reference();
  ASSERT_EQ(p.reference.found_count(), 10u);
  std::vector<FrameContour> got;
  const SegmentationScore s = prostate_sweep_score(AutoSegmentOptions{}, &got);
  if (const char* keep = std::getenv("MCSCAN_KEEP_SWEEP_OVERLAY")) {
    Contours c;
    c.method = "sweep";
    c.frames = got;
    write_overlay(keep, p.images, c);
  }
  std::cout << "Prostate10 sweep: recall " << s.recall << ", Dice mean " << s.mean_dice << " min " << s.min_dice
            << ", centroid error mean " << s.mean_centroid_error_px << " px max " << s.max_centroid_error_px << " px\n";
  for (const auto& f : got) EXPECT_TRUE(f.found) << "frame " << f.frame << ": " << f.message;
  EXPECT_EQ(s.recall, 1.0);
  EXPECT_GT(s.min_dice, 0.9);
  EXPECT_GT(s.mean_dice, 0.93);
  EXPECT_LT(s.max_centroid_error_px, 20.0);
}

// The Dice floor above is the region contour's: the active ellipse alone (the method before) misses it.
TEST(Segmentation, TheDiceFloorOnTheRealGlandNeedsTheRegionContour) {
  AutoSegmentOptions ellipse_only;
  ellipse_only.sweep_region_contour = false;
  const SegmentationScore s = prostate_sweep_score(ellipse_only);
  std::cout << "Prostate10 sweep without the region contour: Dice mean " << s.mean_dice << " min " << s.min_dice << "\n";
  EXPECT_LT(s.min_dice, 0.9);
  EXPECT_LT(s.mean_dice, prostate_sweep_score(AutoSegmentOptions{}).mean_dice - 0.05);
}

TEST(Segmentation, SweepBeatsTheFrameByFrameBaselineOnTheRealGland) {
  const ProstateReference& p = prostate_reference();
  const cv::Moments m = cv::moments(fill(p.reference.frames[5], p.images[0].size()), true);
  const Eigen::Vector2d seed(m.m10 / m.m00, m.m01 / m.m00);
  const SegmentationScore sweep =
      score_segmentation(p.reference.frames, segment_sweep(p.images, 5, seed, AutoSegmentOptions{}), 640, 480);
  AutoSegmentOptions ao;
  ao.seed_px = Eigen::Vector2d(420, 240);  // the documented seed of the baseline (frame 0)
  AutoSegmenter baseline(ao);
  const SegmentationScore frame_by_frame =
      score_segmentation(p.reference.frames, segment_frames(p.images, baseline).frames, 640, 480);
  std::cout << "Prostate10 Dice: sweep " << sweep.mean_dice << ", auto " << frame_by_frame.mean_dice << "\n";
  EXPECT_GT(sweep.mean_dice, frame_by_frame.mean_dice);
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

// ---- segment_sweep --------------------------------------------------------------------------

/// A cropped real sweep (tests/data/segmentation) with its expert contours and the session's seed:
/// the middle frame among the expert's found frames and the centroid of its contour there.
struct SweepFixture {
  std::vector<cv::Mat> images;
  Contours truth;
  std::size_t seed_frame = 0;
  Eigen::Vector2d seed;
};

SweepFixture load_sweep(const std::string& name) {
  const auto dir = test::source_dir() / "tests/data/segmentation";
  SweepFixture f;
  for (const auto& fr : ultrasound::read_sequence((dir / (name + ".igs.mha")).string()).frames) f.images.push_back(fr.image);
  f.truth = read_contours_json((dir / (name + ".contours.json")).string());
  std::vector<std::size_t> found;
  for (const auto& c : f.truth.frames)
    if (c.found) found.push_back(c.frame);
  f.seed_frame = found.at(found.size() / 2);
  const cv::Moments m = cv::moments(fill(f.truth.frames.at(f.seed_frame), f.images[0].size()), true);
  f.seed = Eigen::Vector2d(m.m10 / m.m00, m.m01 / m.m00);
  return f;
}

TEST(Segmentation, SweepFindsLowContrastBrightInclusionOnRealSweep) {
  const SweepFixture f = load_sweep("phantom_crop");
  ASSERT_EQ(f.images.size(), f.truth.frames.size());
  AutoSegmentOptions opt;
  opt.polarity = AutoSegmentOptions::Polarity::bright;
  const auto got = segment_sweep(f.images, f.seed_frame, f.seed, opt);
  ASSERT_EQ(got.size(), f.images.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].frame, i);
    if (!got[i].found) {
      EXPECT_FALSE(got[i].message.empty()) << i;
    }
  }
  const SegmentationScore s = score_segmentation(f.truth.frames, got, f.images[0].cols, f.images[0].rows);
  EXPECT_GE(s.reference_frames, 20u);
  EXPECT_GE(s.recall, 0.9);
  EXPECT_GE(s.mean_dice, 0.85);
  EXPECT_LE(s.false_positives, 1u);
  EXPECT_LT(s.mean_centroid_error_px, 5.0);
  // The polarity from the data: the same frames.
  const auto automatic = segment_sweep(f.images, f.seed_frame, f.seed);
  for (std::size_t i = 0; i < got.size(); ++i) EXPECT_EQ(automatic[i].found, got[i].found) << i;
}

TEST(Segmentation, SweepFindsDarkInclusionWithRimOnRealSweep) {
  const SweepFixture f = load_sweep("phantom2_crop");
  AutoSegmentOptions opt;
  opt.polarity = AutoSegmentOptions::Polarity::dark;
  const auto got = segment_sweep(f.images, f.seed_frame, f.seed, opt);
  const SegmentationScore s = score_segmentation(f.truth.frames, got, f.images[0].cols, f.images[0].rows);
  // The first frames are mostly outside the imaged column: not found, said so.
  EXPECT_GE(s.recall, 0.8);
  EXPECT_GE(s.mean_dice, 0.9);
  EXPECT_EQ(s.false_positives, 0u);
  EXPECT_LT(s.mean_centroid_error_px, 5.0);
  // Seeded a few frames off the middle and 8 px off the centre, as a projected pre-operative
  // centre may be: the same frames, nearly the same contours.
  const std::size_t off_frame = f.seed_frame - 3;
  const auto shifted = segment_sweep(f.images, off_frame, f.seed + Eigen::Vector2d(6, -5), opt);
  const SegmentationScore t = score_segmentation(f.truth.frames, shifted, f.images[0].cols, f.images[0].rows);
  EXPECT_GE(t.recall, s.recall - 0.1);
  EXPECT_GE(t.mean_dice, 0.9);
  EXPECT_EQ(t.false_positives, 0u);
}

// Phantom 1's tumour has a bright capsule. On some frames of a session sweep (t2-phantom1-p2-x-t1-mc,
// tests/data/segmentation/README.md) the rim is not resolved: those sections took the region
// contour or the free boundary at the rim's outer foot, 1.2-1.3x the tumour's section (a 0.31 mm
// diameter error), while their neighbours sat on the crest. In a rimmed sweep every section now
// keeps the rim: each found section is within -20 %/+15 % of the expert's (the tumour's exact
// section), no section is a region contour.
TEST(Segmentation, SweepKeepsARimmedInclusionOnItsCrest) {
  const SweepFixture f = load_sweep("phantom1_rimmed_crop");
  AutoSegmentOptions opt;
  opt.polarity = AutoSegmentOptions::Polarity::bright;  // the session's tumour_echo
  const auto got = segment_sweep(f.images, f.seed_frame, f.seed, opt);
  const SegmentationScore s = score_segmentation(f.truth.frames, got, f.images[0].cols, f.images[0].rows);
  EXPECT_GE(s.recall, 0.9);
  EXPECT_GE(s.mean_dice, 0.9);
  EXPECT_LE(s.false_positives, 1u);  // a cap frame just past the tumour's tip (the capsule's edge)
  double largest = 0;
  for (const auto& t : f.truth.frames)
    if (t.found) largest = std::max(largest, double(cv::countNonZero(fill(t, f.images[0].size()))));
  std::size_t compared = 0;
  double lo = 1e9, hi = 0;
  for (std::size_t i = 0; i < got.size(); ++i) {
    if (!got[i].found || !f.truth.frames[i].found) continue;
    EXPECT_THAT(got[i].message, ::testing::Not(::testing::StartsWith("region contour"))) << i;
    const double truth = cv::countNonZero(fill(f.truth.frames[i], f.images[0].size()));
    if (truth < 0.3 * largest) continue;  // the caps: a few px of rim are a large fraction
    const double ratio = cv::countNonZero(fill(got[i], f.images[0].size())) / truth;
    EXPECT_GT(ratio, 0.8) << "frame " << i << ": " << got[i].message;
    EXPECT_LT(ratio, 1.15) << "frame " << i << ": " << got[i].message;
    lo = std::min(lo, ratio), hi = std::max(hi, ratio);
    ++compared;
  }
  EXPECT_GE(compared, 15u);
  std::cout << "rimmed sweep: Dice mean " << s.mean_dice << ", section / expert " << lo << " to " << hi << " over "
            << compared << " frames\n";
}

TEST(Segmentation, SweepStopsWhereTheInclusionLeavesThePlane) {
  for (bool dark : {true, false}) {
    SCOPED_TRACE(dark ? "hypoechoic" : "hyperechoic");
    // An ellipsoid swept through: its section grows from nothing and vanishes again.
    std::vector<cv::Mat> images;
    std::vector<bool> present;
    std::vector<cv::Mat> truths(15);
    for (int k = 0; k < 15; ++k) {
      const double q = (k - 7) / 6.0, scale = q * q < 1 ? std::sqrt(1 - q * q) : 0.0;
      present.push_back(scale > 0.5);
      const unsigned noise = 100 + unsigned(k);
      images.push_back(scale > 0 ? speckle_frame({250.0 + k, 200.0}, {150 * scale, 100 * scale}, 10, dark, noise, &truths[std::size_t(k)])
                                 : speckle_frame({-100, -100}, {10, 10}, 0, dark, noise));
    }
    const auto got = segment_sweep(images, 7, Eigen::Vector2d(257, 200));
    for (int k = 0; k < 15; ++k) {
      const auto& c = got[std::size_t(k)];
      if (k <= 1 || k >= 13) {
        EXPECT_FALSE(c.found) << k << ": " << c.message;
        EXPECT_FALSE(c.message.empty()) << k;
      }
      if (present[std::size_t(k)]) {
        EXPECT_TRUE(c.found) << k << ": " << c.message;
      }
      if (c.found && k >= 3 && k <= 11) {
        EXPECT_GT(iou(fill(c, images[0].size()), truths[std::size_t(k)]), 0.85) << k;
      }
    }
  }
}

TEST(Segmentation, SweepFindsNothingInSpeckleOrUncoupledFrames) {
  std::vector<cv::Mat> plain, uncoupled;
  for (unsigned k = 0; k < 6; ++k) {
    plain.push_back(speckle_frame({-100, -100}, {10, 10}, 0, true, 300 + k));
    cv::Mat noise(400, 500, CV_8U);
    cv::randu(noise, 0, 7);  // electronic noise only: the probe is off the skin
    uncoupled.push_back(noise);
  }
  for (const auto& c : segment_sweep(plain, 3, Eigen::Vector2d(250, 200))) EXPECT_FALSE(c.found) << c.message;
  const auto u = segment_sweep(uncoupled, 3, Eigen::Vector2d(250, 200));
  for (const auto& c : u) EXPECT_FALSE(c.found) << c.message;
  EXPECT_NE(u[3].message.find("uncoupled"), std::string::npos) << u[3].message;
}

TEST(Segmentation, SweepRejectsBadInput) {
  const std::vector<cv::Mat> frames(3, cv::Mat(100, 120, CV_8U, cv::Scalar(90)));
  EXPECT_THROW(segment_sweep({}, 0, Eigen::Vector2d(10, 10)), InvalidArgument);
  EXPECT_THROW(segment_sweep(frames, 3, Eigen::Vector2d(10, 10)), InvalidArgument);
  EXPECT_THROW(segment_sweep(frames, 0, Eigen::Vector2d(120, 10)), InvalidArgument);
  EXPECT_THROW(segment_sweep(frames, 0, Eigen::Vector2d(NAN, 10)), InvalidArgument);
  std::vector<cv::Mat> mixed = frames;
  mixed.push_back(cv::Mat(50, 50, CV_8U, cv::Scalar(0)));
  EXPECT_THROW(segment_sweep(mixed, 0, Eigen::Vector2d(10, 10)), InvalidArgument);
  AutoSegmentOptions bad;
  bad.sweep_scale = 2;
  EXPECT_THROW(segment_sweep(frames, 0, Eigen::Vector2d(10, 10), bad), InvalidArgument);
}

TEST(Segmentation, ScoreAgainstReferenceContours) {
  auto square = [](std::size_t frame, double x, double y, double side) {
    return FrameContour{frame, true, {{x, y}, {x + side, y}, {x + side, y + side}, {x, y + side}}, ""};
  };
  std::vector<FrameContour> ref{square(0, 10, 10, 40), square(1, 10, 10, 40), square(2, 10, 10, 10), {3, false, {}, ""},
                                {4, false, {}, ""}};
  std::vector<FrameContour> got{square(0, 10, 10, 40), square(1, 30, 10, 40), {2, false, {}, "no"}, square(3, 50, 50, 20),
                                {4, false, {}, "no"}};
  const SegmentationScore s = score_segmentation(ref, got, 120, 100, 300);
  EXPECT_EQ(s.frames, 5u);
  EXPECT_EQ(s.reference_frames, 2u);  // frame 2's square (121 px) is below 300 px
  EXPECT_EQ(s.recalled, 2u);
  EXPECT_DOUBLE_EQ(s.recall, 1.0);
  EXPECT_EQ(s.hits, 2u);
  EXPECT_EQ(s.false_positives, 1u);
  EXPECT_DOUBLE_EQ(s.false_positive_fraction, 0.2);
  // Frame 0 identical; frame 1 shifted by half its side: 41 x 41 px squares sharing 21 x 41 px.
  EXPECT_NEAR(s.min_dice, 2.0 * 21 * 41 / (2.0 * 41 * 41), 1e-9);
  EXPECT_NEAR(s.mean_dice, 0.5 * (1 + 21.0 / 41), 1e-9);
  EXPECT_NEAR(s.mean_centroid_error_px, 10.0, 1e-6);
  EXPECT_NEAR(s.max_centroid_error_px, 20.0, 1e-6);
  EXPECT_THROW(score_segmentation(ref, got, 0, 100), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::reconstruction
