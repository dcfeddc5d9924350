// Running evaluation experiments as child mcscan processes (fork/exec), with per-experiment
// result.json, resume by definition hash, shards, and aggregation (docs/evaluation.md).
#include <fcntl.h>
#include <fnmatch.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <ctime>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <regex>
#include <sstream>
#include <functional>
#include <thread>
#include <sched.h>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/core/version.h"
#include "mcscan/pipeline/evaluate.h"
#include "mcscan/pipeline/evaluate_report.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace mcscan::pipeline {
namespace {

double now_s() {
  using namespace std::chrono;
  return duration<double>(steady_clock::now().time_since_epoch()).count();
}

std::string utc_now() {
  const std::time_t t = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
  return buf;
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

std::string replace_all(std::string s, const std::string& from, const std::string& to) {
  for (std::size_t p = 0; (p = s.find(from, p)) != std::string::npos; p += to.size()) s.replace(p, from.size(), to);
  return s;
}

// Default flags of a step; a flag the manifest's args give again is dropped from the defaults.
struct Flag {
  std::string name, value;  // value empty: bare flag
  bool bare = false;
};

std::vector<std::string> assemble(std::vector<std::string> head, const std::vector<Flag>& defaults,
                                  const std::vector<std::string>& extra, const std::string& work) {
  std::vector<std::string> out = std::move(head);
  for (const auto& f : defaults) {
    if (std::find(extra.begin(), extra.end(), f.name) != extra.end()) continue;
    out.push_back(f.name);
    if (!f.bare) out.push_back(f.value);
  }
  for (const auto& a : extra) out.push_back(replace_all(a, "{work}", work));
  return out;
}

std::vector<Flag> sim_flags(const SimulatedSource& s, const std::string& work) {
  std::vector<Flag> f{{"--scene", s.scene}, {"--profile", std::to_string(s.profile)}, {"--axis", s.axis},
                      {"--seconds", num(s.seconds)}, {"--seed", std::to_string(s.seed)}};
  for (const auto& [k, v] : s.options) {
    const std::string name = k.rfind("--", 0) == 0 ? k : "--" + k;
    if (v == "false") continue;
    if (v == "true") f.push_back({name, "", true});
    else f.push_back({name, replace_all(v, "{work}", work)});
  }
  return f;
}

const std::vector<std::string>& args_of(const Experiment& e, const std::string& step) {
  static const std::vector<std::string> none;
  const auto it = e.args.find(step);
  return it == e.args.end() ? none : it->second;
}

std::string work_path(const std::string& p, const std::string& work) { return replace_all(p, "{work}", work); }

/// `live` keeps its learning video: `--keep learn-video`, or added to the manifest's own --keep
/// list (`--keep X` or `--keep=X`; `all` has it already).
void keep_learn_video(std::vector<Flag>& defaults, std::vector<std::string>& extra) {
  auto add = [](std::string list) {
    if (list == "none" || list.empty()) return std::string("learn-video");
    const std::string padded = "," + list + ",";
    if (padded.find(",all,") != std::string::npos || padded.find(",learn-video,") != std::string::npos ||
        padded.find(",learn_video,") != std::string::npos)
      return list;
    return list + ",learn-video";
  };
  for (std::size_t i = 0; i < extra.size(); ++i) {
    if (extra[i] == "--keep" && i + 1 < extra.size()) {
      extra[i + 1] = add(extra[i + 1]);
      return;
    }
    if (extra[i].rfind("--keep=", 0) == 0) {
      extra[i] = "--keep=" + add(extra[i].substr(7));
      return;
    }
  }
  defaults.push_back({"--keep", "learn-video"});
}

}  // namespace

std::vector<Step> plan_steps(const Experiment& e, const std::string& work_dir, bool keep_videos) {
  const fs::path w(work_dir);
  std::vector<Step> steps;
  auto simulate = [&](const char* what, std::vector<Flag> extra_defaults, const std::string& out) {
    std::vector<Flag> f = sim_flags(*e.simulate, work_dir);
    for (auto& x : extra_defaults) f.push_back(x);
    f.push_back({"--out", out});
    steps.push_back({"simulate", assemble({"simulate", what}, f, args_of(e, "simulate"), work_dir)});
  };
  switch (e.kind) {
    case ExperimentKind::FitMotion: {
      std::string rec = e.input;
      if (e.simulate) {
        rec = (w / "recording").string();
        simulate("recording", {}, rec);
      }
      std::vector<std::string> head{"fit-motion"};
      if (e.input_is_trace) head.push_back("--trace");
      head.push_back(rec);
      steps.push_back({"fit-motion", assemble(head, {{"--json", (w / "fit.json").string()}, {"--csv", (w / "trace.csv").string()}},
                                              args_of(e, "fit-motion"), work_dir)});
      // The same fit on the simulator's true trajectory: what a perfect tracker would give (with
      // jitter the realised period and amplitude differ from the nominal ones).
      if (e.simulate)
        steps.push_back({"fit-truth", {"fit-motion", "--trace", (fs::path(rec) / "ground_truth.csv").string(), "--quiet", "--json",
                                       (w / "fit_truth.json").string()}});
      break;
    }
    case ExperimentKind::Ncc: {
      std::string seq = e.input;
      if (e.simulate) {
        seq = (w / "sequence.igs.mha").string();
        simulate("ultrasound", {{"--mode", e.compensation ? "compensated" : "static"}}, seq);
      }
      steps.push_back({"ncc", assemble({"ncc", seq},
                                       {{"--reference", "exhale"}, {"--json", (w / "ncc.json").string()}, {"--csv", (w / "ncc.csv").string()}},
                                       args_of(e, "ncc"), work_dir)});
      break;
    }
    case ExperimentKind::Tumour: {
      std::string seq = e.input;
      if (e.simulate) {
        seq = (w / "sequence.igs.mha").string();
        simulate("ultrasound", {{"--mode", "compensated"}}, seq);
      }
      const std::string contours = (w / "contours.json").string(), mesh = (w / "tumour.stl").string();
      steps.push_back({"segment", assemble({"segment", seq}, {{"--out", contours}}, args_of(e, "segment"), work_dir)});
      steps.push_back({"mesh", assemble({"mesh", seq}, {{"--contours", contours}, {"--out", mesh}, {"--json", (w / "mesh.json").string()}},
                                        args_of(e, "mesh"), work_dir)});
      std::vector<Flag> cf{{"--ct", work_path(e.truth.ct_mesh, work_dir)}};
      if (!e.truth.cam_from_ct.empty()) cf.push_back({"--ct-to-cam", work_path(e.truth.cam_from_ct, work_dir)});
      cf.push_back({"--json", (w / "compare.json").string()});
      steps.push_back({"compare", assemble({"compare", mesh}, cf, args_of(e, "compare"), work_dir)});
      break;
    }
    case ExperimentKind::Session: {
      if (e.simulate) {
        std::vector<Flag> f = sim_flags(*e.simulate, work_dir);
        // `live` runs its session to the end of the scan; it takes no --seconds.
        f.erase(std::remove_if(f.begin(), f.end(), [](const Flag& x) { return x.name == "--seconds"; }), f.end());
        if (!e.compensation) f.push_back({"--no-compensation", "", true});
        f.push_back({"--out", (w / "session").string()});
        std::vector<std::string> extra = args_of(e, "live");
        for (const auto& a : args_of(e, "simulate")) extra.push_back(a);
        if (keep_videos) keep_learn_video(f, extra);
        steps.push_back({"live", assemble({"live"}, f, extra, work_dir)});
      }
      break;
    }
  }
  return steps;
}

namespace {

struct ChildResult {
  int exit_code = -1;
  int signal = 0;
  bool timed_out = false;
  bool exec_failed = false;
  double seconds = 0.0;
};

// The environment of a child: ours, with the thread budget set when threads > 0.
std::vector<std::string> child_environment(int threads) {
  static const char* const kThreadVars[] = {"OPENCV_FOR_THREADS_NUM", "MCSCAN_THREADS", "OMP_NUM_THREADS"};
  std::vector<std::string> env;
  for (char** e = environ; e && *e; ++e) {
    const std::string kv = *e;
    bool replaced = false;
    for (const char* v : kThreadVars)
      replaced = replaced || (threads > 0 && kv.rfind(std::string(v) + "=", 0) == 0);
    if (!replaced) env.push_back(kv);
  }
  if (threads > 0)
    for (const char* v : kThreadVars) env.push_back(std::string(v) + "=" + std::to_string(threads));
  return env;
}

// fork/exec of `exe args...`, stdout+stderr appended to `log`, stdin from /dev/null.
ChildResult run_child(const std::string& exe, const std::vector<std::string>& args, const std::string& log, double timeout_s,
                      int threads, const cpu_set_t* cpus) {
  std::vector<std::string> argv_s{"mcscan"};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);
  std::vector<std::string> env_s = child_environment(threads);  // built before fork (no allocation in the child)
  std::vector<char*> envp;
  for (auto& e : env_s) envp.push_back(e.data());
  envp.push_back(nullptr);
  const int log_fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (log_fd < 0) throw FileError(log, std::string("cannot write the experiment log: ") + std::strerror(errno));
  const int null_fd = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
  ChildResult r;
  const double t0 = now_s();
  const pid_t pid = ::fork();
  if (pid < 0) {
    ::close(log_fd);
    if (null_fd >= 0) ::close(null_fd);
    throw InvariantError(std::string("fork failed: ") + std::strerror(errno));
  }
  if (pid == 0) {  // child: only async-signal-safe calls until exec
    // Its cores: every thread of the child (ours, OpenCV's, FFmpeg's) stays on them, and its
    // thread budgets (sched_getaffinity, cv::getNumberOfCPUs) see them.
    if (cpus) ::sched_setaffinity(0, sizeof *cpus, cpus);
    if (null_fd >= 0) ::dup2(null_fd, STDIN_FILENO);
    ::dup2(log_fd, STDOUT_FILENO);
    ::dup2(log_fd, STDERR_FILENO);
    ::execve(exe.c_str(), argv.data(), envp.data());
    const char msg[] = "mcscan evaluate: exec failed\n";
    [[maybe_unused]] auto n = ::write(STDERR_FILENO, msg, sizeof msg - 1);
    ::_exit(127);
  }
  ::close(log_fd);
  if (null_fd >= 0) ::close(null_fd);
  int status = 0;
  for (;;) {
    const pid_t w = ::waitpid(pid, &status, WNOHANG);
    if (w == pid) break;
    if (w < 0 && errno != EINTR) break;
    if (now_s() - t0 > timeout_s && !r.timed_out) {
      r.timed_out = true;
      ::kill(pid, SIGKILL);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  r.seconds = now_s() - t0;
  if (WIFEXITED(status)) {
    r.exit_code = WEXITSTATUS(status);
    r.exec_failed = r.exit_code == 127;
  } else if (WIFSIGNALED(status)) {
    r.signal = WTERMSIG(status);
  }
  return r;
}

// The most telling line of a log for the failure message: the last "[error]" line, else the
// last "[warning]" line, else the last line mentioning an error, else the last line.
std::string last_error_line(const std::string& log) {
  std::ifstream f(log);
  std::string line, last, last_err, last_logged_err, last_warn;
  while (std::getline(f, line)) {
    if (line.empty() || line.rfind("$ ", 0) == 0) continue;
    last = line;
    if (line.find("[error]") != std::string::npos) last_logged_err = line;
    else if (line.find("[warning]") != std::string::npos || line.find("[warn]") != std::string::npos) last_warn = line;
    else if (line.find("error") != std::string::npos || line.find("Error") != std::string::npos) last_err = line;
  }
  std::string s = !last_logged_err.empty() ? last_logged_err : !last_warn.empty() ? last_warn : !last_err.empty() ? last_err : last;
  // Drop the log's time stamp ("[19:19:53.136] "): the message must not change between runs.
  static const std::regex stamp(R"(^\[[0-9:.]+\] )");
  s = std::regex_replace(s, stamp, "");
  if (s.size() > 300) s = s.substr(0, 300) + "...";
  return s;
}

json read_json_file(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw FileError(p.string(), "missing (the step did not write it)");
  try {
    return json::parse(f);
  } catch (const json::exception& ex) {
    throw FileError(p.string(), std::string("not valid JSON: ") + ex.what());
  }
}

// First value under `key` in the objects of `j` (breadth first; arrays are not entered) that
// `accept` takes, or nullptr. The commands' JSON differ in nesting (e.g. ncc's "summary").
const json* find_key(const json& j, const std::string& key,
                     const std::function<bool(const json&)>& accept = [](const json&) { return true; }) {
  std::deque<const json*> q{&j};
  while (!q.empty()) {
    const json* n = q.front();
    q.pop_front();
    if (n->is_object()) {
      if (auto it = n->find(key); it != n->end() && accept(*it)) return &*it;
      for (const auto& [k, v] : n->items())
        if (v.is_object()) q.push_back(&v);
    }
  }
  return nullptr;
}

void copy_number(const json& from, json& to, const std::string& key) {
  if (const json* v = find_key(from, key, [](const json& x) { return x.is_number() || x.is_boolean(); })) to[key] = *v;
}

// Numeric columns of a CSV (header + rows), at most `max_rows` rows kept evenly.
json read_csv_series(const fs::path& p, std::size_t max_rows = 1200) {
  std::ifstream f(p);
  if (!f) return nullptr;
  std::string line;
  if (!std::getline(f, line)) return nullptr;
  auto split = [](const std::string& s) {
    std::vector<std::string> out;
    std::stringstream ss(s);
    std::string c;
    while (std::getline(ss, c, ',')) {
      while (!c.empty() && (c.back() == '\r' || c.back() == ' ')) c.pop_back();
      while (!c.empty() && c.front() == ' ') c.erase(c.begin());
      out.push_back(c);
    }
    return out;
  };
  const auto header = split(line);
  std::vector<std::vector<double>> cols(header.size());
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    const auto cells = split(line);
    for (std::size_t i = 0; i < header.size(); ++i) {
      double v = std::nan("");
      if (i < cells.size()) {
        char* end = nullptr;
        v = std::strtod(cells[i].c_str(), &end);
        if (end == cells[i].c_str()) v = std::nan("");
      }
      cols[i].push_back(v);
    }
  }
  const std::size_t n = cols.empty() ? 0 : cols[0].size();
  const std::size_t stride = n > max_rows ? (n + max_rows - 1) / max_rows : 1;
  json out = json::object();
  for (std::size_t i = 0; i < header.size(); ++i) {
    bool numeric = false;
    for (double v : cols[i]) numeric = numeric || std::isfinite(v);
    if (!numeric || header[i].empty()) continue;
    json a = json::array();
    for (std::size_t r = 0; r < n; r += stride) a.push_back(std::isfinite(cols[i][r]) ? json(cols[i][r]) : json(nullptr));
    out[header[i]] = a;
  }
  return out;
}

// tau_frames / b_mm from a ground_truth.yaml wherever they sit in it.
void truth_from_yaml(const fs::path& p, json& truth) {
  if (!fs::exists(p)) return;
  YAML::Node root;
  try {
    root = YAML::LoadFile(p.string());
  } catch (const YAML::Exception& ex) {
    throw FileError(p.string(), std::string("not valid YAML: ") + ex.what());
  }
  std::deque<YAML::Node> q{root};
  std::optional<double> fps, tau_s;
  while (!q.empty()) {
    YAML::Node n = q.front();
    q.pop_front();
    if (!n.IsMap()) continue;
    for (const auto& kv : n) {
      const std::string k = kv.first.as<std::string>();
      if (kv.second.IsScalar()) {
        try {
          const double v = kv.second.as<double>();
          if ((k == "tau_frames" || k == "b_mm" || k == "n" || k == "z0_mm" || k == "phi_rad") && !truth.contains(k)) truth[k] = v;
          if (k == "fps") fps = v;
          if (k == "tau_s") tau_s = v;
        } catch (const YAML::Exception&) {
        }
      } else if (kv.second.IsMap()) {
        q.push_back(kv.second);
      }
    }
  }
  if (!truth.contains("tau_frames") && tau_s && fps) truth["tau_frames"] = *tau_s * *fps;
  truth["source"] = p.string();
}

// The child's JSON without long per-frame arrays (those are in the CSV series).
json pruned(const json& j) {
  if (j.is_array()) {
    if (j.size() > 64) return {{"omitted_array_of", j.size()}};
    json a = json::array();
    for (const auto& v : j) a.push_back(pruned(v));
    return a;
  }
  if (!j.is_object()) return j;
  json o = json::object();
  for (const auto& [k, v] : j.items()) o[k] = pruned(v);
  return o;
}

json extract(const Experiment& e, const fs::path& w) {
  json r;
  json metrics = json::object(), truth = json::object(), files = json::object();
  switch (e.kind) {
    case ExperimentKind::FitMotion: {
      const json fit = read_json_file(w / "fit.json");
      for (const char* k : {"tau_frames", "tau_s", "b_mm", "z0_mm", "phi_rad", "n", "rms_residual_mm", "explained_variance",
                            "inlier_ratio_mean", "frames", "converged"})
        copy_number(fit, metrics, k);
      copy_number(fit, metrics, "poor_fit");
      copy_number(fit, metrics, "r_squared");
      if (const json* m = find_key(fit, "message", [](const json& x) { return x.is_string(); })) metrics["message"] = *m;
      if (!metrics.contains("tau_frames") || !metrics.contains("b_mm"))
        throw FileError((w / "fit.json").string(), "has no tau_frames / b_mm");
      if (e.truth.tau_frames) truth["tau_frames"] = *e.truth.tau_frames;
      if (e.truth.b_mm) truth["b_mm"] = *e.truth.b_mm;
      if (!e.input_is_trace) truth_from_yaml(fs::path(e.simulate ? (w / "recording").string() : e.input) / "ground_truth.yaml", truth);
      if (fs::exists(w / "fit_truth.json")) {
        const json tf = read_json_file(w / "fit_truth.json");
        if (tf.contains("tau_frames") && tf["tau_frames"].is_number()) truth["tau_trajectory_fit_frames"] = tf["tau_frames"];
        if (tf.contains("b_mm") && tf["b_mm"].is_number()) truth["b_trajectory_fit_mm"] = tf["b_mm"];
      }
      r["raw"] = pruned(fit);
      r["series"] = read_csv_series(w / "trace.csv");
      break;
    }
    case ExperimentKind::Ncc: {
      const json n = read_json_file(w / "ncc.json");
      for (const char* k : {"frames", "mean", "std", "min", "p05"}) copy_number(n, metrics, k);
      if (!metrics.contains("mean")) throw FileError((w / "ncc.json").string(), "has no NCC mean");
      r["raw"] = pruned(n);
      r["series"] = read_csv_series(w / "ncc.csv");
      break;
    }
    case ExperimentKind::Tumour: {
      const json c = read_json_file(w / "compare.json");
      for (const char* k : {"location_error_mm", "diameter_error_mm", "diameter_mm", "ct_diameter_mm", "hausdorff_mm",
                            "mean_surface_distance_mm", "volume_mm3", "ct_volume_mm3", "dice", "closed"})
        copy_number(c, metrics, k);
      if (!metrics.contains("location_error_mm")) throw FileError((w / "compare.json").string(), "has no location_error_mm");
      if (fs::exists(w / "mesh.json")) {
        r["mesh"] = read_json_file(w / "mesh.json");
        if (r["mesh"].contains("method") && r["mesh"]["method"].is_string()) metrics["method"] = r["mesh"]["method"];
      }
      r["raw"] = pruned(c);
      files["mesh"] = (w / "tumour.stl").string();
      files["ct_mesh"] = work_path(e.truth.ct_mesh, w.string());
      if (!e.truth.cam_from_ct.empty()) files["cam_from_ct"] = work_path(e.truth.cam_from_ct, w.string());
      break;
    }
    case ExperimentKind::Session: {
      const fs::path dir = e.simulate ? w / "session" : fs::path(e.input);
      const json m = read_json_file(dir / "metrics.json");
      for (const char* k : {"ncc_mean", "ncc_min", "location_error_mm", "diameter_error_mm", "latency_p50_ms", "latency_p99_ms",
                            "realtime_factor", "loft_location_error_mm", "loft_diameter_error_mm", "wrap_location_error_mm",
                            "wrap_diameter_error_mm", "hausdorff_mm", "dice", "compensation_residual_mm_rms", "tracking_error_mm_rms"})
        copy_number(m, metrics, k);
      if (m.contains("mesh_method") && m["mesh_method"].is_string()) metrics["mesh_method"] = m["mesh_method"];
      r["raw"] = pruned(m);
      // A session given as a folder: its scene, profile and axis from its metrics.json (the
      // manifest's groups win), so that the tables and the report do not show "-" for them.
      json g = e.groups;
      for (const char* k : {"scene", "profile", "axis"}) {
        if (g.contains(k) || !m.contains(k)) continue;
        if (m[k].is_string() && !m[k].get<std::string>().empty()) g[k] = m[k];
        else if (m[k].is_number_integer() && m[k].get<int>() > 0) g[k] = std::to_string(m[k].get<int>());
      }
      r["groups"] = g;
      files["session"] = dir.string();
      // Meshes the session wrote, for the 3D view: the tumour mesh and a CT / ground-truth mesh
      // (mcscan live: tumour.stl and ct_tumour.stl, both in the camera frame).
      if (fs::exists(dir / "tumour.stl") && fs::exists(dir / "ct_tumour.stl")) {
        files["mesh"] = (dir / "tumour.stl").string();
        files["ct_mesh"] = (dir / "ct_tumour.stl").string();
        break;
      }
      std::error_code ec;
      for (const auto& d : fs::recursive_directory_iterator(dir, ec)) {
        const std::string name = d.path().filename().string();
        const std::string ext = d.path().extension().string();
        if (ext != ".stl" && ext != ".ply" && ext != ".obj") continue;
        const bool ct = name.find("ct") != std::string::npos || name.find("truth") != std::string::npos;
        files[ct ? "ct_mesh" : "mesh"] = d.path().string();
      }
      break;
    }
  }
  r["metrics"] = metrics;
  r["truth"] = truth;
  r["files"] = files;
  return r;
}

void write_atomic(const fs::path& p, const std::string& text) { io::write_text_atomic(p.string(), text); }

}  // namespace

namespace {
json run_experiment_on(const Experiment& e, const std::string& out_dir, const std::string& mcscan_exe, bool keep_videos,
                       int threads, const cpu_set_t* cpus);
}  // namespace

json run_experiment(const Experiment& e, const std::string& out_dir, const std::string& mcscan_exe, bool keep_videos,
                    int threads) {
  return run_experiment_on(e, out_dir, mcscan_exe, keep_videos, threads, nullptr);
}

namespace {
// run_experiment with its children on `cpus` (null: wherever the scheduler puts them).
json run_experiment_on(const Experiment& e, const std::string& out_dir, const std::string& mcscan_exe, bool keep_videos,
                       int threads, const cpu_set_t* cpus) {
  const fs::path w = fs::path(out_dir) / "experiments" / e.id;
  std::error_code ec;
  fs::remove_all(w, ec);  // stale outputs of an earlier definition must not leak into this result
  fs::create_directories(w);
  const std::string log = (w / "log.txt").string();
  json r;
  r["id"] = e.id;
  r["hash"] = e.hash();
  r["kind"] = to_string(e.kind);
  r["groups"] = e.groups;
  r["definition"] = e.definition();
  r["started_utc"] = utc_now();
  r["mcscan_version"] = kVersion;
  r["status"] = "ok";
  r["message"] = "";
  const double t0 = now_s();
  json steps = json::array();
  for (const Step& s : plan_steps(e, w.string(), keep_videos)) {
    {
      std::ofstream f(log, std::ios::app);
      f << "$ mcscan";
      for (const auto& a : s.args) f << ' ' << a;
      f << '\n';
    }
    const ChildResult c = run_child(mcscan_exe, s.args, log, e.timeout_s, threads, cpus);
    steps.push_back({{"name", s.name}, {"args", s.args}, {"exit_code", c.exit_code}, {"signal", c.signal},
                     {"timed_out", c.timed_out}, {"seconds", c.seconds}});
    // fit-motion exits 3 when the fit did not converge, 4 when it fits poorly: results
    // (converged: false / poor_fit: true), not crashes.
    const bool accepted = c.exit_code == 0 || ((s.name == "fit-motion" || s.name == "fit-truth") &&
                                               (c.exit_code == 3 || c.exit_code == 4) && !c.timed_out);
    if (!accepted) {
      std::string why;
      if (c.timed_out) why = "timed out after " + num(e.timeout_s) + " s";
      else if (c.signal) why = std::string("crashed (signal ") + std::to_string(c.signal) + " " + strsignal(c.signal) + ")";
      else if (c.exec_failed) why = "could not run " + mcscan_exe;
      else why = "exited " + std::to_string(c.exit_code);
      const std::string last = last_error_line(log);
      r["status"] = "failed";
      r["message"] = "step " + s.name + " " + why + (last.empty() ? "" : ": " + last);
      break;
    }
  }
  r["steps"] = steps;
  if (r["status"] == "ok") {
    try {
      json x = extract(e, w);
      for (auto& [k, v] : x.items()) r[k] = v;
    } catch (const Error& ex) {
      r["status"] = "failed";
      r["message"] = std::string("reading the results: ") + ex.what();
    }
  }
  if (r["status"] == "ok" && e.simulate && !keep_videos) {
    // The simulated stereo videos are the bulk of an experiment (~0.4 GB) and regenerable.
    std::error_code ec;
    std::uintmax_t freed = 0;
    for (const fs::path& dir : {w / "recording", w / "session" / "learn"})
      for (const char* name : {"left.avi", "right.avi"}) {
        const fs::path f = dir / name;
        if (!fs::exists(f, ec)) continue;
        freed += fs::file_size(f, ec);
        fs::remove(f, ec);
      }
    if (freed) r["videos_removed_bytes"] = freed;
  }
  r["seconds"] = now_s() - t0;
  r["finished_utc"] = utc_now();
  write_atomic(w / "result.json", r.dump(1));
  return r;
}

std::optional<json> read_result(const fs::path& p) {
  std::ifstream f(p);
  if (!f) return std::nullopt;
  try {
    return json::parse(f);
  } catch (const json::exception&) {
    return std::nullopt;  // a torn or foreign file: treated as missing, the experiment reruns
  }
}

bool selected_by_only(const std::string& id, const std::vector<std::string>& only) {
  if (only.empty()) return true;
  for (const auto& g : only)
    if (::fnmatch(g.c_str(), id.c_str(), 0) == 0) return true;
  return false;
}

}  // namespace

EvaluateSummary evaluate(const Manifest& manifest, const EvaluateOptions& o, const EvaluateProgressFn& progress) {
  o.validate();
  const fs::path out(o.out_dir);
  std::error_code ec;
  fs::create_directories(out / "experiments", ec);
  if (ec) throw FileError(out.string(), "cannot create the output folder: " + ec.message());
  for (const auto& g : o.only) {
    bool any = false;
    for (const auto& e : manifest.experiments) any = any || ::fnmatch(g.c_str(), e.id.c_str(), 0) == 0;
    if (!any) throw InvalidArgument("--only", "'" + g + "' matches no experiment of " + manifest.path);
  }
  // Report libraries are checked before hours of work, not after.
  std::string libs;
  if (o.shard_count == 1) libs = find_report_dir(o.mcscan_exe);

  EvaluateSummary sum;
  sum.total = manifest.experiments.size();
  const bool sharded = o.shard_count > 1;
  // Results of earlier --shard runs are reused by the aggregating call (unless --force).
  bool reuse = o.resume;
  if (!sharded && !o.force && fs::exists(out / "shards")) {
    for (const auto& d : fs::directory_iterator(out / "shards", ec)) sum.shards_detected = sum.shards_detected || d.path().extension() == ".json";
    reuse = reuse || sum.shards_detected;
  }
  std::vector<std::size_t> todo;
  std::vector<ExperimentOutcome> outcomes;
  std::vector<std::size_t> outcome_of(manifest.experiments.size(), SIZE_MAX);
  for (std::size_t i = 0; i < manifest.experiments.size(); ++i) {
    const Experiment& e = manifest.experiments[i];
    if (static_cast<int>(i % static_cast<std::size_t>(o.shard_count)) != o.shard_index) continue;
    if (!selected_by_only(e.id, o.only)) continue;
    ExperimentOutcome oc;
    oc.id = e.id;
    const auto prev = read_result(out / "experiments" / e.id / "result.json");
    const bool same = prev && prev->value("hash", "") == e.hash();
    const bool prev_ok = same && prev->value("status", "") == "ok";
    if (same && (reuse || !o.run) && (prev_ok || !o.retry_failed)) {
      oc.status = prev_ok ? Status::Ok : Status::Failed;
      oc.reused = true;
      oc.message = prev->value("message", "");
      oc.seconds = prev->value("seconds", 0.0);
    } else if (!o.run) {
      oc.status = Status::Missing;
      oc.message = prev ? "result is of an older definition (hash differs)" : "not run yet";
    } else {
      todo.push_back(i);
    }
    outcome_of[i] = outcomes.size();
    outcomes.push_back(oc);
  }
  sum.selected = outcomes.size();

  EvaluateProgress prog;
  for (const auto& oc : outcomes)
    if (oc.reused) ++(oc.status == Status::Ok ? prog.done : prog.failed);
  prog.left = todo.size();
  std::mutex mu;
  if (progress) progress(prog);
  std::atomic<std::size_t> next{0};
  std::exception_ptr fatal;
  // Jobs x threads per job = the cores available (two jobs of two threads each on two cores
  // thrashed: 1.13x for --jobs 2). jobs 0 (the CLI's default): one job a core, at most one a
  // selected experiment -- one single-threaded experiment per core finishes a manifest soonest
  // (docs/performance.md "Evaluate": jobs 1 with every core per job leaves cores idle in the
  // serial parts of each step; 1.36x on an idle 2-core machine).
  cpu_set_t set;
  CPU_ZERO(&set);
  const bool have_set = sched_getaffinity(0, sizeof set, &set) == 0;
  const int cores = have_set ? std::max(1, CPU_COUNT(&set)) : 1;
  const int jobs = std::min<int>(o.jobs > 0 ? o.jobs : cores, static_cast<int>(std::max<std::size_t>(todo.size(), 1)));
  int threads = o.threads_per_job;
  if (threads == 0 && jobs > 1) threads = std::max(1, cores / jobs);
  // When jobs x threads fit the cores, job slot k owns cores [k * threads, (k + 1) * threads) of
  // ours: "one thread a job" then means one core a job for every thread of its children (the
  // sessions' helpers, OpenCV's pool, FFmpeg's decoders), and two jobs never share a core.
  std::vector<cpu_set_t> slot_cpus;
  if (have_set && threads > 0 && jobs * threads <= cores) {
    std::vector<int> ids;
    for (int c = 0; c < CPU_SETSIZE && int(ids.size()) < cores; ++c)
      if (CPU_ISSET(c, &set)) ids.push_back(c);
    slot_cpus.resize(std::size_t(jobs));
    for (int k = 0; k < jobs; ++k) {
      CPU_ZERO(&slot_cpus[std::size_t(k)]);
      for (int t = 0; t < threads; ++t) CPU_SET(ids[std::size_t(k * threads + t)], &slot_cpus[std::size_t(k)]);
    }
  }
  std::atomic<int> next_slot{0};
  auto worker = [&] {
    const int slot = next_slot.fetch_add(1);
    const cpu_set_t* cpus = slot_cpus.empty() ? nullptr : &slot_cpus[std::size_t(slot)];
    for (;;) {
      const std::size_t k = next.fetch_add(1);
      if (k >= todo.size()) return;
      const std::size_t i = todo[k];
      {
        std::lock_guard<std::mutex> lock(mu);
        if (fatal) return;
        --prog.left;
        ++prog.running;
        if (progress) progress(prog);
      }
      ExperimentOutcome oc;
      oc.id = manifest.experiments[i].id;
      try {
        const json r = run_experiment_on(manifest.experiments[i], o.out_dir, o.mcscan_exe, o.keep_videos, threads, cpus);
        oc.status = r["status"] == "ok" ? Status::Ok : Status::Failed;
        oc.message = r.value("message", "");
        oc.seconds = r.value("seconds", 0.0);
      } catch (...) {  // cannot write the output folder, fork failed: stop handing out work
        std::lock_guard<std::mutex> lock(mu);
        if (!fatal) fatal = std::current_exception();
        --prog.running;
        return;
      }
      std::lock_guard<std::mutex> lock(mu);
      outcomes[outcome_of[i]] = oc;
      --prog.running;
      ++(oc.status == Status::Ok ? prog.done : prog.failed);
      if (progress) progress(prog);
    }
  };
  std::vector<std::thread> pool;
  for (int t = 0; t < jobs; ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  if (fatal) std::rethrow_exception(fatal);

  for (const auto& oc : outcomes) {
    sum.ran += oc.reused || oc.status == Status::Missing ? 0 : 1;
    sum.reused += oc.reused ? 1 : 0;
    sum.ok += oc.status == Status::Ok ? 1 : 0;
    sum.failed += oc.status == Status::Failed ? 1 : 0;
    sum.missing += oc.status == Status::Missing ? 1 : 0;
  }
  sum.outcomes = outcomes;

  if (sharded) {
    fs::create_directories(out / "shards");
    json marker{{"shard", o.shard_index}, {"of", o.shard_count}, {"manifest", manifest.path}, {"finished_utc", utc_now()},
                {"ids", json::array()}};
    for (const auto& oc : outcomes) marker["ids"].push_back(oc.id);
    write_atomic(out / "shards" / (std::to_string(o.shard_index) + "-of-" + std::to_string(o.shard_count) + ".json"), marker.dump(1));
    return sum;
  }
  const auto results = read_results(manifest, o.out_dir);
  const Aggregates a = aggregate(manifest, results);
  sum.written = write_tables(a, manifest, o.out_dir);
  sum.written.push_back(write_report(manifest, a, results, o.out_dir, libs));
  json s{{"manifest", manifest.path}, {"finished_utc", utc_now()}, {"total", sum.total}, {"ok", a.ok}, {"failed", a.failed},
         {"missing", a.missing}, {"experiments", json::array()}};
  for (const auto& r : results)
    s["experiments"].push_back({{"id", r["id"]}, {"status", r["status"]}, {"message", r.value("message", "")}});
  write_atomic(out / "summary.json", s.dump(1));
  sum.written.push_back((out / "summary.json").string());
  sum.aggregated = true;
  return sum;
}

std::vector<json> read_results(const Manifest& manifest, const std::string& out_dir) {
  std::vector<json> out;
  for (const auto& e : manifest.experiments) {
    auto r = read_result(fs::path(out_dir) / "experiments" / e.id / "result.json");
    if (r && r->value("hash", "") == e.hash()) {
      out.push_back(std::move(*r));
    } else {
      out.push_back({{"id", e.id}, {"kind", to_string(e.kind)}, {"groups", e.groups}, {"status", "missing"},
                     {"message", r ? "result is of an older definition (hash differs)" : "not run"}});
    }
  }
  return out;
}

}  // namespace mcscan::pipeline
