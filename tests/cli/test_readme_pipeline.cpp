// The README's worked pipeline, exactly as written there (between the pipeline:begin/end
// markers), run as a script by the INSTALLED binary (`cmake --install` into a scratch prefix)
// from an empty folder outside the repository: every file a line names is made by a line above
// it, and the installed data folder (share/mcscan) serves probes/... and markers/....
#include <sys/wait.h>

#include <fstream>
#include <regex>
#include <sstream>

#include "mcscan_test.h"

namespace mcscan {
namespace {

using test::slurp;

/// The shell lines of the README's pipeline block.
std::string readme_pipeline() {
  const std::string md = slurp(test::source_dir() / "README.md");
  const auto a = md.find("<!-- pipeline:begin -->"), b = md.find("<!-- pipeline:end -->");
  if (a == std::string::npos || b == std::string::npos || b < a) return {};
  std::string block = md.substr(a, b - a);
  const auto f0 = block.find("```sh\n"), f1 = block.rfind("```");
  if (f0 == std::string::npos || f1 == std::string::npos || f1 <= f0) return {};
  return block.substr(f0 + 6, f1 - f0 - 6);
}

TEST(ReadmePipeline, ChainsTopToBottomWithTheInstalledBinaryFromAnotherFolder) {
  const std::string script = readme_pipeline();
  ASSERT_FALSE(script.empty()) << "README.md has no ```sh block between <!-- pipeline:begin --> and <!-- pipeline:end -->";
  // Every command of the README's command table appears in the pipeline.
  for (const char* c : {"simulate recording", "simulate ultrasound", "fit-motion", "ncc", "view", "segment", "mesh",
                        "compare", "plan", "track", "live", "export-slicer", "evaluate", "reconstruct-volume", "segment-volume"})
    EXPECT_NE(script.find(std::string("mcscan ") + c + " "), std::string::npos) << "the pipeline never runs mcscan " << c;

  const test::TempDir tmp;
  const auto prefix = tmp / "prefix", work = tmp / "work";
  std::filesystem::create_directories(work);
  ASSERT_EQ(test::shell("cmake --install '" + std::string(MCSCAN_BINARY_DIR) + "' --prefix '" + prefix.string() + "' >'" +
               (tmp / "install.log").string() + "' 2>&1"),
            0)
      << slurp(tmp / "install.log");
  ASSERT_TRUE(std::filesystem::exists(prefix / "bin/mcscan"));
  ASSERT_TRUE(std::filesystem::exists(prefix / "share/mcscan/probes/linear_intraop.yaml"));
  std::ofstream(work / "pipeline.sh") << "set -euo pipefail\nset -x\n" << script;
  // The installed binary only: no MCSCAN_DATA, no source tree on the way (the folder is outside it).
  const std::string cmd = "cd '" + work.string() + "' && env -u MCSCAN_DATA -u MCSCAN_BIN PATH='" + (prefix / "bin").string() +
                          ":/usr/bin:/bin' bash pipeline.sh >'" + (tmp / "run.log").string() + "' 2>&1";
  const int code = test::shell(cmd);
  const std::string log = slurp(tmp / "run.log");
  ASSERT_EQ(code, 0) << "the README pipeline failed; the last lines of its log:\n"
                     << log.substr(log.size() > 6000 ? log.size() - 6000 : 0);
  for (const char* f : {"fit.png", "plan.png", "ncc.png", "frame.png", "seg.png", "tumour.stl", "compare.json", "tumour_vol.stl", "compare_vol.json", "session/scene.mrml", "eval/report.html"})
    EXPECT_TRUE(std::filesystem::exists(work / f)) << f << " was not made";
  // evaluate printed its tables at the end.
  EXPECT_NE(log.find("| "), std::string::npos) << "evaluate printed no table";
  // Progress with named phases and a fixed total (the log is not a terminal: plain lines): the
  // session's five phases and evaluate's. Shorter phases (simulate ultrasound's rendering, ncc's
  // tracking) print only when they last over 2 s, which depends on the machine: not asserted here
  // (tests/core covers the 2 s rule).
  for (const char* phase : {"1/5 learn", "3/5 approach+scan", "evaluate: "})
    EXPECT_NE(log.find(phase), std::string::npos) << "no progress line '" << phase << "' in the pipeline's log";
}

}  // namespace
}  // namespace mcscan
