// mcscan evaluate: manifest expansion and validation, the child-process runner (resume, changed
// experiments, shards, failures) on the real breathing traces, tables, and the HTML report in
// headless Chromium.
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/pipeline/evaluate.h"
#include "mcscan/pipeline/evaluate_report.h"
#include "mcscan/reconstruction/mesh.h"
#include "mcscan_test.h"

namespace fs = std::filesystem;
using nlohmann::json;
using namespace mcscan;
using namespace mcscan::pipeline;
using ::testing::HasSubstr;

namespace {

std::string read_text(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

void write_text(const fs::path& p, const std::string& s) {
  std::ofstream f(p, std::ios::binary);
  f << s;
}

std::string invalid_message(const std::string& yaml) {
  try {
    parse_manifest(yaml, "/tmp", "test.yaml");
  } catch (const InvalidArgument& e) {
    return e.what();
  } catch (const FileError& e) {
    return std::string("FileError: ") + e.what();
  }
  return "(accepted)";
}

const char* kMatrix = R"(
name: paper-like
matrix:
  - name: t1
    kind: fit-motion
    scenes: [phantom, exvivo]
    profiles: [1, 2, 3]
    axes: [x, y, z]
    trials: 3
    seed: 10
    seconds: 12
  - name: ncc
    kind: ncc
    scenes: [phantom]
    profiles: [2]
    axes: [z]
    compensation: [true, false]
    options: {noise: "0.5"}
)";

}  // namespace

TEST(EvaluateManifest, MatrixExpandsToStableIdsSeedsAndGroups) {
  const Manifest m = parse_manifest(kMatrix, "/data", "paper-like.yaml");
  ASSERT_EQ(m.experiments.size(), 2u * 3 * 3 * 3 + 2);
  const Experiment& first = m.experiments.front();
  EXPECT_EQ(first.id, "t1-phantom-p1-x-t1");
  EXPECT_EQ(first.kind, ExperimentKind::FitMotion);
  ASSERT_TRUE(first.simulate);
  EXPECT_EQ(first.simulate->seed, 10);
  EXPECT_EQ(first.simulate->seconds, 12.0);
  EXPECT_EQ(first.groups.at("scene"), "phantom");
  EXPECT_EQ(first.groups.at("profile"), "1");
  EXPECT_EQ(first.groups.at("axis"), "x");
  EXPECT_EQ(first.groups.at("trial"), "1");
  EXPECT_EQ(m.experiments[2].id, "t1-phantom-p1-x-t3");
  EXPECT_EQ(m.experiments[2].simulate->seed, 12);  // seed + trial - 1
  EXPECT_EQ(m.experiments[53].id, "t1-exvivo-p3-z-t3");
  EXPECT_EQ(m.experiments[54].id, "ncc-phantom-p2-z-t1-mc");
  EXPECT_EQ(m.experiments[55].id, "ncc-phantom-p2-z-t1-nomc");
  EXPECT_TRUE(m.experiments[54].compensation);
  EXPECT_FALSE(m.experiments[55].compensation);
  EXPECT_EQ(m.experiments[55].groups.at("compensation"), "without");
  EXPECT_EQ(m.experiments[55].simulate->options.at("noise"), "0.5");

  // Stable: growing the matrix (one more scene) leaves the existing experiments' ids and hashes.
  std::string grown = kMatrix;
  grown.replace(grown.find("[phantom, exvivo]"), 17, "[phantom, exvivo, liver]");
  const Manifest g = parse_manifest(grown, "/data", "paper-like.yaml");
  ASSERT_EQ(g.experiments.size(), 3u * 27 + 2);
  std::map<std::string, std::string> hashes;
  for (const auto& e : g.experiments) hashes[e.id] = e.hash();
  for (const auto& e : m.experiments) {
    ASSERT_TRUE(hashes.count(e.id)) << e.id;
    EXPECT_EQ(hashes[e.id], e.hash()) << e.id;
  }
  // A changed option changes the hash of exactly the experiments it applies to.
  std::string changed = kMatrix;
  changed.replace(changed.find("\"0.5\""), 5, "\"0.7\"");
  const Manifest c = parse_manifest(changed, "/data", "paper-like.yaml");
  for (std::size_t i = 0; i < c.experiments.size(); ++i)
    EXPECT_EQ(c.experiments[i].hash() != m.experiments[i].hash(), c.experiments[i].kind == ExperimentKind::Ncc) << c.experiments[i].id;
}

TEST(EvaluateManifest, ValidationNamesTheField) {
  EXPECT_THAT(invalid_message("name: x\nmatrix:\n  - {name: a, kind: fit-motion, scenes: [phantom], profiles: [1, 4], axes: [x]}\n"),
              HasSubstr("matrix[0].profiles[1]: profile must be 1, 2 or 3 (got 4)"));
  EXPECT_THAT(invalid_message("matrix:\n  - {name: a, kind: fit-motion, scenes: [phantom], profiles: [1], axes: [w]}\n"),
              HasSubstr("matrix[0].axes[0]: axis must be x, y or z"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion, trace: t.csv, simulte: {}}\n"),
              HasSubstr("experiments[0].simulte: unknown key"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, trace: t.csv}\n"), HasSubstr("experiments[0].kind: missing"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fitmotion, trace: t.csv}\n"),
              HasSubstr("experiments[0].kind: unknown kind 'fitmotion'"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion}\n"), HasSubstr("experiments[0]: needs exactly one input"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: ncc, trace: t.csv}\n"),
              HasSubstr("experiments[0].trace: is not an input of a ncc experiment"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: tumour, sequence: s.mha}\n"), HasSubstr("experiments[0].truth.ct_mesh"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion, simulate: {scene: phantom, profile: 2, axis: z, seconds: -1}}\n"),
              HasSubstr("experiments[0].simulate.seconds: must be in (0, 3600]"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a b, kind: fit-motion, trace: t.csv}\n"), HasSubstr("experiments[0].id"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion, trace: t.csv}\n  - {id: a, kind: fit-motion, trace: u.csv}\n"),
              HasSubstr("duplicate experiment id 'a'"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion, trace: t.csv, args: {ncc: [--roi, '1,2,3,4']}}\n"),
              HasSubstr("experiments[0].args.ncc: not a step of a fit-motion experiment"));
  EXPECT_THAT(invalid_message("matrix:\n  - {name: a, kind: fit-motion, scenes: [phantom], profiles: [1], axes: [x], compensation: [true]}\n"),
              HasSubstr("matrix[0].compensation: only ncc and session"));
  EXPECT_THAT(invalid_message("matrix:\n  - {name: a, kind: fit-motion, scenes: [phantom], profiles: [1], axes: [x], trials: two}\n"),
              HasSubstr("matrix[0].trials: must be an integer (got 'two')"));
  EXPECT_THAT(invalid_message("experiments: [\n"), HasSubstr("FileError: test.yaml: not valid YAML"));
  EXPECT_THAT(invalid_message("name: empty\n"), HasSubstr("experiments: the manifest defines no experiment"));
  EXPECT_THAT(invalid_message("experiments:\n  - {id: a, kind: fit-motion, trace: '${MCSCAN_SURELY_UNSET_VAR}/t.csv'}\n"),
              HasSubstr("experiments[0].trace: environment variable MCSCAN_SURELY_UNSET_VAR is not set"));
  EXPECT_THROW(parse_shard("2/2"), InvalidArgument);
  EXPECT_THROW(parse_shard("1"), InvalidArgument);
  EXPECT_EQ(parse_shard("1/3"), std::make_pair(1, 3));
}

TEST(EvaluateManifest, StepsAreTheDocumentedCommandChains) {
  const Manifest m = parse_manifest(R"(
experiments:
  - id: sim
    kind: fit-motion
    simulate: {scene: exvivo, profile: 3, axis: y, seed: 4, seconds: 8, options: {noise: "2", jitter: "true", deform: "false"}}
    args: {fit-motion: [--n, auto, --json, "{work}/other.json"]}
  - id: tum
    kind: tumour
    sequence: sweep.igs.mha
    truth: {ct_mesh: ct.stl, cam_from_ct: ct.txt}
  - id: s
    kind: session
    simulate: {scene: phantom, profile: 1, axis: x}
    compensation: false
)", "/data", "t.yaml");
  auto steps = plan_steps(m.experiments[0], "/w");
  ASSERT_EQ(steps.size(), 3u);
  EXPECT_EQ(steps[0].args, (std::vector<std::string>{"simulate", "recording", "--scene", "exvivo", "--profile", "3", "--axis", "y",
                                                     "--seconds", "8", "--seed", "4", "--jitter", "--noise", "2", "--out", "/w/recording"}));
  // --json given in args replaces the default one.
  EXPECT_EQ(steps[1].args, (std::vector<std::string>{"fit-motion", "/w/recording", "--csv", "/w/trace.csv", "--n", "auto", "--json",
                                                     "/w/other.json"}));
  // And the same fit on the simulator's true trajectory (the reference with jitter).
  EXPECT_EQ(steps[2].name, "fit-truth");
  EXPECT_EQ(steps[2].args, (std::vector<std::string>{"fit-motion", "--trace", "/w/recording/ground_truth.csv", "--quiet", "--json",
                                                     "/w/fit_truth.json"}));
  steps = plan_steps(m.experiments[1], "/w");
  ASSERT_EQ(steps.size(), 3u);
  EXPECT_EQ(steps[0].args[1], "/data/sweep.igs.mha");
  EXPECT_EQ(steps[2].args, (std::vector<std::string>{"compare", "/w/tumour.stl", "--ct", "/data/ct.stl", "--ct-to-cam", "/data/ct.txt",
                                                     "--json", "/w/compare.json"}));
  steps = plan_steps(m.experiments[2], "/w");
  ASSERT_EQ(steps.size(), 1u);
  EXPECT_EQ(steps[0].args.front(), "live");
  EXPECT_NE(std::find(steps[0].args.begin(), steps[0].args.end(), "--no-compensation"), steps[0].args.end());
  EXPECT_EQ(m.experiments[2].groups.at("compensation"), "without");
}

// evaluate --keep-videos: a session writes its learning video only when asked (live --keep),
// so the flag reaches the session's live step, merged with a --keep list the manifest gives.
TEST(EvaluateManifest, KeepVideosReachesTheSessionsLiveStep) {
  const Manifest m = parse_manifest(R"(
experiments:
  - {id: plain, kind: session, simulate: {scene: phantom, profile: 1, axis: x}}
  - {id: own, kind: session, simulate: {scene: phantom, profile: 1, axis: x}, args: {live: [--keep, stabilise]}}
  - {id: eq, kind: session, simulate: {scene: phantom, profile: 1, axis: x}, args: {live: [--keep=all]}}
)", "/data", "t.yaml");
  auto keep_of = [](const std::vector<std::string>& a) {
    std::vector<std::string> k;
    for (std::size_t i = 0; i < a.size(); ++i)
      if (a[i] == "--keep" && i + 1 < a.size()) k.push_back(a[i + 1]);
      else if (a[i].rfind("--keep=", 0) == 0) k.push_back(a[i].substr(7));
    return k;
  };
  using V = std::vector<std::string>;
  EXPECT_EQ(keep_of(plan_steps(m.experiments[0], "/w").at(0).args), V{});  // the session default: keep none
  EXPECT_EQ(keep_of(plan_steps(m.experiments[0], "/w", true).at(0).args), V{"learn-video"});
  EXPECT_EQ(keep_of(plan_steps(m.experiments[1], "/w").at(0).args), V{"stabilise"});
  EXPECT_EQ(keep_of(plan_steps(m.experiments[1], "/w", true).at(0).args), V{"stabilise,learn-video"});
  EXPECT_EQ(keep_of(plan_steps(m.experiments[2], "/w", true).at(0).args), V{"all"});
}

// ---- the runner, on the real breathing traces (mcscan fit-motion --trace) ----

namespace {

std::string trace_manifest(const fs::path& dir, const std::string& lac_extra = "") {
  const std::string b = test::shared("data/breathing").string();
  return "name: runner\n"
         "experiments:\n"
         "  - {id: lac, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv, groups: {scene: volunteer}" + lac_extra + "}\n"
         "  - {id: uac, kind: fit-motion, trace: " + b + "/201205181211-UAC-1-N-320-6.csv, groups: {scene: volunteer}}\n"
         "  - {id: broken, kind: fit-motion, trace: " + (dir / "no-such-trace.csv").string() + ", groups: {scene: volunteer}}\n"
         "  - {id: uac-n2, kind: fit-motion, trace: " + b + "/201205181211-UAC-1-N-320-6.csv, groups: {scene: volunteer-n2}, args: {fit-motion: [--n, '2']}}\n";
}

EvaluateOptions options_for(const fs::path& out) {
  EvaluateOptions o;
  o.out_dir = out.string();
  o.jobs = 2;
  o.mcscan_exe = test::mcscan_bin();
  return o;
}

const ExperimentOutcome& outcome(const EvaluateSummary& s, const std::string& id) {
  for (const auto& o : s.outcomes)
    if (o.id == id) return o;
  throw std::runtime_error("no outcome " + id);
}

json result_of(const fs::path& out, const std::string& id) { return json::parse(read_text(out / "experiments" / id / "result.json")); }

}  // namespace

class EvaluateRunner : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(test::mcscan_bin())) GTEST_SKIP() << "mcscan binary not built: " << test::mcscan_bin();
    write_text(tmp_ / "m.yaml", trace_manifest(tmp_.path()));
  }
  test::TempDir tmp_;
};

TEST_F(EvaluateRunner, FailingExperimentDoesNotStopOthersAndResumeSkipsDone) {
  const Manifest m = load_manifest((tmp_ / "m.yaml").string());
  std::vector<EvaluateProgress> progress;
  const EvaluateSummary s = evaluate(m, options_for(tmp_ / "out"), [&](const EvaluateProgress& p) { progress.push_back(p); });
  EXPECT_EQ(s.total, 4u);
  EXPECT_EQ(s.ran, 4u);
  EXPECT_EQ(s.failed, 1u);
  EXPECT_EQ(s.ok, 3u);
  EXPECT_TRUE(s.aggregated);
  EXPECT_EQ(outcome(s, "broken").status, Status::Failed);
  EXPECT_THAT(outcome(s, "broken").message, HasSubstr("step fit-motion exited 2"));  // a missing input: bad input
  EXPECT_THAT(outcome(s, "broken").message, HasSubstr("no-such-trace.csv"));
  ASSERT_FALSE(progress.empty());
  EXPECT_EQ(progress.front().left, 4u);
  EXPECT_EQ(progress.back().done, 3u);
  EXPECT_EQ(progress.back().failed, 1u);
  EXPECT_EQ(progress.back().left + progress.back().running, 0u);

  // Real fits: the volunteers breathe with periods of a few seconds (trace at ~10 Hz).
  const json lac = result_of(tmp_ / "out", "lac");
  EXPECT_EQ(lac["status"], "ok");
  const double tau_s = lac["metrics"]["tau_s"].get<double>();
  EXPECT_GT(tau_s, 1.5);
  EXPECT_LT(tau_s, 10.0);
  EXPECT_GT(lac["metrics"]["b_mm"].get<double>(), 0.5);
  EXPECT_TRUE(lac["series"].is_object());
  EXPECT_FALSE(lac["series"].empty());

  // Outputs: tables and report, the failure listed.
  for (const char* f : {"table1.csv", "table1.md", "ncc.csv", "table2.md", "results.md", "report.html", "summary.json"})
    EXPECT_TRUE(fs::exists(tmp_ / "out" / f)) << f;
  EXPECT_THAT(read_text(tmp_ / "out" / "failures.md"), HasSubstr("broken"));
  EXPECT_THAT(read_text(tmp_ / "out" / "table1.md"), HasSubstr("volunteer estimated"));

  // --resume: nothing reruns (the failed one neither), results untouched.
  const std::string before = read_text(tmp_ / "out" / "experiments" / "uac" / "result.json");
  EvaluateOptions o = options_for(tmp_ / "out");
  o.resume = true;
  const EvaluateSummary r = evaluate(m, o);
  EXPECT_EQ(r.ran, 0u);
  EXPECT_EQ(r.reused, 4u);
  EXPECT_EQ(r.failed, 1u);
  EXPECT_EQ(read_text(tmp_ / "out" / "experiments" / "uac" / "result.json"), before);
  // --retry-failed reruns only the failed one.
  o.retry_failed = true;
  const EvaluateSummary rf = evaluate(m, o);
  EXPECT_EQ(rf.ran, 1u);
  EXPECT_FALSE(outcome(rf, "broken").reused);

  // A changed experiment reruns, the others are kept.
  write_text(tmp_ / "m.yaml", trace_manifest(tmp_.path(), ", args: {fit-motion: [--n, '4']}"));
  const Manifest changed = load_manifest((tmp_ / "m.yaml").string());
  o.retry_failed = false;
  const EvaluateSummary c = evaluate(changed, o);
  EXPECT_EQ(c.ran, 1u);
  EXPECT_FALSE(outcome(c, "lac").reused);
  EXPECT_TRUE(outcome(c, "uac").reused);
  EXPECT_EQ(result_of(tmp_ / "out", "lac")["metrics"]["n"].get<double>(), 4.0);

  // --no-run reports an experiment with a stale result as missing.
  write_text(tmp_ / "m.yaml", trace_manifest(tmp_.path(), ", args: {fit-motion: [--n, '1']}"));
  EvaluateOptions nr = options_for(tmp_ / "out");
  nr.run = false;
  const EvaluateSummary n = evaluate(load_manifest((tmp_ / "m.yaml").string()), nr);
  EXPECT_EQ(outcome(n, "lac").status, Status::Missing);
  EXPECT_EQ(n.ran, 0u);
}

// The command's screen ends with the tables (README: "its tables on the screen"), after the list
// of files.
TEST_F(EvaluateRunner, CliEndsWithItsTables) {
  const std::string b = test::shared("data/breathing").string();
  write_text(tmp_ / "one.yaml", "experiments:\n"
             "  - {id: lac, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv, groups: {scene: volunteer}}\n");
  const fs::path out = tmp_ / "out.txt", err = tmp_ / "err.txt";
  ASSERT_EQ(test::shell("'" + test::mcscan_bin() + "' evaluate '" + (tmp_ / "one.yaml").string() + "' --out '" + (tmp_ / "e").string() +
                        "' >'" + out.string() + "' 2>'" + err.string() + "'"),
            0)
      << test::slurp(err);
  const std::string text = test::slurp(out);
  const auto wrote = text.find("wrote:"), table = text.find("\n| ");
  ASSERT_NE(wrote, std::string::npos) << text;
  ASSERT_NE(table, std::string::npos) << "no table printed:\n" << text;
  EXPECT_LT(wrote, table) << "the tables come after the file list:\n" << text;
  // Nothing after the tables (results.md: the tables and their captions).
  const std::string results = test::slurp(tmp_ / "e" / "results.md");
  ASSERT_FALSE(results.empty());
  EXPECT_EQ(text.rfind(results), text.size() - results.size() - 1) << "the screen does not end with results.md:\n" << text;
}

// A session given as a folder (README pipeline: `{id: session, kind: session, session: session}`):
// its scene, profile and axis come from its metrics.json, so that the sessions table and the
// report do not show "-" for them (issue 14: "the report drops ... the profile for sessions").
TEST_F(EvaluateRunner, ASessionFolderBringsItsSceneAndProfile) {
  fs::create_directories(tmp_ / "s");
  write_text(tmp_ / "s" / "metrics.json",
             R"({"completed": true, "scene": "phantom2", "profile": 2, "axis": "y", "ncc_mean": 0.96, "location_error_mm": 0.4})");
  write_text(tmp_ / "m.yaml", "experiments:\n  - {id: a, kind: session, session: " + (tmp_ / "s").string() + "}\n"
             "  - {id: b, kind: session, session: " + (tmp_ / "s").string() + ", groups: {profile: '3'}}\n");
  const Manifest m = load_manifest((tmp_ / "m.yaml").string());
  const auto a = run_experiment(m.experiments.at(0), (tmp_ / "out").string(), test::mcscan_bin());
  EXPECT_EQ(a["status"], "ok") << a["message"];
  EXPECT_EQ(a["groups"]["scene"], "phantom2");
  EXPECT_EQ(a["groups"]["profile"], "2");
  EXPECT_EQ(a["groups"]["axis"], "y");
  EXPECT_EQ(a["groups"]["compensation"], "with");
  const auto b = run_experiment(m.experiments.at(1), (tmp_ / "out").string(), test::mcscan_bin());
  EXPECT_EQ(b["groups"]["profile"], "3");  // the manifest's groups win
}

TEST_F(EvaluateRunner, ShardsThenAggregateEqualOneRun) {
  // The short trace only (the suite's time), a failure, and a second group.
  const std::string b = test::shared("data/breathing").string();
  write_text(tmp_ / "m.yaml", "experiments:\n"
             "  - {id: lac, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv, groups: {scene: volunteer}}\n"
             "  - {id: lac-n2, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv, groups: {scene: n2}, args: {fit-motion: [--n, '2']}}\n"
             "  - {id: broken, kind: fit-motion, trace: " + (tmp_ / "no-such-trace.csv").string() + ", groups: {scene: volunteer}}\n"
             "  - {id: lac-n4, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv, groups: {scene: n4}, args: {fit-motion: [--n, '4']}}\n");
  const Manifest m = load_manifest((tmp_ / "m.yaml").string());
  const EvaluateSummary one = evaluate(m, options_for(tmp_ / "one"));
  ASSERT_TRUE(one.aggregated);

  std::size_t ran = 0;
  for (int i = 0; i < 2; ++i) {
    EvaluateOptions o = options_for(tmp_ / "sharded");
    o.jobs = 1;
    o.shard_index = i;
    o.shard_count = 2;
    const EvaluateSummary s = evaluate(m, o);
    EXPECT_FALSE(s.aggregated);
    EXPECT_EQ(s.selected, 2u);
    ran += s.ran;
    EXPECT_FALSE(fs::exists(tmp_ / "sharded" / "table1.md"));
  }
  EXPECT_EQ(ran, 4u);
  // Every n-th: shard 0 has experiments 0 and 2.
  EXPECT_TRUE(fs::exists(tmp_ / "sharded" / "experiments" / "lac" / "result.json"));
  EXPECT_TRUE(fs::exists(tmp_ / "sharded" / "experiments" / "broken" / "result.json"));

  // The aggregating call (no --shard) reuses the shard results and runs nothing.
  const EvaluateSummary agg = evaluate(m, options_for(tmp_ / "sharded"));
  EXPECT_TRUE(agg.shards_detected);
  EXPECT_TRUE(agg.aggregated);
  EXPECT_EQ(agg.ran, 0u);
  EXPECT_EQ(agg.reused, 4u);
  for (const char* f : {"table1.csv", "table1.md", "table2.csv", "ncc.csv", "ncc.md", "failures.csv"})
    EXPECT_EQ(read_text(tmp_ / "sharded" / f), read_text(tmp_ / "one" / f)) << f;
}

TEST_F(EvaluateRunner, HungChildIsKilledAtItsTimeoutAndOthersFinish) {
  const std::string b = test::shared("data/breathing").string();
  write_text(tmp_ / "t.yaml", "experiments:\n"
                              "  - {id: slow, kind: ncc, simulate: {scene: phantom, profile: 1, axis: z, seconds: 60}, timeout_s: 0.3}\n"
                              "  - {id: lac, kind: fit-motion, trace: " + b + "/201205101522-LAC-1-N-138-6.csv}\n");
  const EvaluateSummary s = evaluate(load_manifest((tmp_ / "t.yaml").string()), options_for(tmp_ / "out"));
  EXPECT_EQ(outcome(s, "slow").status, Status::Failed);
  EXPECT_THAT(outcome(s, "slow").message, HasSubstr("step simulate timed out after 0.3 s"));
  EXPECT_LT(outcome(s, "slow").seconds, 10.0);
  EXPECT_EQ(outcome(s, "lac").status, Status::Ok);
  const json r = result_of(tmp_ / "out", "slow");
  EXPECT_EQ(r["steps"][0]["signal"], 9);
  EXPECT_EQ(r["steps"].size(), 1u) << "no step runs after a failed one";
}

// ---- tables and the report ----

namespace {

// A UV sphere (closed, outward) of radius r around c.
reconstruction::Mesh sphere(const Eigen::Vector3d& c, double r, int n = 24) {
  reconstruction::Mesh m;
  m.vertices.push_back(c + Eigen::Vector3d(0, 0, r));
  for (int i = 1; i < n; ++i) {
    const double th = M_PI * i / n;
    for (int j = 0; j < 2 * n; ++j) {
      const double ph = M_PI * j / n;
      m.vertices.push_back(c + r * Eigen::Vector3d(std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), std::cos(th)));
    }
  }
  m.vertices.push_back(c + Eigen::Vector3d(0, 0, -r));
  const int ring = 2 * n, last = static_cast<int>(m.vertices.size()) - 1;
  auto at = [&](int i, int j) { return 1 + (i - 1) * ring + (j % ring); };
  for (int j = 0; j < ring; ++j) m.triangles.push_back({0, at(1, j), at(1, j + 1)});
  for (int i = 1; i < n - 1; ++i)
    for (int j = 0; j < ring; ++j) {
      m.triangles.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.triangles.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
  for (int j = 0; j < ring; ++j) m.triangles.push_back({last, at(n - 1, j + 1), at(n - 1, j)});
  return m;
}

json fit_result(const std::string& id, const std::string& scene, int profile, double tau, double b) {
  json series{{"t_s", json::array()}, {"projection_mm", json::array()}, {"model_mm", json::array()}};
  for (int i = 0; i < 300; ++i) {
    const double t = i / 25.0, z = -b * std::pow(std::cos(M_PI * i / tau), 6);
    series["t_s"].push_back(t);
    series["projection_mm"].push_back(z + 0.05 * std::sin(7.0 * i));
    series["model_mm"].push_back(z);
  }
  return {{"id", id}, {"kind", "fit-motion"}, {"status", "ok"},
          {"groups", {{"scene", scene}, {"profile", std::to_string(profile)}, {"axis", "z"}}},
          {"metrics", {{"tau_frames", tau}, {"b_mm", b}, {"converged", true}}},
          {"truth", {{"tau_frames", profile == 1 ? 75.0 : 125.0}, {"b_mm", profile == 3 ? 5.0 : 3.0}}},
          {"series", series}};
}

json ncc_result(const std::string& id, bool with, double mean) {
  json series{{"frame", json::array()}, {"ncc", json::array()}};
  for (int i = 0; i < 300; ++i) {
    series["frame"].push_back(i);
    series["ncc"].push_back(mean + (with ? 0.01 : 0.2) * std::cos(M_PI * i / 62.5));
  }
  return {{"id", id}, {"kind", "ncc"}, {"status", "ok"},
          {"groups", {{"scene", "phantom"}, {"profile", "2"}, {"axis", "z"}, {"trial", "1"}, {"compensation", with ? "with" : "without"}}},
          {"metrics", {{"mean", mean}, {"min", mean - 0.2}, {"p05", mean - 0.1}}}, {"series", series}};
}

}  // namespace

TEST(EvaluateTables, Table1MeanStdAgainstTruthAndNccGain) {
  const Manifest m = parse_manifest("experiments:\n  - {id: x, kind: fit-motion, trace: t.csv}\n", "/tmp", "t.yaml");
  std::vector<json> results{fit_result("a", "phantom", 2, 125.0, 3.0), fit_result("b", "phantom", 2, 125.4, 3.1),
                            fit_result("c", "phantom", 2, 124.9, 2.9), fit_result("d", "exvivo", 1, 75.2, 3.05),
                            ncc_result("w", true, 0.97), ncc_result("wo", false, 0.61)};
  results.push_back({{"id", "f"}, {"kind", "fit-motion"}, {"status", "failed"}, {"message", "step fit-motion exited 1: boom"},
                     {"groups", {{"scene", "phantom"}, {"profile", "2"}}}});
  const Aggregates a = aggregate(m, results);
  const std::string t1 = a.table1.markdown();
  // tau: mean 125.1, sample std 0.2646; b: mean 3.0, std 0.1.
  // Profiles as columns in numeric order; phantom had only profile 2.
  EXPECT_THAT(t1, HasSubstr("| Profile 1 τ (frames) | Profile 1 b (mm) | Profile 2 τ (frames) |"));
  EXPECT_THAT(t1, HasSubstr("| phantom estimated | – | – | 125.10 ± 0.26 | 3.00 ± 0.10 | 3 / 4 |"));
  EXPECT_THAT(t1, HasSubstr("| phantom ground truth | – | – | 125.00 | 3.00 |"));
  EXPECT_THAT(t1, HasSubstr("| exvivo estimated | 75.20 (n = 1) | 3.05 (n = 1) | – | – | 1 / 1 |"));
  EXPECT_THAT(t1, HasSubstr("1 failed"));
  EXPECT_THAT(a.ncc.markdown(), HasSubstr("| phantom with MC | 0.970 (n = 1) |"));
  EXPECT_THAT(a.ncc.markdown(), HasSubstr("| phantom gain | 0.360 |"));
  EXPECT_EQ(a.failures.rows.size(), 1u);
  EXPECT_EQ(a.ok, 6u);
  EXPECT_EQ(a.failed, 1u);
  const Stat s = stat_of({1.0, 2.0, 3.0});
  EXPECT_DOUBLE_EQ(s.mean, 2.0);
  EXPECT_DOUBLE_EQ(s.std, 1.0);
}

namespace {

bool chromium_present() { return fs::exists("/usr/bin/chromium"); }

}  // namespace

TEST(EvaluateReport, OpensInHeadlessChromiumWithoutErrorsAnd3DViewIsNotBlank) {
  const bool ci = std::getenv("CI") && *std::getenv("CI");
  if (!chromium_present() && !ci) GTEST_SKIP() << "chromium is not installed (scripts/report-deps installs it; required in CI)";
  ASSERT_TRUE(chromium_present()) << "CI needs /usr/bin/chromium (scripts/deps.sh)";
  const fs::path modules = test::source_dir() / "report" / "node_modules";
  ASSERT_TRUE(fs::exists(modules / "ws")) << "run scripts/report-deps (npm ci in report/)";
  test::TempDir tmp;
  // A reconstructed tumour 1.2 mm off and slightly larger than its CT mesh (given in a CT frame
  // 40 mm away, brought to the camera frame by cam_from_ct).
  reconstruction::write_mesh((tmp / "tumour.stl").string(), sphere({1.2, 0.0, 60.0}, 5.3));
  reconstruction::write_mesh((tmp / "ct.stl").string(), sphere({0.0, 0.0, 20.0}, 5.0));
  write_text(tmp / "cam_from_ct.txt", "1 0 0 0\n0 1 0 0\n0 0 1 40\n0 0 0 1\n");
  const Manifest m = parse_manifest("experiments:\n  - {id: x, kind: fit-motion, trace: t.csv}\n", "/tmp", "t.yaml");
  std::vector<json> results{fit_result("fit-a", "phantom", 2, 125.2, 3.02), fit_result("fit-b", "exvivo", 1, 75.1, 2.95),
                            ncc_result("ncc-w", true, 0.96), ncc_result("ncc-wo", false, 0.58)};
  results.push_back({{"id", "tum"}, {"kind", "tumour"}, {"status", "ok"}, {"groups", {{"phantom", "phantom1"}, {"profile", "2"}}},
                     {"metrics", {{"location_error_mm", 1.2}, {"diameter_error_mm", 0.6}, {"dice", 0.8}}},
                     {"files", {{"mesh", (tmp / "tumour.stl").string()}, {"ct_mesh", (tmp / "ct.stl").string()},
                                {"cam_from_ct", (tmp / "cam_from_ct.txt").string()}}}});
  const Aggregates a = aggregate(m, results);
  const std::string html = write_report(m, a, results, tmp.path().string(), (test::source_dir() / "report").string());
  const std::string text = read_text(html);
  // (Whether it reaches for the network is checked in Chromium: report_check.mjs fails on any
  // request that is not file:, data: or blob:.)
  EXPECT_EQ(text.find("<script src"), std::string::npos) << "every script must be inlined";
  EXPECT_EQ(text.find("__MCSCAN_"), std::string::npos) << "a placeholder was left";

  const fs::path shot = tmp / "view3d.png", log = tmp / "check.json";
  const std::string cmd = "node '" + (test::source_dir() / "tests/pipeline/report_check.mjs").string() + "' --html '" + html +
                          "' --screenshot '" + shot.string() + "' --modules '" + modules.string() + "' > '" + log.string() + "' 2> '" + log.string() + ".err'";
  const int rc = std::system(cmd.c_str());
  const std::string out = read_text(log);
  ASSERT_EQ(rc, 0) << out << read_text(log.string() + ".err");
  const json check = json::parse(out);
  EXPECT_TRUE(check["ok"].get<bool>()) << out;
  EXPECT_TRUE(check["webgl"].get<bool>()) << out;
  EXPECT_TRUE(check["errors"].empty()) << out;

  if (const char* keep = std::getenv("MCSCAN_TEST_KEEP"); keep && *keep) {  // to look at them
    fs::create_directories(keep);
    fs::copy_file(shot, fs::path(keep) / "view3d.png", fs::copy_options::overwrite_existing);
    fs::copy_file(html, fs::path(keep) / "report.html", fs::copy_options::overwrite_existing);
  }
  // Not blank: both meshes' colours are on screen (orange tumour, blue CT).
  const cv::Mat img = cv::imread(shot.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty()) << shot;
  EXPECT_GE(img.cols, 800);
  cv::Mat hsv;
  cv::cvtColor(img, hsv, cv::COLOR_BGR2HSV);
  cv::Mat orange, blue, nonwhite;
  cv::inRange(hsv, cv::Scalar(5, 80, 60), cv::Scalar(25, 255, 255), orange);
  cv::inRange(hsv, cv::Scalar(95, 25, 60), cv::Scalar(125, 255, 255), blue);
  cv::inRange(img, cv::Scalar(0, 0, 0), cv::Scalar(245, 245, 245), nonwhite);
  const double n = static_cast<double>(img.total());
  EXPECT_GT(cv::countNonZero(orange) / n, 0.02) << "tumour mesh not visible";
  EXPECT_GT(cv::countNonZero(blue) / n, 0.005) << "CT mesh not visible";
  EXPECT_GT(cv::countNonZero(nonwhite) / n, 0.05);
}

TEST(EvaluateReport, MissingLibrariesFailClearly) {
  test::TempDir tmp;
  ::setenv("MCSCAN_REPORT_DIR", tmp.path().c_str(), 1);
  try {
    find_report_dir();
    ADD_FAILURE() << "expected FileError";
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), HasSubstr("scripts/report-deps"));
  }
  ::unsetenv("MCSCAN_REPORT_DIR");
}

// fuzz_manifest's finding: a key yaml-cpp cannot read as a string (a sequence used as a key) let
// YAML::TypedBadConversion out of parse_manifest; now a FileError naming the manifest.
TEST(FuzzFindings, ManifestBadYamlConversionIsAFileError) {
  std::ifstream in(mcscan::test::source_dir() / "tests/data/fuzz/manifest-bad-conversion.bin", std::ios::binary);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_FALSE(text.empty());
  ::setenv("MCSCAN_MAX_EXPERIMENTS", "2000", 1);  // as the fuzzer ran it
  try {
    (void)mcscan::pipeline::parse_manifest(text, "/tmp", "fuzzed.yaml");
    ADD_FAILURE() << "expected an error";
  } catch (const mcscan::FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("fuzzed.yaml"));
  } catch (const mcscan::Error&) {
  }
  ::unsetenv("MCSCAN_MAX_EXPERIMENTS");
}
