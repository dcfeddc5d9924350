#pragma once
// Batch evaluation (`mcscan evaluate`): a YAML manifest of experiments, each run as child `mcscan`
// processes, one result.json per experiment, then the paper's tables (Table 1: motion model,
// Table 2: tumour location/diameter, the NCC figure's summary) and an HTML report.
// Manifest format and run semantics: docs/evaluation.md.
#include <cstddef>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

namespace mcscan::pipeline {

/// What an experiment runs. Each kind is a fixed chain of mcscan subcommands (docs/evaluation.md).
enum class ExperimentKind {
  FitMotion,  // [simulate recording] -> fit-motion            (Table 1)
  Ncc,        // [simulate ultrasound --mode ...] -> ncc      (NCC figure)
  Tumour,     // [simulate ultrasound] -> segment -> mesh -> compare   (Table 2)
  Session,    // live --out SESSION (or a given session folder) -> metrics.json
};
const char* to_string(ExperimentKind kind);
/// "fit-motion", "ncc", "tumour", "session"; throws InvalidArgument(field) otherwise.
ExperimentKind parse_kind(const std::string& text, const std::string& field);

/// A simulated input: `mcscan simulate recording|ultrasound` (or `live`) writes it.
struct SimulatedSource {
  std::string scene;   // phantom | exvivo (whatever `simulate --scene` accepts)
  int profile = 2;     // the paper's motion profiles 1..3
  std::string axis;    // x | y | z (motorised device axis)
  int seed = 1;
  double seconds = 12.0;
  /// Extra flags for the simulate / live command: key -> value gives `--key value`; the value
  /// "true" gives a bare `--key`, "false" omits it.
  std::map<std::string, std::string> options;
};

/// Ground truth. Empty fields are taken from the simulator's output (ground_truth.yaml).
struct GroundTruth {
  std::optional<double> tau_frames, b_mm;  // Eq. (1) model of the motorised device
  std::string ct_mesh;                     // CT surface mesh of the tumour (tumour experiments)
  std::string cam_from_ct;                 // file with the CT registration (`compare --ct-to-cam`)
};

struct Experiment {
  std::string id;  // [A-Za-z0-9._-]+, unique; the folder name under OUT/experiments/
  ExperimentKind kind = ExperimentKind::FitMotion;
  /// A given input (absolute after loading): recording folder, trace file (`fit-motion
  /// --trace`), ultrasound sequence, or session folder. Exactly one of input / simulate.
  std::string input;
  bool input_is_trace = false;  // fit-motion on a displacement trace file
  std::optional<SimulatedSource> simulate;
  bool compensation = true;  // ncc: --mode compensated|static; session: --no-compensation
  GroundTruth truth;
  /// Grouping keys for the tables: scene, phantom, profile, axis, compensation, trial, plus any
  /// given in the manifest.
  std::map<std::string, std::string> groups;
  /// Extra arguments per step ("simulate", "fit-motion", "ncc", "segment", "mesh", "compare",
  /// "live"). A flag given here replaces the step's default of the same name.
  std::map<std::string, std::vector<std::string>> args;
  double timeout_s = 1800.0;  // per step; the child is killed after it

  /// Canonical JSON of the definition (what the hash covers).
  nlohmann::json definition() const;
  /// 16 hex digits (FNV-1a 64) of definition() plus size and mtime of a given input, so a
  /// changed definition or a changed input file reruns.
  std::string hash() const;
};

struct Manifest {
  std::string path;         // absolute path of the YAML file
  std::string name;         // manifest `name`
  std::string description;
  std::vector<Experiment> experiments;  // explicit ones first, then matrix expansions, in order
  std::vector<std::string> pending;     // free text: kinds documented but not run yet
};

/// Reads, expands the matrix form and validates. Errors throw InvalidArgument naming the field
/// as a path, e.g. "matrix[1].profiles[2]: profile must be 1, 2 or 3 (got 4)"; unreadable YAML
/// throws FileError(path).
Manifest load_manifest(const std::string& path);
/// The same from YAML text; relative paths resolve against `base_dir`.
Manifest parse_manifest(const std::string& yaml_text, const std::string& base_dir,
                        const std::string& path_for_messages = "manifest");

/// One child process of an experiment: argv without the executable.
struct Step {
  std::string name;  // "simulate", "fit-motion", ...
  std::vector<std::string> args;
};
/// The chain of mcscan subcommands for `e`, writing into `work_dir`. keep_videos (evaluate
/// --keep-videos): a session keeps its learning video too (`live --keep learn-video`, added to a
/// --keep the manifest's args give).
std::vector<Step> plan_steps(const Experiment& e, const std::string& work_dir, bool keep_videos = false);

struct EvaluateOptions {
  std::string out_dir;
  int jobs = 1;               // parallel experiments (child processes); 0: one a core (the CLI's
                              // default), at most one a selected experiment
  int threads_per_job = 0;    // threads each child may use (OPENCV_FOR_THREADS_NUM, MCSCAN_THREADS,
                              // OMP_NUM_THREADS in its environment); 0: the available cores / jobs,
                              // at least 1, so that jobs x threads does not oversubscribe the machine
                              // (one job: inherited)
  int shard_index = 0;        // --shard i/n: run experiments with index % n == i (0 <= i < n)
  int shard_count = 1;
  bool resume = false;        // reuse results whose hash matches (ok or failed)
  bool retry_failed = false;  // with resume: rerun failed ones
  bool force = false;         // rerun everything selected, even over shard results
  bool run = true;            // false (--no-run): only aggregate what is on disk
  std::vector<std::string> only;  // run only these ids (glob * ?), others untouched
  std::string mcscan_exe = "/proc/self/exe";  // the binary the children run
  /// Keep the simulated stereo videos (recording/*.avi, session/learn/*.avi, ~0.4 GB each) after
  /// an experiment succeeded; by default they go (regenerable from the definition and seed),
  /// everything else (fits, traces, sequences, meshes, logs) stays. Sessions write their learning
  /// video only when asked, so with this their `live` runs with `--keep learn-video`.
  bool keep_videos = false;
  void validate() const;
};

enum class Status { Ok, Failed, Missing };
const char* to_string(Status s);

struct ExperimentOutcome {
  std::string id;
  Status status = Status::Missing;
  bool reused = false;  // taken from an earlier run (resume / shard results)
  double seconds = 0.0;
  std::string message;  // why it failed (the failing step and its last error line)
};

/// Live counts for the progress bar.
struct EvaluateProgress {
  std::size_t done = 0, failed = 0, left = 0, running = 0;
};
using EvaluateProgressFn = std::function<void(const EvaluateProgress&)>;

struct EvaluateSummary {
  std::size_t total = 0;     // experiments in the manifest
  std::size_t selected = 0;  // in this shard / --only selection
  std::size_t ran = 0, reused = 0, ok = 0, failed = 0, missing = 0;
  bool aggregated = false;   // tables and report written (not for a --shard run)
  bool shards_detected = false;  // results of earlier --shard runs were reused
  std::vector<ExperimentOutcome> outcomes;  // selected experiments, manifest order
  std::vector<std::string> written;         // table / report files
};

/// Runs the selected experiments (children of options.mcscan_exe), writes
/// OUT/experiments/<id>/result.json for each, and, unless sharded, aggregates every result of
/// the manifest into tables and OUT/report.html. A failed experiment is recorded and the others
/// go on. Throws only on bad options, an unwritable OUT or a missing report library.
EvaluateSummary evaluate(const Manifest& manifest, const EvaluateOptions& options,
                         const EvaluateProgressFn& progress = {});

/// Runs one experiment now (no resume logic) and returns its result JSON (also written to
/// OUT/experiments/<id>/result.json).
/// threads > 0: the children's thread budget (see EvaluateOptions::threads_per_job); 0: inherit.
nlohmann::json run_experiment(const Experiment& e, const std::string& out_dir,
                              const std::string& mcscan_exe, bool keep_videos = true, int threads = 0);

/// "i/n" -> (i, n); throws InvalidArgument("--shard") unless 0 <= i < n.
std::pair<int, int> parse_shard(const std::string& text);

}  // namespace mcscan::pipeline
