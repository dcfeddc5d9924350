// io robustness (docs/robustness.md): frame patterns parsed by mcscan (no printf), '%' in paths,
// atomic outputs, recordings cut short at any point (partial video frames, unequal streams), and
// write errors (a file size limit) that never leave complete: true over missing frames.
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/io/image.h"
#include "mcscan/io/recording.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan_test.h"

namespace fs = std::filesystem;

namespace mcscan::io {
namespace {

using ::testing::HasSubstr;

using test::slurp;
using test::spit;

StereoCalibration small_calibration(cv::Size size = cv::Size(160, 120)) {
  StereoCalibration c;
  c.image_size = size;
  const double f = 1.1 * size.width;
  c.M1 = (cv::Mat_<double>(3, 3) << f, 0, 0.5 * size.width, 0, f, 0.5 * size.height, 0, 0, 1);
  c.M2 = c.M1.clone();
  c.D1 = cv::Mat::zeros(1, 5, CV_64F);
  c.D2 = cv::Mat::zeros(1, 5, CV_64F);
  c.R = cv::Mat::eye(3, 3, CV_64F);
  c.T = (cv::Mat_<double>(3, 1) << -5.0, 0, 0);
  return c;
}

cv::Mat frame(cv::Size size, int i, int eye) {
  cv::Mat m(size, CV_8UC3);
  cv::RNG rng(static_cast<std::uint64_t>(77 + 2 * i + eye));
  rng.fill(m, cv::RNG::UNIFORM, 0, 256);
  return m;
}

void write_recording(const fs::path& dir, StreamFormat format, int frames, bool finish = true) {
  RecordingWriterOptions o;
  o.dir = dir.string();
  o.format = format;
  o.manifest_every = 2;
  const StereoCalibration c = small_calibration();
  RecordingWriter w(o, c);
  for (int i = 0; i < frames; ++i) w.write(frame(c.image_size, i, 0), frame(c.image_size, i, 1));
  if (finish) w.finish();
}

std::string read_all(Recording& rec) {  // every frame decodes; returns "" or the error
  cv::Mat l, r;
  try {
    for (std::size_t i = 0; i < rec.frame_count(); ++i) rec.read(i, l, r);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

TEST(FramePattern, ParsedByMcscanNotPrintf) {
  auto p = parse_frame_pattern("left/%06d.png");
  ASSERT_TRUE(p);
  EXPECT_EQ(p->file(7), "left/000007.png");
  EXPECT_EQ(p->file(1234567), "left/1234567.png");
  p = parse_frame_pattern("a%%b_%d.png");  // %% is a literal %
  ASSERT_TRUE(p);
  EXPECT_EQ(p->file(3), "a%b_3.png");
  p = parse_frame_pattern("f%4i.pgm");
  ASSERT_TRUE(p);
  EXPECT_EQ(p->file(5), "f   5.pgm");
  // No frame-number conversion: a plain path, whatever other '%' it holds.
  EXPECT_FALSE(parse_frame_pattern("rec_100%breath/left.avi"));
  EXPECT_FALSE(parse_frame_pattern("%s%s%n%x.avi"));
  EXPECT_FALSE(parse_frame_pattern("frame%%.png"));
  EXPECT_THROW(parse_frame_pattern("%d_%d.png"), InvalidArgument);
}

TEST(FramePattern, PercentInFolderNamesWorks) {
  test::TempDir tmp;
  for (const char* name : {"rec_%s%s%s%n", "rec_100%breath", "%d"}) {
    const fs::path dir = tmp / name;
    write_recording(dir, StreamFormat::Png, 3);
    auto rec = open_recording(dir.string());  // was SIGSEGV (the path was a printf format)
    EXPECT_EQ(rec->frame_count(), 3u) << name;
    EXPECT_EQ(read_all(*rec), "") << name;
  }
}

TEST(FramePattern, NoMatchNamesThePatternAndLiteralPercentDoesNotLoop) {
  test::TempDir tmp;
  write_recording(tmp.path(), StreamFormat::Png, 2);
  const std::string manifest = slurp(tmp / "recording.yaml");
  std::string m = manifest;
  m.replace(m.find("left/%06d.png"), 13, "left/img_%04d.png");
  spit(tmp / "recording.yaml", m);
  try {
    open_recording(tmp.path().string());
    ADD_FAILURE() << "no error";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("no images match the pattern"));
    EXPECT_THAT(e.what(), HasSubstr("img_%04d.png"));
    EXPECT_THAT(e.what(), HasSubstr("'left'"));
  }
  // 'frame%%.png' with a file frame%.png: one image, not a stream (it looped forever).
  cv::imwrite((tmp / "left" / "frame%.png").string(), frame(cv::Size(160, 120), 0, 0));
  m = manifest;
  m.replace(m.find("left/%06d.png"), 13, "left/frame%%.png");
  spit(tmp / "recording.yaml", m);
  EXPECT_THROW(open_recording(tmp.path().string()), FileError);
}

TEST(AtomicFile, FailedWritesLeaveTheOldFileAndNoTemporary) {
  test::TempDir tmp;
  const std::string p = (tmp / "out.json").string();
  write_text_atomic(p, "old\n");
  {
    AtomicOutput out(p);
    out.out() << "half";
    // destroyed without commit (an exception): nothing replaced
  }
  EXPECT_EQ(slurp(p), "old\n");
  AtomicOutput out(p);
  out.out() << "new\n";
  out.commit();
  EXPECT_EQ(slurp(p), "new\n");
  std::size_t files = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(tmp.path())) ++files;
  EXPECT_EQ(files, 1u);  // no temporaries left
  EXPECT_THROW(write_text_atomic((tmp / "no" / "such" / "dir.json").string(), "x"), FileError);
  EXPECT_THROW(write_image_atomic((tmp / "x.unknown").string(), cv::Mat(4, 4, CV_8UC1)), FileError);
  write_image_atomic((tmp / "x.png").string(), cv::Mat(4, 4, CV_8UC1, cv::Scalar(9)));
  EXPECT_EQ(read_image((tmp / "x.png").string(), cv::IMREAD_UNCHANGED).at<unsigned char>(0, 0), 9);
}

TEST(Limits, EnvironmentOverridesAndErrorsNameTheVariable) {
  EXPECT_EQ(limit_value(limits::contour_points), limits::contour_points.default_value);
  ::setenv("MCSCAN_MAX_CONTOUR_POINTS", "12", 1);
  EXPECT_EQ(limit_value(limits::contour_points), 12u);
  try {
    check_limit(limits::contour_points, 13, "frame 4");
    ADD_FAILURE() << "no error";
  } catch (const InvalidArgument& e) {
    EXPECT_THAT(e.what(), HasSubstr("frame 4"));
    EXPECT_THAT(e.what(), HasSubstr("13"));
    EXPECT_THAT(e.what(), HasSubstr("MCSCAN_MAX_CONTOUR_POINTS"));
  }
  ::setenv("MCSCAN_MAX_CONTOUR_POINTS", "-3", 1);
  EXPECT_THROW(limit_value(limits::contour_points), InvalidArgument);
  ::unsetenv("MCSCAN_MAX_CONTOUR_POINTS");
}

TEST(ImageCap, DecodedSizeIsBoundedAndNamesTheFile) {
  test::TempDir tmp;
  const std::string p = (tmp / "big.png").string();
  cv::imwrite(p, cv::Mat(400, 500, CV_8UC1, cv::Scalar(0)));  // 200,000 pixels, a few hundred bytes
  ::setenv("MCSCAN_MAX_IMAGE_PIXELS", "100000", 1);
  try {
    read_image(p, cv::IMREAD_UNCHANGED);
    ADD_FAILURE() << "no error";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("big.png"));
  }
  ::unsetenv("MCSCAN_MAX_IMAGE_PIXELS");
  spit(tmp / "junk.png", "not a png");
  EXPECT_THROW(read_image((tmp / "junk.png").string(), cv::IMREAD_UNCHANGED), FileError);
}

// A killed writer: the streams hold a partial last frame and no index, the manifest lags.
TEST(KilledRecording, PartialVideoFrameAndUnequalStreamsGiveAReadablePrefix) {
  test::TempDir tmp;
  write_recording(tmp.path(), StreamFormat::Video, 6);
  // Cut each AVI in the middle of its last frames (as a SIGKILL while encoding would) and mark
  // the manifest incomplete with the count the writer had reached.
  for (const char* name : {"left.avi", "right.avi"}) {
    const auto size = fs::file_size(tmp / name);
    fs::resize_file(tmp / name, size * (name[0] == 'l' ? 70 : 80) / 100);
  }
  std::string m = slurp(tmp / "recording.yaml");
  m.replace(m.find("complete: true"), 14, "complete: false");
  spit(tmp / "recording.yaml", m);
  auto rec = open_recording(tmp.path().string());
  EXPECT_GE(rec->frame_count(), 1u);
  EXPECT_LT(rec->frame_count(), 6u);
  EXPECT_EQ(read_all(*rec), "");
  // PNG streams of unequal length (killed between the left and the right frame).
  test::TempDir png;
  write_recording(png.path(), StreamFormat::Png, 4, /*finish=*/false);
  fs::remove(png / "right" / "000003.png");
  auto rec2 = open_recording(png.path().string());
  EXPECT_EQ(rec2->frame_count(), 3u);
  EXPECT_EQ(read_all(*rec2), "");
}

// Write errors: a file size limit (as a full disk) while recording. The run fails, and the
// manifest never says complete: true; what it says is readable.
TEST(WriteErrors, FileSizeLimitNeverGivesCompleteTrue) {
  for (StreamFormat format : {StreamFormat::Video, StreamFormat::Png}) {
    test::TempDir tmp;
    const pid_t pid = ::fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      std::signal(SIGXFSZ, SIG_IGN);  // writes beyond the limit fail with EFBIG instead
      // Per file: the AVIs pass it after a few frames; a PNG frame (57 KB of noise) at once.
      const rlim_t bytes = format == StreamFormat::Video ? 200 * 1024 : 20 * 1024;
      rlimit lim{bytes, bytes};
      ::setrlimit(RLIMIT_FSIZE, &lim);
      try {
        write_recording(tmp.path(), format, 30);
      } catch (const Error&) {
        ::_exit(3);  // the expected failure
      }
      ::_exit(0);
    }
    int status = 0;
    ::waitpid(pid, &status, 0);
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 3) << to_string(format) << ": the writer did not report the write error";
    const std::string m = slurp(tmp / "recording.yaml");
    EXPECT_THAT(m, HasSubstr("complete: false")) << to_string(format);
    try {
      auto rec = open_recording(tmp.path().string());
      EXPECT_EQ(read_all(*rec), "") << to_string(format);
      EXPECT_LT(rec->frame_count(), 30u);
    } catch (const FileError& e) {
      // Failed before the first frame: a recording without frames (the PNG pattern matches none).
      EXPECT_THAT(e.what(), ::testing::AnyOf(HasSubstr("no frames"), HasSubstr("no images match"))) << to_string(format);
    }
  }
}

// fuzz_calibration's finding: OpenCV's FileStorage parser let a std::length_error out of
// read_stereo_calibration (an abort); now a FileError naming the file. The input is kept in
// tests/data/fuzz (its first byte is the fuzzer's reader selector).
TEST(FuzzFindings, CalibrationParserLengthErrorIsAFileError) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/calibration-length-error.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  const std::string ext = static_cast<unsigned char>(bytes[0]) % 3 == 1 ? "c.xml" : "c.yaml";
  spit(tmp / ext, bytes.substr(1));
  EXPECT_THROW(read_stereo_calibration((tmp / ext).string(), cv::Size(640, 480)), FileError);
}

// fuzz_calibration's third finding: a root that is not a map made cv::FileStorage::operator[]
// throw a cv::Exception out of read_stereo_calibration (an abort); now a FileError naming the file.
TEST(FuzzFindings, CalibrationOfAnUnexpectedStructureIsAFileError) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/calibration-unexpected-node.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  spit(tmp / "c.yaml", bytes.substr(1));
  try {
    read_stereo_calibration((tmp / "c.yaml").string(), cv::Size(640, 480));
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("c.yaml"));
  }
}

// fuzz_calibration: a hand-eye file whose key is not a scalar let YAML::TypedBadConversion out of
// read_hand_eye (the CLI's "unexpected error"); any YAML exception is now a FileError.
TEST(FuzzFindings, HandEyeOfAnUnexpectedStructureIsAFileError) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/calibration-hand-eye-bad-key.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  spit(tmp / "hand_eye.yaml", bytes.substr(1));
  try {
    read_hand_eye((tmp / "hand_eye.yaml").string());
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("hand_eye.yaml"));
  }
}

// fuzz_calibration: OpenCV 4.6's YAML parser looped forever (a 12 s timeout in the fuzzer, a hang in
// `mcscan track`) on a root that starts with an indented list after a directive with text behind
// it. Calibrations are no longer read by OpenCV's parser (io/opencv_storage.cpp); these files are
// refused with an error naming them. Also the minimal forms of that loop.
TEST(FuzzFindings, CalibrationYamlThatHangsOpenCvIsRefusedFirst) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/calibration-yaml-loop.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  for (const std::string& text : {bytes.substr(1), std::string("%YAML:1.0\n  - a\nl  - b\n"),
                                  std::string("%YAML:1.0 ges:\n  - a\nl  - b\n")}) {
    spit(tmp / "c.yaml", text);
    try {
      read_stereo_calibration((tmp / "c.yaml").string(), cv::Size(640, 480));
      ADD_FAILURE() << "expected a FileError";
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr("c.yaml"));
    }
  }
  // A real OpenCV file passes the layout check (its error is the missing extrinsics; the real
  // stereo pair is read in Calibration.RealOpenCvSampleFiles).
  const std::string real = "/usr/share/doc/opencv-doc/examples/data/intrinsics.yml";
  if (!std::filesystem::exists(real)) return;
  try {
    read_stereo_calibration(real, cv::Size(640, 480));
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("'R'"));
  }
}

// fuzz_calibration's second finding: a matrix whose `cols` OpenCV reads as a huge number made
// cv::read allocate and clear gigabytes (a 12 s timeout in the fuzzer, an out-of-memory abort on
// a small machine); rows and cols are checked first (1..64, data of rows x cols numbers). The
// finding's bytes are not even YAML (OpenCV's parser took them): refused naming the line.
TEST(FuzzFindings, CalibrationMatrixOfHugeSizeIsRefusedBeforeAllocation) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/calibration-huge-matrix.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  spit(tmp / "c.yaml", bytes.substr(1));
  const auto t0 = std::chrono::steady_clock::now();
  try {
    read_stereo_calibration((tmp / "c.yaml").string(), cv::Size(640, 480));
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("c.yaml"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("line 11"));
  }
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 2.0);
  // A hand-written one: 100000 columns.
  spit(tmp / "big.yaml", "%YAML:1.0\nM1: !!opencv-matrix\n   rows: 3\n   cols: 100000\n   dt: d\n   data: [ 1., 2. ]\n");
  try {
    read_stereo_calibration((tmp / "big.yaml").string(), cv::Size(640, 480));
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("big.yaml"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("key 'M1': cols must be an integer in 1..64"));
  }
}

// fuzz_recording (2026-12-15): a stream name longer than the file system allows made
// std::filesystem::exists throw filesystem_error (ENAMETOOLONG) out of open_recording; it is a
// FileError naming the manifest now.
TEST(FuzzFindings, RecordingNamingAFileTooLongForTheFileSystemIsAFileError) {
  const std::string bytes = slurp(test::source_dir() / "tests/data/fuzz/recording-name-too-long.bin");
  ASSERT_FALSE(bytes.empty());
  test::TempDir tmp;
  std::filesystem::create_directories(tmp / "left");  // as in the fuzzer's folder: the left stream is found
  cv::imwrite((tmp / "left" / "000000.png").string(), cv::Mat(6, 8, CV_8UC3, cv::Scalar(1, 2, 3)));
  for (const std::string& text : {bytes, "left: left\nright: " + std::string(300, 'r') + "\ncalibration: c.yaml\n"}) {
    spit(tmp / "recording.yaml", text);
    try {
      open_recording(tmp.path().string());
      ADD_FAILURE() << "expected a FileError";
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::HasSubstr("recording.yaml"));
    }
  }
  // A calibration whose name is too long: "not found", with the reason.
  try {
    read_stereo_calibration((tmp / std::string(300, 'c')).string());
    ADD_FAILURE() << "expected a FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("calibration file not found"));
  }
}

}  // namespace
}  // namespace mcscan::io
