// Never overwrite by accident, bounded resources and crash-consistent outputs, through the CLI
// (docs/robustness.md). The kill loop runs MCSCAN_KILLS kills of each writer (default 4 here;
// scripts/crash-test runs 50+ and prints the figure).
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <thread>

#include "mcscan/core/error.h"
#include "mcscan/io/recording.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace fs = std::filesystem;

namespace mcscan {
namespace {

using ::testing::HasSubstr;

using test::slurp;
using test::spit;

// Runs mcscan with `args`; returns the exit code, its output (the log goes to stdout) in *err.
int run(const std::string& args, std::string* err = nullptr) {
  test::TempDir tmp;
  const std::string cmd = test::mcscan_bin() + " --log-level error " + args + " >" + (tmp / "err").string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  if (err) *err = slurp(tmp / "err");
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : 128;
}

const fs::path kPlus = test::shared("data/plus");

TEST(OutputGuard, AnOutputThatIsAnInputIsRefusedAndTheInputKept) {
  test::TempDir tmp;
  const fs::path seq = tmp / "X.igs.mha";
  fs::copy_file(kPlus / "NwirePhantomFreehandCropped.igs.mha", seq);
  const std::string before = slurp(seq);
  std::string err;
  EXPECT_NE(run("segment " + seq.string() + " --out " + seq.string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("--out"));
  EXPECT_THAT(err, HasSubstr("input"));
  EXPECT_NE(run("ncc " + seq.string() + " --json " + seq.string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("--json"));
  // Another spelling of the same file, and a hard link to it.
  EXPECT_NE(run("ncc " + seq.string() + " --csv " + (tmp / "." / "X.igs.mha").string()), 0);
  fs::create_hard_link(seq, tmp / "link.mha");
  EXPECT_NE(run("ncc " + seq.string() + " --plot " + (tmp / "link.mha").string()), 0);
  EXPECT_EQ(slurp(seq), before);
  // compare M --json M
  const fs::path mesh = tmp / "m.stl";
  spit(mesh, "solid t\nendsolid t\n");
  EXPECT_NE(run("compare " + mesh.string() + " --ct " + mesh.string() + " --json " + mesh.string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("--json"));
  EXPECT_EQ(slurp(mesh), "solid t\nendsolid t\n");
  // Two outputs on one file.
  EXPECT_NE(run("ncc " + seq.string() + " --csv " + (tmp / "o").string() + " --json " + (tmp / "o").string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("also given as --csv"));
}

TEST(OutputGuard, AFailedCommandLeavesAnExistingOutput) {
  test::TempDir tmp;
  const fs::path out = tmp / "x.contours.json";
  spit(out, "keep\n");
  // Nothing segmented (a seed outside the image): an error, and no contours file written.
  std::string err;
  EXPECT_NE(run("segment " + (kPlus / "NwirePhantomFreehandCropped.igs.mha").string() + " --seed 9999,1 --out " +
                    out.string(), &err),
            0);
  EXPECT_EQ(slurp(out), "keep\n");
  for (const auto& e : fs::directory_iterator(tmp.path())) EXPECT_EQ(e.path().filename(), "x.contours.json");  // no temporaries
}

TEST(OutputGuard, RecordingFolderNeedsOverwriteAndOnlyOursIsCleared) {
  test::TempDir tmp;
  const fs::path rec = tmp / "rec";
  const std::string sim = "simulate recording --seconds 0.2 --format png --out " + rec.string();
  ASSERT_EQ(run(sim), 0);
  std::string err;
  EXPECT_NE(run(sim, &err), 0);
  EXPECT_THAT(err, HasSubstr("--overwrite"));
  spit(rec / "stale.txt", "from another run");
  ASSERT_EQ(run(sim + " --overwrite"), 0);
  EXPECT_FALSE(fs::exists(rec / "stale.txt"));  // cleared first: no mixing of two runs
  EXPECT_EQ(io::open_recording(rec.string())->frame_count(), 5u);
  // A folder that is not an mcscan recording is never cleared.
  const fs::path mine = tmp / "mine";
  fs::create_directories(mine);
  spit(mine / "thesis.tex", "precious");
  EXPECT_NE(run("simulate recording --seconds 0.2 --format png --overwrite --out " + mine.string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("not an mcscan output"));
  EXPECT_EQ(slurp(mine / "thesis.tex"), "precious");
  // A file where a folder is expected.
  EXPECT_NE(run("simulate recording --seconds 0.2 --out " + (mine / "thesis.tex").string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("not a folder"));
  // An incremental sequence (.mhd + .raw) is not replaced without --overwrite.
  const fs::path mhd = tmp / "us.mhd";
  ASSERT_EQ(run("simulate ultrasound --seconds 0.2 --out " + mhd.string()), 0);
  EXPECT_NE(run("simulate ultrasound --seconds 0.2 --out " + mhd.string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("--overwrite"));
  EXPECT_EQ(run("simulate ultrasound --seconds 0.2 --overwrite --out " + mhd.string()), 0);
}

TEST(Plausibility, TrackRefusesACalibrationOfAnotherImageSize) {
  const std::string img = "/usr/share/visp-images-data/ViSP-images/calibration/grid36-01.pgm";
  if (!fs::exists(img)) GTEST_SKIP() << "visp-images-data not installed";
  test::TempDir tmp;
  spit(tmp / "calib.yaml",
       "%YAML:1.0\n---\nimage_width: 720\nimage_height: 576\n"
       "M1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 800., 0., 360., 0., 800., 288., 0., 0., 1. ]\n"
       "D1: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n"
       "M2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 800., 0., 360., 0., 800., 288., 0., 0., 1. ]\n"
       "D2: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n"
       "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n"
       "T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -5., 0., 0. ]\n");
  std::string err;
  EXPECT_NE(run("track " + img + " --pattern " + (test::source_dir() / "datasets/markers/visp_grid36.yaml").string() +
                    " --calibration " + (tmp / "calib.yaml").string(),
                &err),
            0);
  EXPECT_THAT(err, HasSubstr("720x576"));
  EXPECT_THAT(err, HasSubstr("grid36-01.pgm"));
}

TEST(Limits, UnboundedInputsFailFastNamingTheCap) {
  test::TempDir tmp;
  std::string err;
  // A trace without line breaks (was 2.2 GB and 31 s on /dev/zero).
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_NE(run("fit-motion --trace /dev/zero", &err), 0);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 20.0);
  EXPECT_THAT(err, HasSubstr("MCSCAN_MAX_LINE_BYTES"));
  // A manifest matrix expanding to 10^12 experiments.
  spit(tmp / "m.yaml",
       "name: huge\nmatrix:\n  - name: h\n    kind: fit-motion\n    scenes: [phantom, phantom, phantom, phantom, phantom, phantom, phantom, phantom, phantom, phantom]\n"
       "    profiles: [1, 2, 3, 1, 2, 3, 1, 2, 3, 1]\n    axes: [x, y, z, x, y, z, x, y, z, x]\n    trials: 1000\n");
  EXPECT_NE(run("evaluate " + (tmp / "m.yaml").string() + " --out " + (tmp / "ev").string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("MCSCAN_MAX_EXPERIMENTS"));
  // 900,000 listed experiments were accepted and started: a list beyond the cap is refused before
  // anything runs (10,001 entries; the cap is checked before each entry is read).
  {
    std::ofstream f(tmp / "long.yaml");
    f << "name: long\nexperiments:\n";
    for (int i = 0; i <= 10000; ++i) f << "  - {name: e" << i << ", kind: fit-motion}\n";
  }
  EXPECT_NE(run("evaluate " + (tmp / "long.yaml").string() + " --out " + (tmp / "ev2").string(), &err), 0);
  EXPECT_THAT(err, HasSubstr("10001"));
  EXPECT_THAT(err, HasSubstr("MCSCAN_MAX_EXPERIMENTS"));
  EXPECT_TRUE(!fs::exists(tmp / "ev2") || fs::is_empty(tmp / "ev2"));
  // A contour of 10^5 points (the self-intersection check is quadratic).
  {
    std::ofstream f(tmp / "c.json");
    f << "{\"format\": \"mcscan-contours\", \"version\": 1, \"frames\": [{\"frame\": 0, \"points_px\": [";
    for (int i = 0; i < 100000; ++i) f << (i ? "," : "") << "[" << 50 + 40 * std::cos(i * 6.283185307 / 100000) << ","
                                       << 50 + 40 * std::sin(i * 6.283185307 / 100000) << "]";
    f << "]}]}\n";
  }
  EXPECT_NE(run("mesh " + (kPlus / "NwirePhantomFreehandCropped.igs.mha").string() + " --contours " +
                    (tmp / "c.json").string() + " --out " + (tmp / "m.stl").string(),
                &err),
            0);
  EXPECT_THAT(err, HasSubstr("MCSCAN_MAX_CONTOUR_POINTS"));
}

// Issue 15: on a full disk `simulate recording` exited 0 with `complete: true, frame_count: 250`
// though only 90 frames decoded. Under a 200 KB file size limit (the shell's `ulimit -f`, SIGXFSZ
// ignored: writes fail with EFBIG as with ENOSPC) it exits 1 naming the error, the manifest says
// `complete: false`, and every frame it admits decodes.
TEST(WriteErrors, SimulateRecordingOnAFullDiskFailsAndIsNotComplete) {
  for (const std::string format : {"video", "png"}) {
    test::TempDir tmp;
    const fs::path rec = tmp / "rec";
    const std::string cmd = "ulimit -f 400; trap '' XFSZ; exec " + test::mcscan_bin() +
                            " --log-level error simulate recording --seconds 4 --threads 1 --format " + format + " --out " +
                            rec.string() + " >" + (tmp / "err").string() + " 2>&1";
    const int status = std::system(cmd.c_str());  // /bin/sh
    ASSERT_TRUE(WIFEXITED(status)) << format;
    EXPECT_EQ(WEXITSTATUS(status), 1) << format << ": " << slurp(tmp / "err");
    EXPECT_THAT(slurp(tmp / "err"), ::testing::AnyOf(HasSubstr("File too large"), HasSubstr("disk full"))) << format;
    ASSERT_TRUE(fs::exists(rec / "recording.yaml")) << format;
    EXPECT_THAT(slurp(rec / "recording.yaml"), HasSubstr("complete: false")) << format;
    try {
      auto r = io::open_recording(rec.string());
      cv::Mat l, rr;
      for (std::size_t i = 0; i < r->frame_count(); ++i) r->read(i, l, rr);
      EXPECT_LT(r->frame_count(), 100u) << format;  // 4 s at 25 fps = 100 frames were asked for
    } catch (const FileError& e) {
      EXPECT_THAT(e.what(), ::testing::AnyOf(HasSubstr("no frames"), HasSubstr("no images match"))) << format;
    }
  }
}

// ------------------------------------------------------------------ kill at random points

int kills() {
  const char* e = std::getenv("MCSCAN_KILLS");
  return e && *e ? std::max(1, std::atoi(e)) : 4;
}

// Starts mcscan `args` and SIGKILLs it `delay_s` after `started` exists (the writer is under
// way; the start-up time varies with the machine's load), or after `delay_s` from the start when
// `started` is empty.
// `started` is reached when the file exists and no longer contains `not_yet` (the writer has
// counted frames in it).
void run_and_kill(const std::string& args, double delay_s, const fs::path& started = {}, const std::string& not_yet = {}) {
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const std::string cmd = "exec " + test::mcscan_bin() + " --log-level off " + args + " >/dev/null 2>&1";
    ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  if (!started.empty())
    for (int i = 0; i < 1200 && ::waitpid(pid, nullptr, WNOHANG) == 0; ++i) {
      if (fs::exists(started) && (not_yet.empty() || slurp(started).find(not_yet) == std::string::npos)) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
  ::kill(pid, SIGKILL);
  int status = 0;
  ::waitpid(pid, &status, 0);
}

// Every killed recording folder opens and every frame it admits decodes; a folder killed before
// its first frame has at most a manifest with no frames.
TEST(KillLoop, SimulateRecordingLeavesAReadablePrefix) {
  std::mt19937 rng(12345);
  std::uniform_real_distribution<double> when(0.0, 3.0);
  int readable = 0, empty = 0;
  for (int k = 0; k < kills(); ++k) {
    test::TempDir tmp;
    const std::string format = k % 2 ? "png" : "video";
    // Every 5th kill during start-up, the others 0-3 s after the manifest first counts frames.
    run_and_kill("simulate recording --seconds 4 --threads 1 --format " + format + " --out " + (tmp / "rec").string(),
                 when(rng), k % 5 == 4 ? fs::path() : tmp / "rec" / "recording.yaml", "frame_count: 0\n");
    if (!fs::exists(tmp / "rec" / "recording.yaml")) {
      ++empty;
      continue;
    }
    try {
      auto rec = io::open_recording((tmp / "rec").string());
      cv::Mat l, r;
      for (std::size_t i = 0; i < rec->frame_count(); ++i) rec->read(i, l, r);
      ++readable;
    } catch (const FileError& e) {
      const std::string what = e.what();
      if (what.find("no frames") != std::string::npos || what.find("no images match") != std::string::npos) ++empty;
      else ADD_FAILURE() << "kill " << k << " (" << format << "): " << e.what();
    }
  }
  std::printf("kill loop: %d kills of simulate recording, %d readable with frames, %d killed before the first frame\n",
              kills(), readable, empty);
}

TEST(KillLoop, SimulateUltrasoundLeavesAReadablePrefix) {
  std::mt19937 rng(54321);
  std::uniform_real_distribution<double> when(0.0, 3.0);
  int readable = 0, empty = 0;
  for (int k = 0; k < kills(); ++k) {
    test::TempDir tmp;
    run_and_kill("simulate ultrasound --seconds 6 --out " + (tmp / "us.mhd").string(), when(rng),
                 k % 5 == 4 ? fs::path() : tmp / "us.mhd", " 0\nKinds");  // DimSize = w h 0
    if (!fs::exists(tmp / "us.mhd")) {
      ++empty;
      continue;
    }
    try {
      const auto seq = ultrasound::read_sequence((tmp / "us.mhd").string());
      for (const auto& f : seq.frames) ASSERT_FALSE(f.image.empty());
      ++(seq.frames.empty() ? empty : readable);
    } catch (const FileError& e) {
      ADD_FAILURE() << "kill " << k << ": " << e.what();
    }
  }
  std::printf("kill loop: %d kills of simulate ultrasound, %d readable with frames, %d killed before the first frame\n", kills(),
              readable, empty);
}

// Issue 15: 2 of 6 SIGKILLs of `mcscan live` during learning left a learn/ recording that could
// not be read back ("cannot decode frame 148" with frame_count 149; "left has 80 frames but right
// has 81"). Killed 0-8 s after the learning recording first counts frames (learning takes >= 12
// s): every learn/ folder must open and every frame it admits decode, both eyes.
TEST(KillLoop, LiveDuringLearningLeavesAReadableLearnRecording) {
  std::mt19937 rng(2718);
  std::uniform_real_distribution<double> when(0.0, 8.0);
  int readable = 0, empty = 0;
  std::size_t frames = 0;
  const int n = std::getenv("MCSCAN_KILLS") ? kills() : 2;  // ~20 s a kill: 2 in the suite
  for (int k = 0; k < n; ++k) {
    test::TempDir tmp;
    const fs::path learn = tmp / "s" / "learn";
    run_and_kill("live --profile " + std::to_string(1 + k % 3) + " --seed " + std::to_string(k + 1) +
                     " --keep learn-video --out " + (tmp / "s").string(),
                 when(rng), learn / "recording.yaml", "frame_count: 0\n");
    EXPECT_FALSE(fs::exists(tmp / "s" / "metrics.json")) << "kill " << k << ": the session ended before the kill";
    if (!fs::exists(learn / "recording.yaml")) {
      ++empty;
      continue;
    }
    try {
      auto rec = io::open_recording(learn.string());
      cv::Mat l, r;
      for (std::size_t i = 0; i < rec->frame_count(); ++i) {
        rec->read(i, l, r);
        ASSERT_FALSE(l.empty() || r.empty()) << "kill " << k << ": frame " << i;
      }
      frames += rec->frame_count();
      ++readable;
    } catch (const FileError& e) {
      const std::string what = e.what();
      if (what.find("no frames") != std::string::npos) ++empty;
      else ADD_FAILURE() << "kill " << k << ": " << e.what();
    }
  }
  std::printf("kill loop: %d kills of live during learning, %d learn/ recordings readable with frames (%zu frames in all), "
              "%d killed before the first frame\n",
              n, readable, frames, empty);
}

}  // namespace
}  // namespace mcscan
