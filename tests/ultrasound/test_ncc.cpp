#include <fstream>

#include <opencv2/imgcodecs.hpp>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/ncc.h"
#include "mcscan_test.h"

namespace us = mcscan::ultrasound;
using mcscan::test::shared;

namespace {
cv::Mat noise_image(int seed, int w = 64, int h = 48) {
  cv::Mat m(h, w, CV_8UC1);
  std::mt19937 rng(static_cast<unsigned>(seed));  // (cv::RNG with nearby seeds gives correlated images)
  for (auto it = m.begin<uchar>(); it != m.end<uchar>(); ++it) *it = static_cast<uchar>(rng() & 0xff);
  return m;
}
}  // namespace

TEST(Ncc, BasicPropertiesAndNegativeClamp) {
  const cv::Mat a = noise_image(1), b = noise_image(2);
  EXPECT_NEAR(us::ncc(a, a), 1.0, 1e-12);
  cv::Mat brighter;
  a.convertTo(brighter, CV_32F, 0.5, 40);  // affine changes do not matter
  EXPECT_NEAR(us::ncc(a, brighter), 1.0, 1e-9);
  EXPECT_LT(us::ncc(a, b), 0.1);
  const cv::Mat neg = 255 - a;
  EXPECT_NEAR(us::ncc_raw(a, neg), -1.0, 1e-9);
  EXPECT_EQ(us::ncc(a, neg), 0.0);  // clamped
  const cv::Mat black = cv::Mat::zeros(a.size(), CV_8UC1);
  EXPECT_EQ(us::ncc(a, black), 0.0);
  // Two constant images: 0 / 0, undefined (not 1 when equal, issue 13).
  EXPECT_TRUE(std::isnan(us::ncc(black, black)));
  EXPECT_TRUE(std::isnan(us::ncc_raw(black, black)));
  EXPECT_TRUE(std::isnan(us::ncc(black, black + 3)));
  // A mask restricts the pixels: where a and b agree, NCC is 1.
  cv::Mat c = b.clone(), mask = cv::Mat::zeros(a.size(), CV_8UC1);
  a(cv::Rect(0, 0, 20, 20)).copyTo(c(cv::Rect(0, 0, 20, 20)));
  mask(cv::Rect(0, 0, 20, 20)).setTo(255);
  EXPECT_NEAR(us::ncc(a, c, mask), 1.0, 1e-12);
  EXPECT_LT(us::ncc(a, c), 0.5);
  EXPECT_THROW(us::ncc(a, noise_image(3, 10, 10)), mcscan::InvalidArgument);
  EXPECT_THROW(us::ncc(a, b, cv::Mat::zeros(a.size(), CV_8UC1)), mcscan::InvalidArgument);
}

TEST(Ncc, ReferenceParsingAndSummary) {
  EXPECT_EQ(us::parse_reference("first").kind, us::ReferenceSpec::Kind::First);
  EXPECT_EQ(us::parse_reference("exhale").kind, us::ReferenceSpec::Kind::Exhale);
  EXPECT_EQ(us::parse_reference("12").index, 12u);
  EXPECT_THROW(us::parse_reference("-1"), mcscan::InvalidArgument);
  EXPECT_THROW(us::parse_reference("3x"), mcscan::InvalidArgument);
  const auto s = us::summarize({1.0, 0.0, 0.5, 0.25, std::nan("")});
  EXPECT_EQ(s.frames, 4u);
  EXPECT_DOUBLE_EQ(s.mean, 0.4375);
  EXPECT_DOUBLE_EQ(s.min, 0.0);
  EXPECT_DOUBLE_EQ(s.p05, 0.0375);  // 0.05 * 3 = 0.15 of the way from 0 to 0.25
  EXPECT_NEAR(s.std, std::sqrt((0.5625 * 0.5625 + 0.4375 * 0.4375 + 0.0625 * 0.0625 + 0.1875 * 0.1875) / 4), 1e-12);
}

// Every real PLUS file: NCC to the first frame is 1 there and within [0, 1] elsewhere.
TEST(Ncc, RunsOnEveryRealFile) {
  for (const char* f : {"NwirePhantomFreehandCropped.igs.mha", "SpinePhantomFreehand.igs.mha", "Prostate10_video.igs.mhd",
                        "Prostate10_tracker.igs.mha", "BkCurvilinearScanConvertedData.igs.mha"}) {
    SCOPED_TRACE(f);
    const us::Sequence seq = us::read_sequence(shared(std::string("data/plus/") + f).string());
    us::NccOptions o;
    o.reference.kind = us::ReferenceSpec::Kind::First;
    EXPECT_THROW(us::compute_ncc(seq, us::NccOptions{}), mcscan::InvalidArgument);  // no exhale information
    const auto r = us::compute_ncc(seq, o);
    ASSERT_EQ(r.ncc.size(), seq.frames.size());
    if (std::string(f) == "Prostate10_tracker.igs.mha") {
      // 1x1 pixel images: every frame is constant, as the reference is: NCC undefined, not 1.
      EXPECT_EQ(r.undefined_frames, seq.frames.size());
      EXPECT_EQ(r.constant_frames, seq.frames.size());
      for (double v : r.ncc) EXPECT_TRUE(std::isnan(v));
      EXPECT_EQ(r.summary.frames, 0u);
      continue;
    }
    EXPECT_DOUBLE_EQ(r.ncc[0], 1.0);
    for (double v : r.ncc) EXPECT_TRUE(v >= 0 && v <= 1) << v;
    EXPECT_EQ(r.summary.frames, seq.frames.size());
    EXPECT_EQ(r.undefined_frames, 0u);
  }
  // The freehand spine sweep decorrelates as the probe moves away from the first frame.
  const us::Sequence spine = us::read_sequence(shared("data/plus/SpinePhantomFreehand.igs.mha").string());
  us::NccOptions o;
  o.reference.kind = us::ReferenceSpec::Kind::First;
  const auto r = us::compute_ncc(spine, o);
  EXPECT_GT(r.ncc[1], r.ncc[20]);
  EXPECT_LT(r.summary.mean, 0.99);
  // A region: the gland area of Prostate10, and a region outside the image.
  const us::Sequence pro = us::read_sequence(shared("data/plus/Prostate10_video.igs.mhd").string());
  o.roi = cv::Rect(200, 150, 240, 200);
  const auto rp = us::compute_ncc(pro, o);
  EXPECT_EQ(rp.summary.frames, 10u);
  o.roi = cv::Rect(600, 400, 100, 100);
  EXPECT_THROW(us::compute_ncc(pro, o), mcscan::InvalidArgument);
}

TEST(Ncc, ExhaleFromModelOrGroundTruth) {
  us::Sequence seq;
  seq.width = 64, seq.height = 48;
  mcscan::motion::BreathingModel m;  // profile 1 of the paper: tau 75 frames, b 3 mm
  m.tau_frames = 75, m.b_mm = 3, m.n = 3, m.fps = 25, m.phi_rad = 0.3;
  for (int i = 0; i < 100; ++i) {
    us::SequenceFrame f;
    f.image = noise_image(i);
    f.timestamp_s = i / 25.0;
    f.fields["TissueOffset"] = std::to_string(m.at_frame(i) - m.z0_mm);
    seq.frames.push_back(f);
  }
  std::string why;
  const auto gt = us::exhale_frame(seq, std::nullopt, &why);
  ASSERT_TRUE(gt);
  EXPECT_EQ(why, "ground truth TissueOffset");
  // First exhale: pi t / tau - phi = pi / 2.
  const double ex = m.tau_frames * (m.phi_rad + M_PI / 2) / M_PI;
  seq.header["BreathingModel"] = us::format_breathing_model(m);
  const auto fm = us::exhale_frame(seq, std::nullopt, &why);
  ASSERT_TRUE(fm);
  EXPECT_EQ(why, "model");
  EXPECT_NEAR(static_cast<double>(*fm), ex, 0.5 + 1e-9);
  // The ground-truth frame sits on the exhale plateau of the same model.
  EXPECT_NEAR(m.at_frame(static_cast<double>(*gt)), m.z0_mm, 1e-6);
  us::NccOptions o;
  const auto r = us::compute_ncc(seq, o);
  EXPECT_EQ(r.reference_frame, *fm);
  EXPECT_DOUBLE_EQ(r.ncc[*fm], 1.0);
  EXPECT_THROW(us::parse_breathing_model("1 2 3"), mcscan::InvalidArgument);
  // A recording shorter than the way to the first exhale (44.6 frames): the ground truth decides,
  // and without it the frame nearest the model's exhale.
  us::Sequence shrt = seq;
  shrt.frames.resize(30);
  ASSERT_TRUE(us::exhale_frame(shrt, std::nullopt, &why));
  EXPECT_EQ(why, "ground truth TissueOffset");
  EXPECT_EQ(*us::exhale_frame(shrt, std::nullopt), 29u);  // offset still rising toward exhale
  for (auto& f : shrt.frames) f.fields.erase("TissueOffset");
  EXPECT_EQ(*us::exhale_frame(shrt, std::nullopt, &why), 29u);
  EXPECT_EQ(why, "model");
  shrt.header.erase("BreathingModel");
  EXPECT_FALSE(us::exhale_frame(shrt, std::nullopt, &why));
  EXPECT_THAT(why, ::testing::HasSubstr("no breathing model"));
}

TEST(Ncc, PlotsPngAndSvg) {
  mcscan::test::TempDir tmp;
  std::vector<us::NccCurve> curves{{"with MC", {1, 0.97, 0.96, std::nan(""), 0.98}}, {"without MC", {1, 0.7, 0.5, 0.6, 0.8}}};
  us::plot_ncc((tmp / "p.png").string(), curves, "test");
  const cv::Mat img = cv::imread((tmp / "p.png").string());
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 960);
  // Both curve colours are drawn.
  cv::Mat blue, red;
  cv::inRange(img, cv::Scalar(190, 80, 10), cv::Scalar(210, 100, 30), blue);
  cv::inRange(img, cv::Scalar(30, 30, 210), cv::Scalar(50, 50, 230), red);
  EXPECT_GT(cv::countNonZero(blue), 100);
  EXPECT_GT(cv::countNonZero(red), 100);
  us::plot_ncc((tmp / "p.svg").string(), curves);
  std::ifstream in((tmp / "p.svg").string());
  const std::string svg((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(std::count(svg.begin(), svg.end(), 'p') > 0, true);
  std::size_t n = 0;
  for (std::size_t p = svg.find("<polyline"); p != std::string::npos; p = svg.find("<polyline", p + 1)) ++n;
  EXPECT_EQ(n, 2u);
  EXPECT_NE(svg.find("without MC"), std::string::npos);
  EXPECT_THROW(us::plot_ncc((tmp / "p.jpg").string(), curves), mcscan::InvalidArgument);
}

// Issue 13: a constant frame against a constant reference is undefined (not 1): counted and left
// out of the mean; a constant frame against a textured reference scores 0 (no shared structure).
TEST(Ncc, ConstantFramesAreUndefinedAgainstAConstantReference) {
  us::Sequence seq;
  seq.width = 64, seq.height = 48;
  const cv::Mat black = cv::Mat::zeros(48, 64, CV_8UC1);
  for (const cv::Mat& m : {black, cv::Mat(black.clone()), noise_image(5), cv::Mat(black + 3), noise_image(6)}) {
    us::SequenceFrame f;
    f.image = m;
    f.timestamp_s = static_cast<double>(seq.frames.size()) / 25.0;
    seq.frames.push_back(f);
  }
  us::NccOptions o;
  o.reference.kind = us::ReferenceSpec::Kind::First;  // the constant black frame
  const auto r = us::compute_ncc(seq, o);
  EXPECT_TRUE(std::isnan(r.ncc[0])) << "the reference against itself is 0/0 when it is constant";
  EXPECT_TRUE(std::isnan(r.ncc[1]));
  EXPECT_EQ(r.ncc[2], 0.0);
  EXPECT_TRUE(std::isnan(r.ncc[3]));
  EXPECT_EQ(r.undefined_frames, 3u);
  EXPECT_EQ(r.constant_frames, 3u);
  EXPECT_EQ(r.summary.frames, 2u);
  EXPECT_DOUBLE_EQ(r.summary.mean, 0.0);
  // A textured reference: the constant frames score 0 and count in the mean.
  o.reference = us::parse_reference("2");
  const auto t = us::compute_ncc(seq, o);
  EXPECT_EQ(t.undefined_frames, 0u);
  EXPECT_EQ(t.constant_frames, 3u);
  EXPECT_EQ(t.ncc[0], 0.0);
  EXPECT_DOUBLE_EQ(t.ncc[2], 1.0);
  EXPECT_EQ(t.summary.frames, 5u);
  EXPECT_LT(t.summary.mean, 0.25);
}

TEST(Ncc, StreamingEqualsInMemoryOnEveryRealFile) {
  for (const char* f : {"NwirePhantomFreehandCropped.igs.mha", "SpinePhantomFreehand.igs.mha", "Prostate10_video.igs.mhd",
                        "BkCurvilinearScanConvertedData.igs.mha"}) {
    SCOPED_TRACE(f);
    const std::string path = shared(std::string("data/plus/") + f).string();
    const us::Sequence seq = us::read_sequence(path);
    us::NccOptions o;
    o.reference.kind = us::ReferenceSpec::Kind::Index;
    o.reference.index = seq.frames.size() / 2;  // a reference after the first frames: read, then rewound
    const auto a = us::compute_ncc(seq, o);
    const auto b = us::compute_ncc(path, o);
    ASSERT_EQ(a.ncc.size(), b.ncc.size());
    for (std::size_t i = 0; i < a.ncc.size(); ++i) EXPECT_DOUBLE_EQ(a.ncc_raw[i], b.ncc_raw[i]) << i;
    EXPECT_DOUBLE_EQ(a.summary.mean, b.summary.mean);
    EXPECT_EQ(b.reference_frame, o.reference.index);
    EXPECT_NEAR(b.ncc[o.reference.index], 1.0, 1e-9);
  }
}
