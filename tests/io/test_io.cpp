// io: stereo calibration files (ours and OpenCV's real samples), the recording writer and loader
// (simulated recordings, user recordings), and the errors on bad input.
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/image.h"
#include "mcscan/io/media.h"
#include "mcscan/io/prefetch.h"
#include "mcscan/io/raw_avi.h"
#include "mcscan/io/recording.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan_test.h"

namespace fs = std::filesystem;

namespace mcscan::io {
namespace {

using ::testing::HasSubstr;

const fs::path kOpenCvData = "/usr/share/doc/opencv-doc/examples/data";

using test::slurp;
using test::spit;

// Expects `fn` to throw FileError whose message contains every one of `parts`.
template <typename Fn>
void expect_file_error(Fn fn, std::initializer_list<std::string> parts) {
  try {
    fn();
    ADD_FAILURE() << "no FileError thrown";
  } catch (const FileError& e) {
    for (const auto& p : parts) EXPECT_THAT(e.what(), HasSubstr(p));
  }
}

// A stereo calibration like an endoscope's (without the simulator: tests/io links only io).
StereoCalibration make_calibration(cv::Size size = cv::Size(240, 192)) {
  StereoCalibration c;
  c.image_size = size;
  const double f = 1.08 * size.width;
  c.M1 = (cv::Mat_<double>(3, 3) << f, 0, 0.5 * size.width + 2, 0, f, 0.5 * size.height - 1, 0, 0, 1);
  c.M2 = (cv::Mat_<double>(3, 3) << f * 1.002, 0, 0.5 * size.width - 3, 0, f * 1.002, 0.5 * size.height + 1, 0, 0, 1);
  c.D1 = (cv::Mat_<double>(1, 5) << -0.1, 0.05, 1e-4, -2e-4, 0);
  c.D2 = (cv::Mat_<double>(1, 5) << -0.09, 0.04, -1e-4, 1e-4, 0);
  cv::Rodrigues(cv::Vec3d(0.002, -0.008, 0.001), c.R);
  c.T = (cv::Mat_<double>(3, 1) << -5.0, 0.02, 0.03);
  c.compute_rectification();
  return c;
}

// Textured frames that differ per frame and eye.
cv::Mat make_frame(cv::Size size, int i, int eye, bool grey = false) {
  cv::Mat m(size, grey ? CV_8UC1 : CV_8UC3);
  cv::RNG rng(static_cast<std::uint64_t>(1000 + 2 * i + eye));
  rng.fill(m, cv::RNG::UNIFORM, 0, 256);
  cv::GaussianBlur(m, m, cv::Size(5, 5), 1.2);
  return m;
}

// A recording folder written by RecordingWriter with `frames` synthetic frames (240x192).
void write_recording(const fs::path& dir, StreamFormat format, std::size_t frames, std::vector<cv::Mat>* L = nullptr,
                     std::vector<cv::Mat>* R = nullptr) {
  RecordingWriterOptions o;
  o.dir = dir.string();
  o.format = format;
  o.source = "tests/io";
  RecordingWriter w(o, make_calibration());
  for (std::size_t i = 0; i < frames; ++i) {
    const cv::Mat l = make_frame(cv::Size(240, 192), static_cast<int>(i), 0), r = make_frame(cv::Size(240, 192), static_cast<int>(i), 1);
    if (L) L->push_back(l);
    if (R) R->push_back(r);
    w.write(l, r);
  }
  w.finish();
}

// ---------------------------------------------------------------- calibration

TEST(Calibration, WriteReadRoundTripKeepsEveryKey) {
  test::TempDir tmp;
  const StereoCalibration c = make_calibration(cv::Size(720, 576));
  write_stereo_calibration((tmp / "c.yaml").string(), c);
  const std::string text = slurp(tmp / "c.yaml");
  for (const char* key : {"M1:", "D1:", "M2:", "D2:", "R:", "T:", "image_width:", "image_height:", "R1:", "R2:", "P1:",
                          "P2:", "Q:"})
    EXPECT_THAT(text, HasSubstr(key));
  for (const char* ext : {"c.yaml", "c.xml", "c.json"}) {
    write_stereo_calibration((tmp / ext).string(), c);
    const StereoCalibration r = read_stereo_calibration((tmp / ext).string());
    EXPECT_EQ(r.image_size, c.image_size);
    for (auto [a, b] : {std::pair{&r.M1, &c.M1}, {&r.D1, &c.D1}, {&r.M2, &c.M2}, {&r.D2, &c.D2}, {&r.R, &c.R},
                        {&r.T, &c.T}, {&r.R1, &c.R1}, {&r.P2, &c.P2}, {&r.Q, &c.Q}})
      EXPECT_EQ(cv::norm(*a, *b, cv::NORM_INF), 0.0);
  }
}

// OpenCV writes the file (its YAML, XML and JSON, image_size as a cv::Size, R as a Rodrigues
// vector); mcscan reads it with yaml-cpp / tinyxml2 and gets the same numbers as OpenCV's reader.
TEST(Calibration, ReadsOpenCvsYamlXmlAndJsonToTheLastBit) {
  test::TempDir tmp;
  const StereoCalibration c = make_calibration(cv::Size(720, 576));
  cv::Mat rvec;
  cv::Rodrigues(c.R, rvec);
  for (const char* name : {"cv.yaml", "cv.xml", "cv.json"}) {
    const std::string path = (tmp / name).string();
    {
      cv::FileStorage fs(path, cv::FileStorage::WRITE);
      fs << "image_size" << c.image_size << "M1" << c.M1 << "D1" << c.D1 << "M2" << c.M2 << "D2" << c.D2 << "R" << rvec
         << "T" << c.T << "Q" << c.Q;
    }
    const StereoCalibration r = read_stereo_calibration(path);
    cv::FileStorage fs(path, cv::FileStorage::READ);
    cv::Mat m1, q, rv;
    fs["M1"] >> m1;
    fs["Q"] >> q;
    fs["R"] >> rv;
    EXPECT_EQ(r.image_size, c.image_size) << name;
    EXPECT_EQ(cv::norm(r.M1, m1, cv::NORM_INF), 0.0) << name;
    EXPECT_EQ(cv::norm(r.Q, q, cv::NORM_INF), 0.0) << name;
    cv::Mat rm;
    cv::Rodrigues(rv, rm);
    EXPECT_EQ(cv::norm(r.R, rm, cv::NORM_INF), 0.0) << name;
    EXPECT_LT(cv::norm(r.R, c.R, cv::NORM_INF), 1e-12) << name;
  }
}

// Hand-written files: the other forms OpenCV's files take, and what is wrong named exactly.
TEST(Calibration, HandWrittenFormsAndTheirErrors) {
  test::TempDir tmp;
  const StereoCalibration c = make_calibration(cv::Size(720, 576));
  write_stereo_calibration((tmp / "c.yaml").string(), c);
  const std::string good = slurp(tmp / "c.yaml");
  const std::string t_key = good.substr(good.find("\nT: "), good.find("\nR1: ") - good.find("\nT: "));
  auto with = [&](const std::string& name, const std::string& from, const std::string& to) {
    std::string text = good;
    text.replace(text.find(from), from.size(), to);
    spit(tmp / name, text);
    return (tmp / name).string();
  };
  // T as a plain list of numbers, R's data with YAML's + sign: accepted.
  const StereoCalibration r = read_stereo_calibration(with("list.yaml", t_key, "\nT: [ -5., 0, +0. ]"));
  EXPECT_EQ(r.T.at<double>(0), -5.0);
  EXPECT_EQ(r.T.rows, 3);
  // An XML sequence as <_> items.
  spit(tmp / "size.xml", "<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_size><_>720</_><_>576</_></image_size>\n"
                         "<M1 type_id=\"opencv-matrix\"><rows>3</rows><cols>3</cols><dt>d</dt><data>800. 0. 360. 0. 800. "
                         "288. 0. 0. 1.</data></M1>\n</opencv_storage>\n");
  expect_file_error([&] { read_stereo_calibration((tmp / "size.xml").string()); }, {"size.xml", "missing required key 'D1'"});
  expect_file_error([&] { read_stereo_calibration(with("nan.yaml", t_key, "\nT: [ .NaN, 0., 0. ]")); },
                    {"nan.yaml", "T", "non-finite"});
  expect_file_error([&] { read_stereo_calibration(with("word.yaml", t_key, "\nT: [ -5., abc, 0. ]")); },
                    {"word.yaml", "key 'T': data item 2 is not a number (got 'abc')"});
  expect_file_error([&] { read_stereo_calibration(with("two.yaml", t_key, "\nT: [ -5., 0. ]")); },
                    {"two.yaml", "key 'T' must hold 3 numbers (got 2)"});
  expect_file_error([&] { read_stereo_calibration(with("dt.yaml", "dt: d", "dt: 3d")); }, {"dt.yaml", "single-channel"});
  expect_file_error([&] { read_stereo_calibration(with("deep.yaml", t_key, "\nT: " + std::string(40, '[') + std::string(40, ']'))); },
                    {"deep.yaml", "nests deeper than"});
  expect_file_error([&] { read_stereo_calibration(with("dir.yaml", "%YAML:1.0", "%YAML:1.0 M1: 3")); },
                    {"dir.yaml", "%YAML:1.0 alone"});
  spit(tmp / "root.xml", "<?xml version=\"1.0\"?>\n<calibration><M1>1</M1></calibration>\n");
  expect_file_error([&] { read_stereo_calibration((tmp / "root.xml").string()); }, {"root.xml", "<opencv_storage>", "<calibration>"});
  spit(tmp / "bad.xml", "<?xml version=\"1.0\"?>\n<opencv_storage>\n<M1>1</M2>\n</opencv_storage>\n");
  expect_file_error([&] { read_stereo_calibration((tmp / "bad.xml").string()); }, {"bad.xml", "line 3"});
  spit(tmp / "list.yaml", "- 1\n- 2\n");
  expect_file_error([&] { read_stereo_calibration((tmp / "list.yaml").string()); }, {"list.yaml", "map of calibration entries"});
}

TEST(Calibration, ValidateNamesTheField) {
  StereoCalibration c = make_calibration(cv::Size(720, 576));
  auto expect_field = [](StereoCalibration x, const std::string& field) {
    try {
      x.validate();
      ADD_FAILURE() << "no throw for " << field;
    } catch (const InvalidArgument& e) {
      EXPECT_EQ(e.field(), field);
    }
  };
  StereoCalibration x = c;
  x.T = cv::Mat::zeros(3, 1, CV_64F);
  expect_field(x, "T");
  x = c;
  x.R = cv::Mat::eye(3, 3, CV_64F) * 2;
  expect_field(x, "R");
  x = c;
  x.D2 = cv::Mat::zeros(1, 3, CV_64F);
  expect_field(x, "D2");
  x = c;
  x.M1 = c.M1.clone();
  x.M1.at<double>(0, 0) = std::nan("");
  expect_field(x, "M1");
  x = c;
  x.image_size = cv::Size(0, 10);
  expect_field(x, "image_size");
}

TEST(Calibration, MissingFileKeyAndSizeAreNamed) {
  test::TempDir tmp;
  expect_file_error([&] { read_stereo_calibration((tmp / "nope.yaml").string()); }, {"nope.yaml", "not found"});
  spit(tmp / "garbage.yaml", "%YAML:1.0\nM1: [1, 2\n");
  expect_file_error([&] { read_stereo_calibration((tmp / "garbage.yaml").string()); }, {"garbage.yaml"});
  // Drop one key from a good file.
  const StereoCalibration c = make_calibration(cv::Size(720, 576));
  write_stereo_calibration((tmp / "c.yaml").string(), c);
  cv::FileStorage fs((tmp / "no_m2.yaml").string(), cv::FileStorage::WRITE);
  fs << "image_width" << 720 << "image_height" << 576 << "M1" << c.M1 << "D1" << c.D1 << "D2" << c.D2 << "R" << c.R
     << "T" << c.T;
  fs.release();
  expect_file_error([&] { read_stereo_calibration((tmp / "no_m2.yaml").string()); }, {"no_m2.yaml", "'M2'"});
  cv::FileStorage fs2((tmp / "no_size.yaml").string(), cv::FileStorage::WRITE);
  fs2 << "M1" << c.M1 << "D1" << c.D1 << "M2" << c.M2 << "D2" << c.D2 << "R" << c.R << "T" << c.T;
  fs2.release();
  expect_file_error([&] { read_stereo_calibration((tmp / "no_size.yaml").string()); }, {"no_size.yaml", "image_width"});
  EXPECT_EQ(read_stereo_calibration((tmp / "no_size.yaml").string(), cv::Size(720, 576)).image_size, cv::Size(720, 576));
}

// The real files of OpenCV's stereo_calib sample (Debian opencv-doc): stereo_calib.xml is the
// sample's image list (input), intrinsics.yml is the intrinsics half of its output.
TEST(Calibration, RealOpenCvSampleFiles) {
  if (!fs::exists(kOpenCvData / "stereo_calib.xml")) GTEST_SKIP() << "opencv-doc not installed";
  expect_file_error([&] { read_stereo_calibration((kOpenCvData / "stereo_calib.xml").string()); },
                    {"stereo_calib.xml", "'M1'", "image list"});
  expect_file_error([&] { read_stereo_calibration((kOpenCvData / "intrinsics.yml").string(), cv::Size(640, 480)); },
                    {"intrinsics.yml", "'R'"});

  // Calibrate the real chessboard pairs listed in the real stereo_calib.xml, keeping the real
  // intrinsics.yml fixed, and write extrinsics.yml as the sample does (R T R1 R2 P1 P2 Q).
  cv::FileStorage list((kOpenCvData / "stereo_calib.xml").string(), cv::FileStorage::READ);
  std::vector<std::string> names;
  list["imagelist"] >> names;
  ASSERT_EQ(names.size() % 2, 0u);
  const cv::Size board(9, 6);
  std::vector<std::vector<cv::Point3f>> obj;
  std::vector<std::vector<cv::Point2f>> c1, c2;
  cv::Size size;
  for (std::size_t i = 0; i + 1 < names.size(); i += 2) {
    cv::Mat l = cv::imread((kOpenCvData / names[i]).string(), cv::IMREAD_GRAYSCALE);
    cv::Mat r = cv::imread((kOpenCvData / names[i + 1]).string(), cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(l.empty());
    size = l.size();
    std::vector<cv::Point2f> pl, pr;
    if (!cv::findChessboardCorners(l, board, pl) || !cv::findChessboardCorners(r, board, pr)) continue;
    const cv::TermCriteria crit(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 30, 0.01);
    cv::cornerSubPix(l, pl, cv::Size(11, 11), cv::Size(-1, -1), crit);
    cv::cornerSubPix(r, pr, cv::Size(11, 11), cv::Size(-1, -1), crit);
    std::vector<cv::Point3f> o;
    for (int y = 0; y < board.height; ++y)
      for (int x = 0; x < board.width; ++x) o.emplace_back(25.0f * x, 25.0f * y, 0.0f);  // 25 mm squares
    obj.push_back(o);
    c1.push_back(pl);
    c2.push_back(pr);
  }
  ASSERT_GE(obj.size(), 8u);
  cv::FileStorage in((kOpenCvData / "intrinsics.yml").string(), cv::FileStorage::READ);
  cv::Mat M1, D1, M2, D2, R, T, E, F, R1, R2, P1, P2, Q;
  in["M1"] >> M1;
  in["D1"] >> D1;
  in["M2"] >> M2;
  in["D2"] >> D2;
  const double rms = cv::stereoCalibrate(obj, c1, c2, M1, D1, M2, D2, size, R, T, E, F, cv::CALIB_FIX_INTRINSIC);
  // The shipped intrinsics.yml was not made from exactly these detections (fixed, it leaves
  // ~1.8 px); a stereo fit that converged at all stays well below 3 px.
  EXPECT_LT(rms, 3.0);
  cv::stereoRectify(M1, D1, M2, D2, size, R, T, R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, 1, size);
  test::TempDir tmp;
  cv::FileStorage ex((tmp / "extrinsics.yml").string(), cv::FileStorage::WRITE);
  ex << "R" << R << "T" << T << "R1" << R1 << "R2" << R2 << "P1" << P1 << "P2" << P2 << "Q" << Q;
  ex.release();

  // The pair reads as one calibration; the image size comes from the first frame.
  const cv::Size first = cv::imread((kOpenCvData / "left01.jpg").string()).size();
  const StereoCalibration c = read_stereo_calibration(
      {(kOpenCvData / "intrinsics.yml").string(), (tmp / "extrinsics.yml").string()}, first);
  EXPECT_EQ(c.image_size, cv::Size(640, 480));
  EXPECT_NEAR(c.M1.at<double>(0, 0), 534.80326845051309, 1e-9);
  EXPECT_NEAR(c.D2.at<double>(0, 0), -0.16916358306948096, 1e-12);
  EXPECT_TRUE(c.has_rectification());
  // The sample's cameras sit side by side, a few squares apart.
  EXPECT_GT(c.baseline_mm(), 25.0);
  EXPECT_LT(c.baseline_mm(), 250.0);
  EXPECT_GT(std::abs(c.T.at<double>(0)), 0.9 * c.baseline_mm());
}

// ---------------------------------------------------------------- recordings

TEST(Recording, WriterLoaderRoundTripIsBitExactAndDeterministic) {
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir a, b;
    std::vector<cv::Mat> L, R;
    write_recording(a.path(), format, 6, &L, &R);
    write_recording(b.path(), format, 6);
    auto rec = open_recording(a.path().string());
    ASSERT_EQ(rec->frame_count(), 6u);
    EXPECT_DOUBLE_EQ(rec->fps(), 25.0);
    EXPECT_EQ(rec->calibration().image_size, cv::Size(240, 192));
    EXPECT_EQ(cv::norm(rec->calibration().Q, make_calibration().Q, cv::NORM_INF), 0.0);
    EXPECT_EQ(rec->source(), a.path().string());
    for (std::size_t i : {0, 1, 2, 3, 4, 5, 2, 0, 5}) {  // sequential, then random access
      cv::Mat l, r;
      rec->read(i, l, r);
      EXPECT_EQ(cv::norm(l, L[i], cv::NORM_INF), 0.0) << to_string(format) << " frame " << i;
      EXPECT_EQ(cv::norm(r, R[i], cv::NORM_INF), 0.0) << to_string(format) << " frame " << i;
    }
    cv::Mat l, r;
    EXPECT_THROW(rec->read(6, l, r), FileError);
    // Byte-identical files for identical frames.
    std::size_t files = 0;
    for (const auto& e : fs::recursive_directory_iterator(a.path())) {
      if (!e.is_regular_file()) continue;
      const fs::path rel = fs::relative(e.path(), a.path());
      EXPECT_EQ(slurp(e.path()), slurp(b.path() / rel)) << rel << " differs";
      ++files;
    }
    EXPECT_EQ(files, format == StreamFormat::Video ? 4u : 14u);
  }
}

// With a one-thread budget (evaluate --threads-per-job 1) each stream is encoded by the caller,
// without its worker thread: the same files, byte for byte.
TEST(Recording, OneThreadBudgetEncodesInLineToTheSameBytes) {
  const char* had = std::getenv("MCSCAN_THREADS");
  const std::string saved = had ? had : "";
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir threaded, in_line;
    setenv("MCSCAN_THREADS", "2", 1);
    write_recording(threaded.path(), format, 5);
    setenv("MCSCAN_THREADS", "1", 1);
    write_recording(in_line.path(), format, 5);
    std::size_t files = 0;
    for (const auto& e : fs::recursive_directory_iterator(threaded.path())) {
      if (!e.is_regular_file()) continue;
      const fs::path rel = fs::relative(e.path(), threaded.path());
      EXPECT_EQ(slurp(e.path()), slurp(in_line.path() / rel)) << to_string(format) << " " << rel << " differs";
      ++files;
    }
    EXPECT_EQ(files, format == StreamFormat::Video ? 4u : 12u);
  }
  if (had) setenv("MCSCAN_THREADS", saved.c_str(), 1);
  else unsetenv("MCSCAN_THREADS");
}

TEST(Recording, GreyStreamsRoundTrip) {
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir tmp;
    RecordingWriterOptions o;
    o.dir = tmp.path().string();
    o.format = format;
    o.grey = true;
    std::vector<cv::Mat> L;
    {
      RecordingWriter w(o, make_calibration());
      for (int i = 0; i < 3; ++i) {
        L.push_back(make_frame(cv::Size(240, 192), i, 0, true));
        w.write(L.back(), make_frame(cv::Size(240, 192), i, 1, true));
      }
      EXPECT_THROW(w.write(make_frame(cv::Size(240, 192), 0, 0), L[0]), InvalidArgument);
      w.finish();
    }
    auto rec = open_recording(tmp.path().string());
    for (std::size_t i = 0; i < 3; ++i) {
      cv::Mat l, r;
      rec->read(i, l, r);
      ASSERT_EQ(l.type(), CV_8UC1);
      EXPECT_EQ(cv::norm(l, L[i], cv::NORM_INF), 0.0);
    }
  }
}

// --format mjpeg: lossy Motion-JPEG AVI for recordings kept or shared where exact pixels are not
// needed. On a real photo (opencv-doc's aloe, shifted per frame): close to the frames (PSNR) and
// several times smaller than the lossless streams; colour and grey.
TEST(Recording, MjpegStreamsAreSmallAndClose) {
  const cv::Mat photo = cv::imread((kOpenCvData / "aloeL.jpg").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(photo.empty());
  const cv::Size size(240, 192);
  auto frame = [&](int i, int eye, bool grey) {
    cv::Mat f = photo(cv::Rect(40 + 3 * i + 7 * eye, 60 + 2 * i, 480, 384)).clone(), out;
    cv::resize(f, out, size, 0, 0, cv::INTER_AREA);
    if (grey) cv::cvtColor(out, out, cv::COLOR_BGR2GRAY);
    return out;
  };
  for (const bool grey : {false, true}) {
    SCOPED_TRACE(grey ? "grey" : "colour");
    std::uintmax_t bytes[2] = {0, 0};
    for (const StreamFormat format : {StreamFormat::Video, StreamFormat::Mjpeg}) {
      test::TempDir tmp;
      RecordingWriterOptions o;
      o.dir = tmp.path().string();
      o.format = format;
      o.grey = grey;
      std::vector<cv::Mat> L;
      {
        RecordingWriter w(o, make_calibration(size));
        for (int i = 0; i < 10; ++i) {
          L.push_back(frame(i, 0, grey));
          w.write(L.back(), frame(i, 1, grey));
        }
        w.finish();
      }
      bytes[format == StreamFormat::Mjpeg] = fs::file_size(tmp / "left.avi") + fs::file_size(tmp / "right.avi");
      auto rec = open_recording(tmp.path().string());
      ASSERT_EQ(rec->frame_count(), 10u);
      for (std::size_t i : {0, 9, 4}) {
        cv::Mat l, r;
        rec->read(i, l, r);
        ASSERT_EQ(l.type(), grey ? CV_8UC1 : CV_8UC3);
        const double psnr = cv::PSNR(l, L[i]);
        if (format == StreamFormat::Video) EXPECT_EQ(cv::norm(l, L[i], cv::NORM_INF), 0.0);
        else EXPECT_GT(psnr, 30.0) << "frame " << i;
      }
    }
    std::printf("%s 240x192 x 10 stereo frames: lossless %ju bytes, mjpeg %ju bytes (%.1fx smaller)\n", grey ? "grey" : "colour",
                bytes[0], bytes[1], double(bytes[0]) / double(bytes[1]));
    EXPECT_LT(bytes[1] * 2, bytes[0]);
  }
  EXPECT_EQ(parse_stream_format("mjpeg"), StreamFormat::Mjpeg);
  EXPECT_EQ(to_string(StreamFormat::Mjpeg), "mjpeg");
  EXPECT_THROW(parse_stream_format("h264"), InvalidArgument);
}

TEST(Recording, LoaderErrorsNameFileAndField) {
  test::TempDir tmp;
  write_recording(tmp.path(), StreamFormat::Png, 4);
  const std::string manifest = slurp(tmp / "recording.yaml");
  expect_file_error([&] { open_recording((tmp / "missing").string()); }, {"missing", "not found"});
  {
    test::TempDir empty;
    expect_file_error([&] { open_recording(empty.path().string()); }, {"recording.yaml"});
  }
  // Missing key.
  std::string m = manifest;
  m.replace(m.find("calibration: calibration.yaml"), 29, "");
  spit(tmp / "recording.yaml", m);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"recording.yaml", "'calibration'"});
  m = manifest;
  m.replace(m.find("right: right/%06d.png"), 21, "");
  spit(tmp / "recording.yaml", m);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"recording.yaml", "'right'"});
  // Missing calibration file.
  m = manifest;
  m.replace(m.find("calibration: calibration.yaml"), 29, "calibration: nope.yaml");
  spit(tmp / "recording.yaml", m);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"nope.yaml", "'calibration'"});
  spit(tmp / "recording.yaml", manifest);
  // Missing key in the calibration.
  const std::string calib = slurp(tmp / "calibration.yaml");
  std::string c = calib;
  c.replace(c.find("D2:"), 3, "XX:");
  spit(tmp / "calibration.yaml", c);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"calibration.yaml", "'D2'"});
  // Calibration image size differs from the frames.
  c = calib;
  c.replace(c.find("image_width: 240"), 16, "image_width: 320");
  spit(tmp / "calibration.yaml", c);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"calibration.yaml", "image_width", "320x192", "240x192"});
  spit(tmp / "calibration.yaml", calib);
  // Unequal frame counts.
  fs::rename(tmp / "right" / "000003.png", tmp / "moved.png");
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"recording.yaml", "4 frames", "3"});
  fs::rename(tmp / "moved.png", tmp / "right" / "000003.png");
  // frame_count disagrees with the streams.
  m = manifest;
  m.replace(m.find("frame_count: 4"), 14, "frame_count: 5");
  spit(tmp / "recording.yaml", m);
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"recording.yaml", "'frame_count'", "5"});
  // ... unless the recording says it is incomplete (an aborted run): the prefix is readable.
  m = manifest;
  m.replace(m.find("frame_count: 4"), 14, "frame_count: 2");
  m.replace(m.find("complete: true"), 14, "complete: false");
  spit(tmp / "recording.yaml", m);
  EXPECT_EQ(open_recording(tmp.path().string())->frame_count(), 2u);
  // A frame of another size.
  spit(tmp / "recording.yaml", manifest);
  cv::imwrite((tmp / "left" / "000002.png").string(), cv::Mat(100, 100, CV_8UC3, cv::Scalar::all(0)));
  auto rec = open_recording(tmp.path().string());
  cv::Mat l, r;
  rec->read(1, l, r);
  expect_file_error([&] { rec->read(2, l, r); }, {"left", "frame 2", "100x100", "240x192"});
  // Not YAML.
  spit(tmp / "recording.yaml", "left: [unclosed\n");
  expect_file_error([&] { open_recording(tmp.path().string()); }, {"recording.yaml"});
}

TEST(Recording, UserRecordingsTwoFoldersTwoVideosSideBySide) {
  test::TempDir ours;
  std::vector<cv::Mat> L, R;
  write_recording(ours.path(), StreamFormat::Png, 5, &L, &R);
  auto ref = open_recording(ours.path().string());
  test::TempDir user;
  // The user's calibration in OpenCV's split form (intrinsics + extrinsics), no image size.
  const StereoCalibration& c = ref->calibration();
  {
    cv::FileStorage in((user / "intrinsics.yml").string(), cv::FileStorage::WRITE);
    in << "M1" << c.M1 << "D1" << c.D1 << "M2" << c.M2 << "D2" << c.D2;
    cv::FileStorage ex((user / "extrinsics.xml").string(), cv::FileStorage::WRITE);
    ex << "R" << c.R << "T" << c.T;
  }
  // Two image folders with their own names.
  fs::create_directories(user / "cam_l");
  fs::create_directories(user / "cam_r");
  for (std::size_t i = 0; i < 5; ++i) {
    cv::imwrite((user / "cam_l" / ("img_" + std::to_string(10 + i) + ".png")).string(), L[i]);
    cv::imwrite((user / "cam_r" / ("img_" + std::to_string(10 + i) + ".png")).string(), R[i]);
  }
  spit(user / "folders.yaml", "fps: 25\ncalibration: [intrinsics.yml, extrinsics.xml]\nleft: cam_l\nright: cam_r\n");
  // Two videos.
  auto write_video = [&](const fs::path& p, const std::vector<cv::Mat>& frames) {
    cv::VideoWriter w(p.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc('F', 'F', 'V', '1'), 25.0, frames[0].size());
    ASSERT_TRUE(w.isOpened());
    for (const auto& f : frames) w.write(f);
  };
  write_video(user / "l.avi", L);
  write_video(user / "r.avi", R);
  spit(user / "videos.yaml", "calibration: [intrinsics.yml, extrinsics.xml]\nleft: l.avi\nright: r.avi\n");
  // One side-by-side video.
  std::vector<cv::Mat> sbs;
  for (std::size_t i = 0; i < 5; ++i) {
    cv::Mat both;
    cv::hconcat(L[i], R[i], both);
    sbs.push_back(both);
  }
  write_video(user / "sbs.avi", sbs);
  spit(user / "sbs.yaml", "calibration: [intrinsics.yml, extrinsics.xml]\nside_by_side: sbs.avi\n");

  for (const char* spec : {"folders.yaml", "videos.yaml", "sbs.yaml"}) {
    auto rec = open_recording((user / spec).string());
    ASSERT_EQ(rec->frame_count(), 5u) << spec;
    EXPECT_DOUBLE_EQ(rec->fps(), 25.0) << spec;
    EXPECT_EQ(rec->calibration().image_size, cv::Size(240, 192)) << spec;
    EXPECT_FALSE(rec->ground_truth_path().has_value());
    for (std::size_t i = 0; i < 5; ++i) {
      cv::Mat l, r;
      rec->read(i, l, r);
      EXPECT_EQ(cv::norm(l, L[i], cv::NORM_INF), 0.0) << spec << " frame " << i;
      EXPECT_EQ(cv::norm(r, R[i], cv::NORM_INF), 0.0) << spec << " frame " << i;
    }
  }
  // Bad user specs.
  spit(user / "both.yaml", "calibration: intrinsics.yml\nleft: l.avi\nright: r.avi\nside_by_side: sbs.avi\n");
  expect_file_error([&] { open_recording((user / "both.yaml").string()); }, {"both.yaml", "side_by_side"});
  write_video(user / "short.avi", std::vector<cv::Mat>(R.begin(), R.begin() + 3));
  spit(user / "short.yaml", "calibration: [intrinsics.yml, extrinsics.xml]\nleft: l.avi\nright: short.avi\n");
  expect_file_error([&] { open_recording((user / "short.yaml").string()); }, {"short.yaml", "5 frames", "3", "short.avi"});
  spit(user / "nofps.yaml", "calibration: [intrinsics.yml, extrinsics.xml]\nleft: cam_l\nright: cam_r\n");
  expect_file_error([&] { open_recording((user / "nofps.yaml").string()); }, {"nofps.yaml", "'fps'"});
  spit(user / "only_intr.yaml", "fps: 25\ncalibration: intrinsics.yml\nleft: cam_l\nright: cam_r\n");
  expect_file_error([&] { open_recording((user / "only_intr.yaml").string()); }, {"intrinsics.yml", "'R'"});
}

TEST(RecordingWriter, RejectsWrongFramesAndKeepsAReadablePrefix) {
  test::TempDir tmp;
  const StereoCalibration c = make_calibration(cv::Size(720, 576));
  RecordingWriterOptions o;
  o.dir = tmp.path().string();
  o.format = StreamFormat::Png;
  o.manifest_every = 2;
  cv::Mat f(576, 720, CV_8UC3, cv::Scalar(10, 20, 30));
  {
    RecordingWriter w(o, c);
    EXPECT_THROW(w.write(cv::Mat(100, 100, CV_8UC3), f), InvalidArgument);
    EXPECT_THROW(w.write(f, cv::Mat(576, 720, CV_8UC1)), InvalidArgument);
    for (int i = 0; i < 3; ++i) w.write(f, f);
    // destroyed without finish(): like an aborted run
  }
  const std::string m = slurp(tmp / "recording.yaml");
  EXPECT_THAT(m, HasSubstr("complete: false"));
  auto rec = open_recording(tmp.path().string());
  EXPECT_EQ(rec->frame_count(), 3u);
  EXPECT_THROW(parse_stream_format("mp4"), InvalidArgument);
  o.fps = -1;
  EXPECT_THROW((RecordingWriter{o, c}), InvalidArgument);
}

// ---------------------------------------------------------------- decode overlap, codec module

TEST(FramePrefetcher, DeliversEveryFrameInOrderAsRead) {
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir tmp;
    std::vector<cv::Mat> L, R;
    write_recording(tmp.path(), format, 7, &L, &R);
    auto rec = open_recording(tmp.path().string());
    FramePrefetcher pf(*rec, 2, 7, 2);
    std::size_t i = 0, expected = 2;
    cv::Mat l, r;
    while (pf.next(i, l, r)) {
      ASSERT_EQ(i, expected) << to_string(format);
      EXPECT_EQ(cv::norm(l, L[i], cv::NORM_INF), 0.0) << to_string(format) << " frame " << i;
      EXPECT_EQ(cv::norm(r, R[i], cv::NORM_INF), 0.0) << to_string(format) << " frame " << i;
      ++expected;
    }
    EXPECT_EQ(expected, 7u);
    EXPECT_FALSE(pf.next(i, l, r));
  }
}

TEST(FramePrefetcher, RethrowsTheDecodeErrorInOrder) {
  test::TempDir tmp;
  write_recording(tmp.path(), StreamFormat::Png, 5);
  auto rec = open_recording(tmp.path().string());
  fs::remove(tmp / "left" / "000003.png");  // frame 3 cannot be read
  FramePrefetcher pf(*rec, 1, 5);
  std::size_t i = 0;
  cv::Mat l, r;
  ASSERT_TRUE(pf.next(i, l, r));
  EXPECT_EQ(i, 1u);
  ASSERT_TRUE(pf.next(i, l, r));
  EXPECT_EQ(i, 2u);
  try {
    pf.next(i, l, r);
    FAIL() << "expected FileError for the missing frame";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("000003.png"));
  }
}

// ---------------------------------------------------------------- raw grey AVI (no codec module)

// A grey 720x576 recording of a real photo pair (opencv-doc's aloe stereo images, cropped and
// shifted per frame), written by the recording writer.
void write_aloe_grey_recording(const fs::path& dir, int frames, cv::Size size = cv::Size(720, 576)) {
  const cv::Mat L = read_image((kOpenCvData / "aloeL.jpg").string(), cv::IMREAD_GRAYSCALE);
  const cv::Mat R = read_image((kOpenCvData / "aloeR.jpg").string(), cv::IMREAD_GRAYSCALE);
  cv::Mat Lb, Rb;  // large enough for the crops
  cv::resize(L, Lb, cv::Size(size.width + 40, size.height + 40));
  cv::resize(R, Rb, Lb.size());
  RecordingWriterOptions o;
  o.dir = dir.string();
  o.grey = true;
  o.source = "tests/io aloe";
  RecordingWriter w(o, make_calibration(size));
  for (int i = 0; i < frames; ++i) {
    const cv::Rect crop(i % 17, (3 * i) % 13, size.width, size.height);
    w.write(Lb(crop).clone(), Rb(crop).clone());
  }
  w.finish();
}

// The frames of `path` through the codec module (OpenCV's FFmpeg backend, BGR to grey): the path
// every video took before the raw reader.
std::vector<cv::Mat> codec_module_grey_frames(const std::string& path) {
  VideoReader v;
  EXPECT_TRUE(v.open(path, cv::CAP_FFMPEG));
  std::vector<cv::Mat> out;
  cv::Mat f, g;
  while (v.read(f)) {
    if (f.channels() == 3) cv::cvtColor(f, g, cv::COLOR_BGR2GRAY);
    else g = f.clone();
    out.push_back(g.clone());
  }
  return out;
}

TEST(RawGreyAvi, FramesAreBitExactAgainstTheCodecModuleOnARealRecording) {
  test::TempDir tmp;
  write_aloe_grey_recording(tmp.path(), 12);
  for (const char* eye : {"left.avi", "right.avi"}) {
    const std::string path = (tmp / eye).string();
    const auto avi = RawGreyAvi::open(path);
    ASSERT_NE(avi, nullptr) << path << " is what the recording writer writes for grey: Y800";
    const std::vector<cv::Mat> codec = codec_module_grey_frames(path);
    ASSERT_EQ(codec.size(), 12u);
    EXPECT_EQ(avi->count(), codec.size());
    EXPECT_EQ(avi->size(), cv::Size(720, 576));
    EXPECT_DOUBLE_EQ(avi->fps(), 25.0);
    cv::Mat f;
    for (std::size_t k = codec.size(); k-- > 0;) {  // random access: last to first
      avi->read(k, f);
      ASSERT_EQ(f.type(), CV_8UC1);
      EXPECT_EQ(cv::norm(f, codec[k], cv::NORM_INF), 0.0) << eye << " frame " << k;
    }
    const uchar* buffer = f.data;
    avi->read(3, f);
    EXPECT_EQ(f.data, buffer) << "the caller's buffer is reused";
    EXPECT_THROW(avi->read(12, f), FileError);
  }
}

TEST(RawGreyAvi, RecordingReadsTheSameFramesAsThroughTheCodecModule) {
  test::TempDir tmp;
  write_aloe_grey_recording(tmp.path(), 8, cv::Size(242, 190));  // rows not 4-byte aligned
  ASSERT_NE(RawGreyAvi::open((tmp / "left.avi").string()), nullptr);  // the raw path is taken
  auto raw = open_recording(tmp.path().string());
  ::setenv("MCSCAN_RAW_AVI", "0", 1);
  auto codec = open_recording(tmp.path().string());
  ::unsetenv("MCSCAN_RAW_AVI");
  ASSERT_EQ(raw->frame_count(), codec->frame_count());
  EXPECT_DOUBLE_EQ(raw->fps(), codec->fps());
  raw->set_grey(true);
  cv::Mat a, b, c, d;
  for (std::size_t i = 0; i < raw->frame_count(); ++i) {
    raw->read(i, a, b);
    codec->read(i, c, d);
    ASSERT_EQ(a.type(), CV_8UC1);
    EXPECT_EQ(cv::norm(a, c, cv::NORM_INF), 0.0) << "left frame " << i;
    EXPECT_EQ(cv::norm(b, d, cv::NORM_INF), 0.0) << "right frame " << i;
  }
}

TEST(RawGreyAvi, OtherFilesAreLeftToTheCodecPath) {
  test::TempDir tmp;
  write_recording(tmp / "colour", StreamFormat::Video, 3);  // HuffYUV BGR
  EXPECT_EQ(RawGreyAvi::open((tmp / "colour" / "left.avi").string()), nullptr);
  write_aloe_grey_recording(tmp / "grey", 4, cv::Size(240, 192));
  const std::string good = (tmp / "grey" / "left.avi").string();
  ASSERT_NE(RawGreyAvi::open(good), nullptr);
  // Cut short (a killed writer): the chunks no longer fit their RIFF list.
  const std::string bytes = slurp(good);
  spit(tmp / "cut.avi", bytes.substr(0, bytes.size() - 60000));
  EXPECT_EQ(RawGreyAvi::open((tmp / "cut.avi").string()), nullptr);
  spit(tmp / "empty.avi", "");
  EXPECT_EQ(RawGreyAvi::open((tmp / "empty.avi").string()), nullptr);
  spit(tmp / "text.avi", "RIFF not really an AVI file at all");
  EXPECT_EQ(RawGreyAvi::open((tmp / "text.avi").string()), nullptr);
  EXPECT_EQ(RawGreyAvi::open((tmp / "missing.avi").string()), nullptr);
}

TEST(Media, ImagesRoundTripThroughTheCodecModule) {
  test::TempDir tmp;
  const cv::Mat m = make_frame(cv::Size(64, 48), 3, 0);
  const std::string p = (tmp / "a.png").string();
  ASSERT_TRUE(save_image(p, m));
  const cv::Mat back = load_image(p);
  ASSERT_EQ(back.size(), m.size());
  EXPECT_EQ(cv::norm(back, m, cv::NORM_INF), 0.0);
  EXPECT_TRUE(load_image((tmp / "missing.png").string()).empty());
  EXPECT_THROW(read_image((tmp / "missing.png").string(), cv::IMREAD_UNCHANGED), FileError);  // the checked form
  std::vector<unsigned char> buf;
  ASSERT_TRUE(encode_image(".png", m, buf));
  EXPECT_EQ(cv::norm(decode_image(buf, cv::IMREAD_UNCHANGED), m, cv::NORM_INF), 0.0);
  VideoReader v;
  EXPECT_FALSE(v.open((tmp / "missing.avi").string()));
  EXPECT_FALSE(v.is_open());
  cv::Mat f;
  EXPECT_FALSE(v.read(f));
}

}  // namespace
}  // namespace mcscan::io
