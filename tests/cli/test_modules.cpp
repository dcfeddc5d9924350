// The modules loaded on first use (mcscan/io/module.h, docs/performance.md "Start-up"): a module
// that is missing or cannot be loaded stops the command with an error naming its path and the
// loader's reason, and a non-zero exit; commands that need none start without them.
#include <sys/wait.h>

#include <fstream>

#include "mcscan/live/hardware_backends.h"
#include "mcscan/rosbag/bag.h"
#include "mcscan_test.h"

namespace mcscan {
namespace {

using ::testing::HasSubstr;

struct Outcome {
  int code = -1;
  std::string err;
};

Outcome run(const std::string& env, const std::string& args, const test::TempDir& tmp) {
  const auto err = tmp / "stderr.txt";
  const std::string cmd = env + " '" + test::mcscan_bin() + "' " + args + " >/dev/null 2>'" + err.string() + "' </dev/null";
  const int status = std::system(cmd.c_str());
  Outcome r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  r.err = test::slurp(err);
  return r;
}

// A file that is not a shared library, and an empty bag-named file (is_bag by its name).
void write(const std::filesystem::path& p, const std::string& text) { std::ofstream(p) << text; }

TEST(Modules, MissingBagModuleNamesItsPathAndExitsNonZero) {
  if (!rosbag::bag_support()) GTEST_SKIP() << "built without rosbag";
  test::TempDir tmp;
  write(tmp / "run.bag", "not a bag\n");
  const auto missing = (tmp / "nowhere" / "libmcscan_rosbag.so").string();
  const Outcome r = run("MCSCAN_ROSBAG_MODULE='" + missing + "'", "fit-motion '" + (tmp / "run.bag").string() + "'", tmp);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.err, HasSubstr(missing + " (missing)"));
  EXPECT_THAT(r.err, HasSubstr("MCSCAN_ROSBAG_MODULE"));
}

TEST(Modules, BagModuleThatFailsToLoadGivesTheLoadersReason) {
  if (!rosbag::bag_support()) GTEST_SKIP() << "built without rosbag";
  test::TempDir tmp;
  write(tmp / "run.bag", "not a bag\n");
  write(tmp / "libmcscan_rosbag.so", std::string(200, 'x'));  // not ELF (and not too short to say so)
  const auto bad = (tmp / "libmcscan_rosbag.so").string();
  const Outcome r = run("MCSCAN_ROSBAG_MODULE='" + bad + "'", "fit-motion '" + (tmp / "run.bag").string() + "'", tmp);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.err, HasSubstr(bad + " ("));
  EXPECT_THAT(r.err, HasSubstr("invalid ELF header"));  // dlerror's words
}

TEST(Modules, TheBagModuleIsFoundWithoutTheVariable) {
  if (!rosbag::bag_support()) GTEST_SKIP() << "built without rosbag";
  test::TempDir tmp;
  write(tmp / "run.bag", "not a bag\n");
  const Outcome r = run("", "fit-motion '" + (tmp / "run.bag").string() + "'", tmp);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.err, HasSubstr("cannot read as a ROS bag"));  // the module's own message: it loaded
}

TEST(Modules, MissingHardwareModuleStopsTheServedSimulatorWithItsPath) {
  if (!live::hardware_backend_built("igtl")) GTEST_SKIP() << "built without OpenIGTLink";
  test::TempDir tmp;
  const auto missing = (tmp / "libmcscan_hw.so").string();
  const Outcome r = run("MCSCAN_HW_MODULE='" + missing + "'", "serve sim-dvrk --no-ros --no-stdin --duration 1", tmp);
  EXPECT_NE(r.code, 0);
  EXPECT_THAT(r.err, HasSubstr(missing + " (missing)"));
  EXPECT_THAT(r.err, HasSubstr("hardware back-ends"));
}

}  // namespace
}  // namespace mcscan
