// PLUS / 3D Slicer sequence metafiles: every real file in shared/data/plus, round trips, the PLUS
// header layout, malformed input and the incremental writer.
#include <chrono>
#include <cmath>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace us = mcscan::ultrasound;
using mcscan::FileError;
using mcscan::test::shared;
using mcscan::test::TempDir;
using ::testing::HasSubstr;

namespace {

std::string plus(const std::string& f) { return shared("data/plus/" + f).string(); }

using mcscan::test::slurp;
using mcscan::test::spit;

double pixel_sum(const cv::Mat& m) { return cv::sum(m)[0]; }

Eigen::Matrix4d row_major(std::initializer_list<double> v) {
  Eigen::Matrix4d m;
  int i = 0;
  for (double x : v) m(i / 4, i % 4) = x, ++i;
  return m;
}

// Header lines (key, value) in file order, up to ElementDataFile.
std::vector<std::pair<std::string, std::string>> header_lines(const std::string& bytes) {
  std::vector<std::pair<std::string, std::string>> out;
  std::istringstream in(bytes);
  std::string line;
  while (std::getline(in, line)) {
    const auto eq = line.find('=');
    auto trim = [](std::string s) {
      while (!s.empty() && (s.back() == ' ' || s.back() == '\r')) s.pop_back();
      while (!s.empty() && s.front() == ' ') s.erase(0, 1);
      return s;
    };
    out.emplace_back(trim(line.substr(0, eq)), trim(line.substr(eq + 1)));
    if (out.back().first == "ElementDataFile") break;
  }
  return out;
}

// Compares two values numerically token by token (so "1.0" == "1" and "2.22045e-016" == "2.22045e-16").
bool same_numbers_or_text(const std::string& a, const std::string& b) {
  if (a == b) return true;
  std::istringstream ia(a), ib(b);
  std::string ta, tb;
  while (true) {
    const bool ga = static_cast<bool>(ia >> ta), gb = static_cast<bool>(ib >> tb);
    if (ga != gb) return false;
    if (!ga) return true;
    char *ea = nullptr, *eb = nullptr;
    const double va = std::strtod(ta.c_str(), &ea), vb = std::strtod(tb.c_str(), &eb);
    if (*ea || *eb) {
      if (ta != tb) return false;
    } else if (std::abs(va - vb) > 1e-12 * std::max(1.0, std::abs(va))) {
      return false;
    }
  }
}

void expect_same(const us::Sequence& a, const us::Sequence& b) {
  ASSERT_EQ(a.width, b.width);
  ASSERT_EQ(a.height, b.height);
  ASSERT_EQ(a.frames.size(), b.frames.size());
  EXPECT_EQ(a.spacing_mm, b.spacing_mm);
  EXPECT_EQ(a.orientation, b.orientation);
  EXPECT_EQ(a.image_type, b.image_type);
  for (const auto& [k, v] : a.header) {
    if (k == "NDims" || k == "CenterOfRotation" || k == "Offset" || k == "TransformMatrix") continue;  // 2D -> 3D
    ASSERT_TRUE(b.header.count(k)) << k;
    EXPECT_EQ(b.header.at(k), v) << k;
  }
  for (std::size_t i = 0; i < a.frames.size(); ++i) {
    const auto &fa = a.frames[i], &fb = b.frames[i];
    ASSERT_EQ(fa.image.type(), fb.image.type());
    EXPECT_EQ(cv::norm(fa.image, fb.image, cv::NORM_INF), 0.0) << "frame " << i;
    EXPECT_EQ(fa.has_fields, fb.has_fields);
    if (fa.has_fields) {
      EXPECT_EQ(fa.timestamp_s, fb.timestamp_s) << "frame " << i;
    }
    EXPECT_EQ(fa.image_status, fb.image_status);
    EXPECT_EQ(fa.fields, fb.fields);
    ASSERT_EQ(fa.transforms.size(), fb.transforms.size());
    for (const auto& [n, t] : fa.transforms) {
      ASSERT_TRUE(fb.transforms.count(n)) << n;
      EXPECT_EQ(t.matrix, fb.transforms.at(n).matrix) << n;
      EXPECT_EQ(t.valid, fb.transforms.at(n).valid) << n;
    }
  }
}

}  // namespace

TEST(Sequence, NwirePhantomCompressed) {
  const us::Sequence s = us::read_sequence(plus("NwirePhantomFreehandCropped.igs.mha"));
  EXPECT_EQ(s.width, 200);
  EXPECT_EQ(s.height, 150);
  ASSERT_EQ(s.frames.size(), 20u);
  EXPECT_EQ(s.orientation, "MFA");
  EXPECT_EQ(s.frames[0].image.type(), CV_8UC1);
  // Pixel sums from an independent zlib decode (Python) of the file.
  EXPECT_EQ(pixel_sum(s.frames[0].image), 75381);
  EXPECT_EQ(pixel_sum(s.frames[19].image), 66093);
  EXPECT_DOUBLE_EQ(s.frames[0].timestamp_s, 345.627957);
  EXPECT_DOUBLE_EQ(s.frames[19].timestamp_s, 347.658686);
  const auto first = s.transform(0, "ProbeToTracker");
  ASSERT_TRUE(first);
  EXPECT_EQ(*first, row_major({0.956683, -0.263308, 0.124204, -190.886, 0.269031, 0.962616, -0.0315089, -98.0911,
                               -0.111264, 0.0635588, 0.991756, -1949.07, 0, 0, 0, 1}));
  const auto last = s.transform(19, "ProbeToTracker");
  ASSERT_TRUE(last);
  EXPECT_EQ(*last, row_major({0.952419, -0.270982, 0.139519, -189.989, 0.272804, 0.96205, 0.0062689, -96.1501,
                              -0.135922, 0.0320906, 0.9902, -1942.62, 0, 0, 0, 1}));
  // StylusToTracker is INVALID in every frame: present but not returned.
  EXPECT_TRUE(s.frames[5].transforms.count("StylusToTracker"));
  EXPECT_FALSE(s.frames[5].transforms.at("StylusToTracker").valid);
  EXPECT_FALSE(s.transform(5, "StylusToTracker"));
  EXPECT_TRUE(s.transform(5, "ImageToCroppedImage"));
  EXPECT_FALSE(s.transform(5, "NoSuchTransform"));
  EXPECT_THROW(s.transform(20, "ProbeToTracker"), mcscan::InvalidArgument);
}

TEST(Sequence, SpinePhantomCompressed) {
  const us::Sequence s = us::read_sequence(plus("SpinePhantomFreehand.igs.mha"));
  EXPECT_EQ(s.width, 820);
  EXPECT_EQ(s.height, 616);
  ASSERT_EQ(s.frames.size(), 21u);
  EXPECT_EQ(pixel_sum(s.frames[0].image), 18036414);
  EXPECT_EQ(pixel_sum(s.frames[20].image), 17810681);
  EXPECT_DOUBLE_EQ(s.frames[0].timestamp_s, 215.102186);
  EXPECT_DOUBLE_EQ(s.frames[20].timestamp_s, 216.947186);
  EXPECT_EQ(Eigen::Vector3d(s.transform(0, "ProbeToTracker")->block<3, 1>(0, 3)), Eigen::Vector3d(172.641, -98.0022, -22.0262));
  EXPECT_EQ(Eigen::Vector3d(s.transform(20, "ProbeToTracker")->block<3, 1>(0, 3)), Eigen::Vector3d(178.871, -65.364, -20.315));
  for (const char* t : {"ProbeToTracker", "ReferenceToTracker", "StylusToTracker"})
    for (std::size_t i = 0; i < s.frames.size(); ++i) EXPECT_TRUE(s.transform(i, t)) << t << " " << i;
}

TEST(Sequence, Prostate10ExternalRaw) {
  const us::Sequence s = us::read_sequence(plus("Prostate10_video.igs.mhd"));
  EXPECT_EQ(s.width, 640);
  EXPECT_EQ(s.height, 480);
  ASSERT_EQ(s.frames.size(), 10u);
  EXPECT_DOUBLE_EQ(s.spacing_mm.x(), 0.3);
  EXPECT_DOUBLE_EQ(s.spacing_mm.y(), 0.3);
  // Pixels straight from the .raw beside the header.
  const std::string raw = slurp(plus("Prostate10_video.raw"));
  ASSERT_EQ(raw.size(), 640u * 480 * 10);
  for (std::size_t i : {0, 4, 9})
    EXPECT_EQ(std::memcmp(s.frames[i].image.data, raw.data() + i * 640 * 480, 640 * 480), 0) << i;
  EXPECT_EQ(pixel_sum(s.frames[0].image), 5291047);
  EXPECT_EQ(pixel_sum(s.frames[9].image), 4783224);
  // The sample skips Seq_Frame0002: that frame has pixels but no fields.
  EXPECT_FALSE(s.frames[2].has_fields);
  EXPECT_TRUE(std::isnan(s.frames[2].timestamp_s));
  EXPECT_DOUBLE_EQ(s.frames[0].timestamp_s, 1.0);
  EXPECT_DOUBLE_EQ(s.frames[9].timestamp_s, 5.0);
  EXPECT_EQ(s.frames[3].fields.at("FrameNumber"), "3");
  EXPECT_EQ(*s.transform(9, "ToolToTracker"), Eigen::Matrix4d::Identity());
  EXPECT_EQ(s.header.at("DefaultFrameTransformName"), "ToolToTrackerTransform");
  us::ReadOptions strict;
  strict.require_frame_fields = true;
  try {
    us::read_sequence(plus("Prostate10_video.igs.mhd"), strict);
    FAIL() << "expected FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("Seq_Frame0002"));
    EXPECT_THAT(e.what(), HasSubstr("Prostate10_video.igs.mhd"));
  }
}

TEST(Sequence, Prostate10Tracker) {
  const us::Sequence s = us::read_sequence(plus("Prostate10_tracker.igs.mha"));
  EXPECT_EQ(s.width, 1);
  EXPECT_EQ(s.height, 1);
  ASSERT_EQ(s.frames.size(), 10u);
  EXPECT_DOUBLE_EQ(s.frames[0].timestamp_s, 1.0);
  EXPECT_DOUBLE_EQ(s.frames[9].timestamp_s, 5.5);
  EXPECT_EQ(*s.transform(0, "ToolToTracker"),
            row_major({-0.208747, -0.972904, 0.0993168, 229.828, 0.481211, -0.190655, -0.855521, -44.6484, 0.851242,
                       -0.130739, 0.50794, -25.0031, 0, 0, 0, 1}));
  EXPECT_EQ(Eigen::Vector3d(s.transform(9, "ToolToTracker")->block<3, 1>(0, 3)), Eigen::Vector3d(231.725, -45.0949, -23.7923));
  EXPECT_EQ(s.frames[9].fields.at("UnfilteredTimestamp"), "5.5");
  for (const auto& f : s.frames) EXPECT_TRUE(f.has_fields);
}

TEST(Sequence, BkCurvilinearSingle2DFrame) {
  const us::Sequence s = us::read_sequence(plus("BkCurvilinearScanConvertedData.igs.mha"));
  EXPECT_EQ(s.width, 600);
  EXPECT_EQ(s.height, 400);
  ASSERT_EQ(s.frames.size(), 1u);
  EXPECT_EQ(pixel_sum(s.frames[0].image), 18776605);
  EXPECT_DOUBLE_EQ(s.frames[0].timestamp_s, 15.462571);
  EXPECT_EQ(Eigen::Vector3d(s.transform(0, "ReferenceToTracker")->block<3, 1>(0, 3)), Eigen::Vector3d(300, 400, 700));
  EXPECT_EQ(s.orientation, "MFA");
}

TEST(Sequence, RoundTripEveryRealFile) {
  TempDir tmp;
  for (const char* f : {"NwirePhantomFreehandCropped.igs.mha", "SpinePhantomFreehand.igs.mha", "Prostate10_video.igs.mhd",
                        "Prostate10_tracker.igs.mha", "BkCurvilinearScanConvertedData.igs.mha"}) {
    SCOPED_TRACE(f);
    const us::Sequence a = us::read_sequence(plus(f));
    for (const auto& [name, compress] : std::vector<std::pair<std::string, bool>>{
             {"z.igs.mha", true}, {"u.igs.mha", false}, {"x.igs.mhd", false}, {"y.mhd", true}}) {
      SCOPED_TRACE(name);
      const std::string out = (tmp / name).string();
      us::write_sequence(out, a, {compress});
      expect_same(a, us::read_sequence(out));
    }
  }
  EXPECT_TRUE(std::filesystem::exists(tmp / "x.raw"));
  EXPECT_TRUE(std::filesystem::exists(tmp / "y.zraw"));
}

// The written header against the PLUS-written one, key by key, in order.
TEST(Sequence, WrittenHeaderMatchesPlusKeyByKey) {
  TempDir tmp;
  for (const bool compress : {true, false}) {
    const std::string src = plus("NwirePhantomFreehandCropped.igs.mha");
    const std::string out = (tmp / "n.igs.mha").string();
    us::write_sequence(out, us::read_sequence(src), {compress});
    const auto want = header_lines(slurp(src));
    auto got = header_lines(slurp(out));
    if (!compress) {  // the original is compressed: the written one says False and has no size
      ASSERT_EQ(got[6].first, "CompressedData");
      EXPECT_EQ(got[6].second, "False");
      got.insert(got.begin() + 7, {"CompressedDataSize", "20002"});
      got[6].second = "True";
    }
    ASSERT_EQ(got.size(), want.size());
    for (std::size_t i = 0; i < want.size(); ++i) {
      EXPECT_EQ(got[i].first, want[i].first) << "line " << i;
      if (want[i].first == "CompressedDataSize") continue;  // another zlib level
      EXPECT_TRUE(same_numbers_or_text(got[i].second, want[i].second))
          << want[i].first << ": '" << got[i].second << "' vs '" << want[i].second << "'";
    }
    EXPECT_EQ(got.back().first, "ElementDataFile");
    EXPECT_EQ(got.back().second, "LOCAL");
  }
}

TEST(Sequence, WritesShortAndFloatPixels) {
  TempDir tmp;
  for (int type : {CV_16SC1, CV_32FC1, CV_8UC1}) {
    us::Sequence s;
    s.width = 7, s.height = 5;
    s.spacing_mm = {0.2, 0.25, 1};
    for (int i = 0; i < 3; ++i) {
      us::SequenceFrame f;
      f.image = cv::Mat(5, 7, type);
      cv::randu(f.image, -100, 100);
      f.timestamp_s = 0.04 * i;
      f.transforms["TransducerToCamera"].matrix(0, 3) = i + 0.1;
      f.transforms["MarkerToCamera"].valid = i != 1;
      f.fields["Note"] = "frame " + std::to_string(i);
      s.frames.push_back(f);
    }
    us::write_sequence((tmp / "s.mha").string(), s);
    const us::Sequence r = us::read_sequence((tmp / "s.mha").string());
    expect_same(s, r);
    EXPECT_FALSE(r.transform(1, "MarkerToCamera"));
  }
}

TEST(Sequence, BigEndianShortIsSwapped) {
  TempDir tmp;
  std::string h = "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\n"
                  "DimSize = 2 1 1\nElementType = MET_SHORT\nElementDataFile = LOCAL\n";
  h += std::string("\x01\x02\xff\xfe", 4);
  spit((tmp / "be.mha").string(), h);
  const us::Sequence s = us::read_sequence((tmp / "be.mha").string());
  EXPECT_EQ(s.frames[0].image.at<short>(0, 0), 0x0102);
  EXPECT_EQ(s.frames[0].image.at<short>(0, 1), static_cast<short>(0xfffe));
}

// --- malformed input: every error is a FileError naming the file and the field.

class Malformed : public ::testing::Test {
 protected:
  void expect_error(const std::string& bytes, const std::string& field, const std::string& name = "bad.mha") {
    const std::string p = (tmp_ / name).string();
    spit(p, bytes);
    try {
      us::read_sequence(p);
      ADD_FAILURE() << "expected FileError mentioning '" << field << "'";
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), HasSubstr(field));
      EXPECT_THAT(e.what(), HasSubstr(name));
    }
  }
  static std::string replace(std::string s, const std::string& a, const std::string& b) {
    const auto p = s.find(a);
    EXPECT_NE(p, std::string::npos) << a;
    return s.replace(p, a.size(), b);
  }
  TempDir tmp_;
  const std::string nwire_ = slurp(plus("NwirePhantomFreehandCropped.igs.mha"));
  const std::string bk_ = slurp(plus("BkCurvilinearScanConvertedData.igs.mha"));
};

TEST_F(Malformed, DimSizeDisagreesWithData) {
  expect_error(replace(bk_, "DimSize = 600 ", "DimSize = 601 "), "truncated");
  expect_error(replace(bk_, "DimSize = 600 ", "DimSize = 599 "), "DimSize");
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 200 150 21"), "decompresses to 600000 bytes");
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 200 150 19"), "frame 19 has no image");
  expect_error(replace(bk_, "DimSize = 600 ", "DimSize = -600 "), "DimSize");
  expect_error(replace(bk_, "NDims = 2", "NDims = 3"), "NDims");
}

TEST_F(Malformed, UnknownElementType) {
  expect_error(replace(bk_, "MET_UCHAR", "MET_QUATERNION"), "ElementType");
  expect_error(replace(bk_, "ElementType = MET_UCHAR\n", ""), "ElementType: missing");
}

TEST_F(Malformed, BadZlib) {
  std::string b = nwire_;
  const auto data = b.find("ElementDataFile = LOCAL\n") + 24;
  for (std::size_t i = data + 100; i < data + 400; ++i) b[i] = static_cast<char>(b[i] ^ 0x5a);
  expect_error(b, "CompressedData");
  std::string c = nwire_;
  c[data] = 'X';  // broken zlib header
  expect_error(c, "bad zlib stream");
}

TEST_F(Malformed, Truncated) {
  expect_error(nwire_.substr(0, nwire_.size() - 5000), "truncated");
  expect_error(nwire_.substr(0, nwire_.find("Seq_Frame0002_ImageStatus")), "ElementDataFile: missing");
  expect_error(nwire_.substr(0, nwire_.find("Seq_Frame0002_ImageStatus") + 10), "header line 47");
  expect_error(bk_.substr(0, bk_.size() - 1), "truncated");
  // CompressedDataSize says less than is there.
  expect_error(replace(nwire_, "CompressedDataSize = 20002", "CompressedDataSize = 20000"), "CompressedDataSize");
  // The external data file is shorter than the header claims.
  spit((tmp_ / "short.raw").string(), std::string(1000, '\0'));
  expect_error("NDims = 3\nDimSize = 64 64 3\nElementType = MET_UCHAR\nElementDataFile = short.raw\n", "truncated",
               "ext.mhd");
  expect_error("NDims = 3\nDimSize = 64 64 3\nElementType = MET_UCHAR\nElementDataFile = nothere.raw\n",
               "ElementDataFile", "ext2.mhd");
}

TEST_F(Malformed, HeaderClaimingTerabytesAllocatesNothing) {
  const auto t0 = std::chrono::steady_clock::now();
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 100000 100000 1000"), "DimSize");
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 2000 1500 200"), "zlib data can hold");
  expect_error(replace(bk_, "DimSize = 600                        400", "DimSize = 2000000 2000000"), "DimSize");
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 2147483648 2147483648 2147483648"), "DimSize");
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 200 150 99999999999999999999"), "DimSize");
  // Tiny frames, very many of them: the per-frame overhead is bounded too.
  expect_error(replace(nwire_, "DimSize = 200 150 20", "DimSize = 1 1 600000000"), "frames, more than the limit");
  spit((tmp_ / "tiny.raw").string(), std::string(10, '\0'));
  expect_error("NDims = 3\nDimSize = 100000 100000 100\nElementType = MET_FLOAT\nElementDataFile = tiny.raw\n",
               "DimSize", "tb.mhd");
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 1.0);
}

TEST_F(Malformed, NonNumericMatrices) {
  expect_error(replace(nwire_, "Seq_Frame0003_ProbeToTrackerTransform = 0.955505", "Seq_Frame0003_ProbeToTrackerTransform = abc"),
               "Seq_Frame0003_ProbeToTrackerTransform");
  expect_error(replace(nwire_, " -1947.25 0 0 0 1", " -1947.25 0 0 0"), "Seq_Frame0003_ProbeToTrackerTransform");
  expect_error(replace(nwire_, " -1947.25 0 0 0 1", " -1947.25 0 0 0 1 7"), "Seq_Frame0003_ProbeToTrackerTransform");
  expect_error(replace(nwire_, "Seq_Frame0004_Timestamp = ", "Seq_Frame0004_Timestamp = x"), "Seq_Frame0004_Timestamp");
  expect_error(replace(nwire_, "Seq_Frame0004_ProbeToTrackerTransformStatus = OK", "Seq_Frame0004_ProbeToTrackerTransformStatus = MAYBE"),
               "Seq_Frame0004_ProbeToTrackerTransformStatus");
  expect_error(replace(bk_, "ElementSpacing = 1 1", "ElementSpacing = 1 one"), "ElementSpacing");
}

TEST_F(Malformed, DuplicateOrMissingFrames) {
  // The same field twice (also with another zero padding).
  expect_error(replace(nwire_, "Seq_Frame0005_Timestamp", "Seq_Frame0004_Timestamp"), "duplicate");
  expect_error(replace(nwire_, "Seq_Frame0005_ImageStatus", "Seq_Frame4_ImageStatus"), "Seq_Frame4_ImageStatus: duplicate");
  // Fields for a frame with no image.
  expect_error(replace(nwire_, "Seq_Frame0019_Timestamp", "Seq_Frame0020_Timestamp"), "Seq_Frame0020_Timestamp");
  // A status without its transform, a malformed frame key, conflicting header keys.
  expect_error(replace(nwire_, "Seq_Frame0002_ProbeToTrackerTransform =", "Seq_Frame0002_ProbeToTrackerTransfor ="),
               "Seq_Frame0002_ProbeToTrackerTransformStatus");
  expect_error(replace(nwire_, "Seq_Frame0002_ImageStatus", "Seq_FrameX_ImageStatus"), "Seq_FrameX_ImageStatus");
  expect_error(replace(nwire_, "Offset = 0 0 0", "Offset = 0 0 0\nOffset = 1 1 1"), "Offset");
  // A gap: accepted by default (as PLUS does), refused when frames are required.
  const std::string gap = (tmp_ / "gap.mha").string();
  std::string g = nwire_;
  std::size_t a = g.find("Seq_Frame0007_"), b = g.find("Seq_Frame0008_");
  g.erase(a, b - a);
  spit(gap, g);
  const us::Sequence s = us::read_sequence(gap);
  EXPECT_FALSE(s.frames[7].has_fields);
  EXPECT_TRUE(s.frames[8].has_fields);
  us::ReadOptions strict;
  strict.require_frame_fields = true;
  EXPECT_THROW(us::read_sequence(gap, strict), FileError);
}

TEST_F(Malformed, GarbageIsAnErrorNotACrash) {
  expect_error(std::string("\x89PNG\r\n\x1a\n", 8) + std::string(100, '\0'), "bad.mha");
  expect_error("", "ElementDataFile: missing");
  expect_error("ElementDataFile = LOCAL\n", "DimSize: missing");
  expect_error("ObjectType = Mesh\nDimSize = 1 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\nx", "ObjectType");
  expect_error("DimSize = 1 1\nElementType = MET_UCHAR\nCompressedData = Maybe\nElementDataFile = LOCAL\nx", "CompressedData");
  expect_error("DimSize = 1 1\nElementType = MET_UCHAR\nElementDataFile = LIST\nx", "ElementDataFile");
}

// --- the incremental writer

TEST(SequenceWriter, KilledSessionLeavesReadableSequence) {
  TempDir tmp;
  us::Sequence layout;
  layout.width = 32, layout.height = 24;
  layout.spacing_mm = {0.1, 0.1, 1};
  layout.header["Note"] = "live";
  const std::string path = (tmp / "live.igs.mhd").string();
  auto frame = [](int i) {
    us::SequenceFrame f;
    f.image = cv::Mat(24, 32, CV_8UC1, cv::Scalar(i * 10));
    f.timestamp_s = i * 0.04;
    f.transforms["TransducerToCamera"].matrix(2, 3) = i;
    return f;
  };
  auto* w = new us::SequenceWriter(path, layout, CV_8UC1, 3);
  EXPECT_EQ(us::read_sequence(path).frames.size(), 0u);
  for (int i = 0; i < 7; ++i) w->append(frame(i));
  // "Killed" before close: 6 frames flushed (two header rewrites), a 7th frame in the .raw.
  std::fflush(nullptr);
  {
    const us::Sequence s = us::read_sequence(path);
    ASSERT_EQ(s.frames.size(), 6u);
    EXPECT_EQ(s.frames[5].image.at<uchar>(0, 0), 50);
    EXPECT_DOUBLE_EQ(s.frames[5].timestamp_s, 0.2);
    EXPECT_EQ(s.header.at("Note"), "live");
  }
  us::SequenceFrame wrong;
  wrong.image = cv::Mat(10, 10, CV_8UC1);
  EXPECT_THROW(w->append(wrong), mcscan::InvalidArgument);
  delete w;  // close(): final header
  const us::Sequence s = us::read_sequence(path);
  ASSERT_EQ(s.frames.size(), 7u);
  for (int i = 0; i < 7; ++i) {
    EXPECT_EQ(s.frames[i].image.at<uchar>(3, 3), i * 10);
    EXPECT_EQ(s.transform(i, "TransducerToCamera")->coeff(2, 3), i);
  }
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
}

// --- the streaming reader (read_sequence is built on it; parse_sequence decodes in memory)

TEST(SequenceReader, StreamsEveryRealFileAsTheInMemoryParserDecodesIt) {
  for (const char* f : {"NwirePhantomFreehandCropped.igs.mha", "SpinePhantomFreehand.igs.mha", "Prostate10_video.igs.mhd",
                        "Prostate10_tracker.igs.mha", "BkCurvilinearScanConvertedData.igs.mha"}) {
    SCOPED_TRACE(f);
    const std::string path = plus(f);
    const us::Sequence whole = us::parse_sequence(slurp(path), path, {}, std::filesystem::path(path).parent_path().string());
    us::SequenceReader r(path);
    ASSERT_EQ(r.frame_count(), whole.frames.size());
    EXPECT_EQ(r.layout().width, whole.width);
    for (const auto& fr : r.layout().frames) EXPECT_TRUE(fr.image.empty());  // fields only
    cv::Mat img;
    for (std::size_t i = 0; i < whole.frames.size(); ++i) {
      ASSERT_TRUE(r.next(img));
      EXPECT_EQ(cv::norm(img, whole.frames[i].image, cv::NORM_INF), 0) << i;
      const double ta = r.layout().frames[i].timestamp_s, tb = whole.frames[i].timestamp_s;
      EXPECT_TRUE(ta == tb || (std::isnan(ta) && std::isnan(tb))) << i;
    }
    EXPECT_FALSE(r.next(img));
    r.finish();
    // Random access, backwards too (zlib data is decoded again from the start).
    const std::size_t last = whole.frames.size() - 1;
    EXPECT_EQ(cv::norm(r.read(last), whole.frames[last].image, cv::NORM_INF), 0);
    EXPECT_EQ(cv::norm(r.read(0), whole.frames[0].image, cv::NORM_INF), 0);
    EXPECT_EQ(r.position(), 1u);
    EXPECT_THROW(r.read(last + 1), mcscan::InvalidArgument);
  }
}

TEST(SequenceReader, CorruptZlibIsAFileErrorNamingTheFile) {
  TempDir tmp;
  std::string b = slurp(plus("NwirePhantomFreehandCropped.igs.mha"));
  const std::size_t data = b.find("ElementDataFile = LOCAL\n") + 24;  // 20 frames in 20 002 bytes of zlib data
  for (std::size_t i = data + 10000; i < data + 10500; ++i) b[i] = static_cast<char>(b[i] ^ 0x5a);
  const std::string p = (tmp / "late.mha").string();
  spit(p, b);
  us::SequenceReader r(p);  // the header is fine
  cv::Mat img;
  std::size_t read = 0;
  try {
    while (r.next(img)) ++read;
    r.finish();
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("late.mha"));
    EXPECT_THAT(e.what(), HasSubstr("CompressedData"));
  }
  // Damaged Huffman data may still decode (to wrong pixels): zlib's Adler-32 then refuses the
  // stream at its end, in finish(); either way no more than the header's 20 frames come out.
  EXPECT_LE(read, 20u);
}
