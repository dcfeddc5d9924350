// Evaluation manifests: YAML -> validated, matrix-expanded experiments (docs/evaluation.md).
#include <sys/stat.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <set>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"
#include "mcscan/core/limits.h"
#include "mcscan/pipeline/evaluate.h"

namespace fs = std::filesystem;

namespace mcscan::pipeline {

const char* to_string(ExperimentKind kind) {
  switch (kind) {
    case ExperimentKind::FitMotion: return "fit-motion";
    case ExperimentKind::Ncc: return "ncc";
    case ExperimentKind::Tumour: return "tumour";
    case ExperimentKind::Session: return "session";
  }
  return "?";
}

ExperimentKind parse_kind(const std::string& text, const std::string& field) {
  if (text == "fit-motion") return ExperimentKind::FitMotion;
  if (text == "ncc") return ExperimentKind::Ncc;
  if (text == "tumour" || text == "tumor") return ExperimentKind::Tumour;
  if (text == "session") return ExperimentKind::Session;
  throw InvalidArgument(field, "unknown kind '" + text + "' (expected fit-motion, ncc, tumour or session)");
}

const char* to_string(Status s) {
  switch (s) {
    case Status::Ok: return "ok";
    case Status::Failed: return "failed";
    case Status::Missing: return "missing";
  }
  return "?";
}

namespace {

using Fields = std::set<std::string>;

void check_keys(const YAML::Node& n, const std::string& field, const Fields& allowed) {
  if (!n.IsMap()) throw InvalidArgument(field, "must be a mapping");
  for (const auto& kv : n) {
    const std::string key = kv.first.as<std::string>();
    if (!allowed.count(key)) {
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      throw InvalidArgument(field + "." + key, "unknown key (expected one of: " + list + ")");
    }
  }
}

template <typename T>
T as(const YAML::Node& n, const std::string& field, const char* what) {
  try {
    return n.as<T>();
  } catch (const YAML::Exception&) {
    std::string got = n.IsScalar() ? "'" + n.Scalar() + "'" : (n.IsSequence() ? "a list" : "a mapping");
    throw InvalidArgument(field, std::string("must be ") + what + " (got " + got + ")");
  }
}

std::string scalar(const YAML::Node& n, const std::string& field) {
  if (!n.IsScalar()) throw InvalidArgument(field, "must be a scalar");
  return n.Scalar();
}

bool boolean(const YAML::Node& n, const std::string& field) { return as<bool>(n, field, "true or false"); }

// ${VAR} and ${VAR:-default}.
std::string expand_env(const std::string& s, const std::string& field) {
  std::string out;
  for (std::size_t i = 0; i < s.size();) {
    if (s.compare(i, 2, "${") == 0) {
      const std::size_t end = s.find('}', i);
      if (end == std::string::npos) throw InvalidArgument(field, "unterminated ${ in '" + s + "'");
      std::string inner = s.substr(i + 2, end - i - 2);
      std::string def;
      bool has_def = false;
      if (const auto p = inner.find(":-"); p != std::string::npos) {
        def = inner.substr(p + 2);
        inner = inner.substr(0, p);
        has_def = true;
      }
      const char* v = std::getenv(inner.c_str());
      if (v && *v) out += v;
      else if (has_def) out += def;
      else throw InvalidArgument(field, "environment variable " + inner + " is not set (use ${" + inner + ":-default})");
      i = end + 1;
    } else {
      out += s[i++];
    }
  }
  return out;
}

// Absolute path against the manifest folder; "{work}/..." stays as is (resolved at run time).
std::string resolve_path(const std::string& raw, const std::string& base, const std::string& field) {
  std::string s = expand_env(raw, field);
  if (s.empty()) throw InvalidArgument(field, "empty path");
  if (s.rfind("{work}", 0) == 0) return s;
  fs::path p(s);
  if (p.is_relative()) p = fs::path(base) / p;
  return p.lexically_normal().string();
}

std::string replace_all(std::string s, const std::string& from, const std::string& to) {
  for (std::size_t p = 0; (p = s.find(from, p)) != std::string::npos; p += to.size()) s.replace(p, from.size(), to);
  return s;
}

// The per-entry fields shared by explicit experiments and matrix entries.
struct Common {
  std::optional<std::string> kind;
  std::map<std::string, std::string> options, groups;
  std::map<std::string, std::vector<std::string>> args;
  GroundTruth truth;
  std::optional<double> timeout_s, seconds;
  std::optional<int> seed;
};

void read_map(const YAML::Node& n, const std::string& field, std::map<std::string, std::string>& out) {
  if (!n) return;
  if (!n.IsMap()) throw InvalidArgument(field, "must be a mapping");
  for (const auto& kv : n) {
    const std::string k = kv.first.as<std::string>();
    out[k] = scalar(kv.second, field + "." + k);
  }
}

void read_args(const YAML::Node& n, const std::string& field, std::map<std::string, std::vector<std::string>>& out) {
  if (!n) return;
  static const Fields steps{"simulate", "fit-motion", "ncc", "segment", "mesh", "compare", "live"};
  check_keys(n, field, steps);
  for (const auto& kv : n) {
    const std::string k = kv.first.as<std::string>();
    const std::string f = field + "." + k;
    if (!kv.second.IsSequence()) throw InvalidArgument(f, "must be a list of arguments, e.g. [--n, \"3\"]");
    std::vector<std::string> v;
    for (std::size_t i = 0; i < kv.second.size(); ++i) v.push_back(scalar(kv.second[i], f + "[" + std::to_string(i) + "]"));
    out[k] = v;
  }
}

void read_truth(const YAML::Node& n, const std::string& field, const std::string& base, GroundTruth& t) {
  if (!n) return;
  check_keys(n, field, {"tau_frames", "b_mm", "ct_mesh", "cam_from_ct"});
  if (n["tau_frames"]) {
    t.tau_frames = as<double>(n["tau_frames"], field + ".tau_frames", "a number");
    if (*t.tau_frames <= 0) throw InvalidArgument(field + ".tau_frames", "must be > 0");
  }
  if (n["b_mm"]) {
    t.b_mm = as<double>(n["b_mm"], field + ".b_mm", "a number");
    if (*t.b_mm < 0) throw InvalidArgument(field + ".b_mm", "must be >= 0");
  }
  if (n["ct_mesh"]) t.ct_mesh = resolve_path(scalar(n["ct_mesh"], field + ".ct_mesh"), base, field + ".ct_mesh");
  if (n["cam_from_ct"])
    t.cam_from_ct = resolve_path(scalar(n["cam_from_ct"], field + ".cam_from_ct"), base, field + ".cam_from_ct");
}

void read_common(const YAML::Node& n, const std::string& field, const std::string& base, Common& c) {
  if (n["kind"]) c.kind = scalar(n["kind"], field + ".kind");
  read_map(n["options"], field + ".options", c.options);
  read_map(n["groups"], field + ".groups", c.groups);
  read_args(n["args"], field + ".args", c.args);
  read_truth(n["truth"], field + ".truth", base, c.truth);
  if (n["timeout_s"]) c.timeout_s = as<double>(n["timeout_s"], field + ".timeout_s", "a number");
  if (n["seconds"]) c.seconds = as<double>(n["seconds"], field + ".seconds", "a number");
  if (n["seed"]) c.seed = as<int>(n["seed"], field + ".seed", "an integer");
}

// defaults < entry: maps merge key by key, scalars replace.
Common merge(const Common& d, const Common& e) {
  Common c = d;
  if (e.kind) c.kind = e.kind;
  for (const auto& [k, v] : e.options) c.options[k] = v;
  for (const auto& [k, v] : e.groups) c.groups[k] = v;
  for (const auto& [k, v] : e.args) c.args[k] = v;
  if (e.truth.tau_frames) c.truth.tau_frames = e.truth.tau_frames;
  if (e.truth.b_mm) c.truth.b_mm = e.truth.b_mm;
  if (!e.truth.ct_mesh.empty()) c.truth.ct_mesh = e.truth.ct_mesh;
  if (!e.truth.cam_from_ct.empty()) c.truth.cam_from_ct = e.truth.cam_from_ct;
  if (e.timeout_s) c.timeout_s = e.timeout_s;
  if (e.seconds) c.seconds = e.seconds;
  if (e.seed) c.seed = e.seed;
  return c;
}

void check_profile(int p, const std::string& field) {
  if (p < 1 || p > 3) throw InvalidArgument(field, "profile must be 1, 2 or 3 (got " + std::to_string(p) + ")");
}
void check_axis(const std::string& a, const std::string& field) {
  if (a != "x" && a != "y" && a != "z") throw InvalidArgument(field, "axis must be x, y or z (got '" + a + "')");
}
void check_scene(const std::string& s, const std::string& field) {
  static const std::regex ok("[A-Za-z0-9_-]+");
  if (!std::regex_match(s, ok)) throw InvalidArgument(field, "scene must be a plain name like phantom or exvivo (got '" + s + "')");
}

void finish(Experiment& e, const Common& c, const std::string& field) {
  if (!c.kind) throw InvalidArgument(field + ".kind", "missing (fit-motion, ncc, tumour or session)");
  e.kind = parse_kind(*c.kind, field + ".kind");
  e.groups = c.groups;
  e.args = c.args;
  e.truth = c.truth;
  e.timeout_s = c.timeout_s.value_or(1800.0);
  if (!(e.timeout_s > 0)) throw InvalidArgument(field + ".timeout_s", "must be > 0");
  for (const auto& [step, a] : e.args) {
    const bool sim_step = step == "simulate" || step == "live";
    if (sim_step && !e.simulate && e.kind != ExperimentKind::Session)
      throw InvalidArgument(field + ".args." + step, "given but the experiment is not simulated");
    const bool fits = (e.kind == ExperimentKind::FitMotion && step == "fit-motion") ||
                      (e.kind == ExperimentKind::Ncc && step == "ncc") ||
                      (e.kind == ExperimentKind::Tumour && (step == "segment" || step == "mesh" || step == "compare")) ||
                      (e.kind == ExperimentKind::Session && step == "live") || step == "simulate";
    if (!fits) throw InvalidArgument(field + ".args." + step, std::string("not a step of a ") + to_string(e.kind) + " experiment");
  }
  if (e.kind == ExperimentKind::Tumour && e.truth.ct_mesh.empty())
    throw InvalidArgument(field + ".truth.ct_mesh", "a tumour experiment needs the CT mesh to compare with");
  if (e.kind != ExperimentKind::Tumour && (!e.truth.ct_mesh.empty() || !e.truth.cam_from_ct.empty()))
    throw InvalidArgument(field + ".truth", "ct_mesh / cam_from_ct only apply to tumour experiments");
  if (e.kind != ExperimentKind::FitMotion && (e.truth.tau_frames || e.truth.b_mm))
    throw InvalidArgument(field + ".truth", "tau_frames / b_mm only apply to fit-motion experiments");
  if (e.simulate) {
    const auto& s = *e.simulate;
    e.groups.emplace("scene", s.scene);
    e.groups.emplace("profile", std::to_string(s.profile));
    e.groups.emplace("axis", s.axis);
  }
  if (e.kind == ExperimentKind::Ncc || e.kind == ExperimentKind::Session)
    e.groups["compensation"] = e.compensation ? "with" : "without";
}

const Fields kExperimentKeys{"id", "kind", "recording", "trace", "sequence", "session", "simulate", "compensation",
                             "options", "groups", "args", "truth", "timeout_s", "seconds", "seed"};
const Fields kMatrixKeys{"name", "kind", "scenes", "profiles", "axes", "trials", "compensation", "variants",
                         "options", "groups", "args", "truth", "timeout_s", "seconds", "seed"};
const Fields kDefaultKeys{"kind", "options", "groups", "args", "truth", "timeout_s", "seconds", "seed"};

Experiment read_experiment(const YAML::Node& n, const std::string& field, const std::string& base, const Common& defaults) {
  check_keys(n, field, kExperimentKeys);
  Experiment e;
  if (!n["id"]) throw InvalidArgument(field + ".id", "missing");
  e.id = scalar(n["id"], field + ".id");
  Common c;
  read_common(n, field, base, c);
  c = merge(defaults, c);
  int inputs = 0;
  for (const char* k : {"recording", "trace", "sequence", "session", "simulate"}) inputs += n[k] ? 1 : 0;
  if (inputs != 1)
    throw InvalidArgument(field, "needs exactly one input: recording, trace, sequence, session or simulate (got " +
                                     std::to_string(inputs) + ")");
  if (!c.kind) throw InvalidArgument(field + ".kind", "missing (fit-motion, ncc, tumour or session)");
  const ExperimentKind kind = parse_kind(*c.kind, field + ".kind");
  auto given = [&](const char* key, std::initializer_list<ExperimentKind> kinds) {
    if (!n[key]) return;
    if (std::find(kinds.begin(), kinds.end(), kind) == kinds.end())
      throw InvalidArgument(field + "." + key, std::string("is not an input of a ") + to_string(kind) + " experiment");
    e.input = resolve_path(scalar(n[key], field + "." + key), base, field + "." + key);
  };
  given("recording", {ExperimentKind::FitMotion});
  given("trace", {ExperimentKind::FitMotion});
  given("sequence", {ExperimentKind::Ncc, ExperimentKind::Tumour});
  given("session", {ExperimentKind::Session});
  e.input_is_trace = static_cast<bool>(n["trace"]);
  if (n["compensation"]) e.compensation = boolean(n["compensation"], field + ".compensation");
  if (n["simulate"]) {
    const std::string f = field + ".simulate";
    const YAML::Node s = n["simulate"];
    check_keys(s, f, {"scene", "profile", "axis", "seed", "seconds", "options"});
    SimulatedSource src;
    if (!s["scene"]) throw InvalidArgument(f + ".scene", "missing");
    src.scene = scalar(s["scene"], f + ".scene");
    check_scene(src.scene, f + ".scene");
    if (!s["profile"]) throw InvalidArgument(f + ".profile", "missing");
    src.profile = as<int>(s["profile"], f + ".profile", "1, 2 or 3");
    check_profile(src.profile, f + ".profile");
    if (!s["axis"]) throw InvalidArgument(f + ".axis", "missing");
    src.axis = scalar(s["axis"], f + ".axis");
    check_axis(src.axis, f + ".axis");
    src.seed = s["seed"] ? as<int>(s["seed"], f + ".seed", "an integer") : c.seed.value_or(1);
    src.seconds = s["seconds"] ? as<double>(s["seconds"], f + ".seconds", "a number") : c.seconds.value_or(12.0);
    src.options = c.options;
    read_map(s["options"], f + ".options", src.options);
    if (src.seed < 0) throw InvalidArgument(f + ".seed", "must be >= 0");
    if (!(src.seconds > 0) || src.seconds > 3600) throw InvalidArgument(f + ".seconds", "must be in (0, 3600]");
    e.simulate = src;
  } else if (!c.options.empty()) {
    throw InvalidArgument(field + ".options", "simulator options given but the experiment is not simulated");
  }
  finish(e, c, field);
  return e;
}

std::vector<Experiment> expand_matrix(const YAML::Node& n, const std::string& field, const std::string& base,
                                      const Common& defaults) {
  check_keys(n, field, kMatrixKeys);
  if (!n["name"]) throw InvalidArgument(field + ".name", "missing (the id prefix of the expanded experiments)");
  const std::string name = scalar(n["name"], field + ".name");
  Common c;
  read_common(n, field, base, c);
  c = merge(defaults, c);
  if (!c.kind) throw InvalidArgument(field + ".kind", "missing (fit-motion, ncc, tumour or session)");
  const ExperimentKind kind = parse_kind(*c.kind, field + ".kind");

  auto list = [&](const char* key, bool required) {
    std::vector<std::string> v;
    const YAML::Node l = n[key];
    if (!l) {
      if (required) throw InvalidArgument(field + "." + key, "missing");
      return v;
    }
    if (!l.IsSequence() || l.size() == 0) throw InvalidArgument(field + "." + key, "must be a non-empty list");
    for (std::size_t i = 0; i < l.size(); ++i) v.push_back(scalar(l[i], field + "." + key + "[" + std::to_string(i) + "]"));
    return v;
  };
  const auto scenes = list("scenes", true);
  const auto axes = list("axes", true);
  std::vector<int> profiles;
  {
    const YAML::Node l = n["profiles"];
    if (!l) throw InvalidArgument(field + ".profiles", "missing");
    if (!l.IsSequence() || l.size() == 0) throw InvalidArgument(field + ".profiles", "must be a non-empty list");
    for (std::size_t i = 0; i < l.size(); ++i) {
      const std::string f = field + ".profiles[" + std::to_string(i) + "]";
      profiles.push_back(as<int>(l[i], f, "1, 2 or 3"));
      check_profile(profiles.back(), f);
    }
  }
  for (std::size_t i = 0; i < scenes.size(); ++i) check_scene(scenes[i], field + ".scenes[" + std::to_string(i) + "]");
  for (std::size_t i = 0; i < axes.size(); ++i) check_axis(axes[i], field + ".axes[" + std::to_string(i) + "]");
  const int trials = n["trials"] ? as<int>(n["trials"], field + ".trials", "an integer") : 1;
  if (trials < 1 || trials > 1000) throw InvalidArgument(field + ".trials", "must be in 1..1000");
  std::vector<bool> comps{true};
  if (n["compensation"]) {
    const YAML::Node l = n["compensation"];
    comps.clear();
    if (l.IsScalar()) {
      comps.push_back(boolean(l, field + ".compensation"));
    } else {
      if (!l.IsSequence() || l.size() == 0) throw InvalidArgument(field + ".compensation", "must be true, false or a list of them");
      for (std::size_t i = 0; i < l.size(); ++i) comps.push_back(boolean(l[i], field + ".compensation[" + std::to_string(i) + "]"));
    }
    if (kind != ExperimentKind::Ncc && kind != ExperimentKind::Session)
      throw InvalidArgument(field + ".compensation", "only ncc and session experiments have a compensation mode");
  }
  // Variants: named sets of extra options / groups (e.g. two phantoms of one scene).
  struct Variant {
    std::string name;
    Common c;
  };
  std::vector<Variant> variants{{"", {}}};
  if (n["variants"]) {
    const YAML::Node l = n["variants"];
    if (!l.IsSequence() || l.size() == 0) throw InvalidArgument(field + ".variants", "must be a non-empty list");
    variants.clear();
    for (std::size_t i = 0; i < l.size(); ++i) {
      const std::string f = field + ".variants[" + std::to_string(i) + "]";
      check_keys(l[i], f, {"name", "options", "groups", "args", "truth"});
      Variant v;
      if (!l[i]["name"]) throw InvalidArgument(f + ".name", "missing");
      v.name = scalar(l[i]["name"], f + ".name");
      read_common(l[i], f, base, v.c);
      variants.push_back(v);
    }
  }
  const int seed0 = c.seed.value_or(1);
  if (seed0 < 0) throw InvalidArgument(field + ".seed", "must be >= 0");
  const double seconds = c.seconds.value_or(12.0);
  if (!(seconds > 0) || seconds > 3600) throw InvalidArgument(field + ".seconds", "must be in (0, 3600]");

  // The product is checked before anything is built (core/limits.h).
  check_limit(limits::experiments,
              static_cast<long double>(variants.size()) * scenes.size() * profiles.size() * axes.size() * trials * comps.size(),
              field + " (variants x scenes x profiles x axes x trials x compensation)");
  std::vector<Experiment> out;
  for (const auto& var : variants)
    for (const auto& scene : scenes)
      for (int profile : profiles)
        for (const auto& axis : axes)
          for (int trial = 1; trial <= trials; ++trial)
            for (bool comp : comps) {
              Common cv = merge(c, var.c);
              Experiment e;
              e.id = name + (var.name.empty() ? "" : "-" + var.name) + "-" + scene + "-p" + std::to_string(profile) + "-" +
                     axis + "-t" + std::to_string(trial);
              if (kind == ExperimentKind::Ncc || kind == ExperimentKind::Session) e.id += comp ? "-mc" : "-nomc";
              SimulatedSource s;
              s.scene = scene;
              s.profile = profile;
              s.axis = axis;
              s.seed = seed0 + trial - 1;  // stable: independent of the other axes of the matrix
              s.seconds = seconds;
              s.options = cv.options;
              e.simulate = s;
              e.compensation = comp;
              // Placeholders in truth paths name files the simulator writes into {work}.
              auto subst = [&](std::string v) {
                v = replace_all(v, "{scene}", scene);
                v = replace_all(v, "{profile}", std::to_string(profile));
                v = replace_all(v, "{axis}", axis);
                return replace_all(v, "{trial}", std::to_string(trial));
              };
              cv.truth.ct_mesh = subst(cv.truth.ct_mesh);
              cv.truth.cam_from_ct = subst(cv.truth.cam_from_ct);
              for (auto& [k, g] : cv.groups) g = subst(g);
              finish(e, cv, field);
              e.groups["trial"] = std::to_string(trial);
              if (!var.name.empty()) e.groups.emplace("variant", var.name);
              out.push_back(std::move(e));
            }
  return out;
}

}  // namespace

Manifest parse_manifest(const std::string& yaml_text, const std::string& base_dir, const std::string& path_for_messages) try {
  YAML::Node root;
  try {
    root = YAML::Load(yaml_text);
  } catch (const YAML::Exception& ex) {
    throw FileError(path_for_messages, std::string("not valid YAML: ") + ex.what());
  }
  if (!root || !root.IsMap()) throw FileError(path_for_messages, "a manifest is a YAML mapping (name, experiments, matrix)");
  check_keys(root, "manifest", {"name", "description", "defaults", "experiments", "matrix", "pending"});
  Manifest m;
  m.path = path_for_messages;
  m.name = root["name"] ? scalar(root["name"], "name") : fs::path(path_for_messages).stem().string();
  if (root["description"]) m.description = scalar(root["description"], "description");
  Common defaults;
  if (root["defaults"]) {
    check_keys(root["defaults"], "defaults", kDefaultKeys);
    read_common(root["defaults"], "defaults", base_dir, defaults);
  }
  if (const YAML::Node ex = root["experiments"]) {
    if (!ex.IsSequence()) throw InvalidArgument("experiments", "must be a list");
    check_limit(limits::experiments, static_cast<long double>(ex.size()), "experiments");
    for (std::size_t i = 0; i < ex.size(); ++i)
      m.experiments.push_back(read_experiment(ex[i], "experiments[" + std::to_string(i) + "]", base_dir, defaults));
  }
  if (const YAML::Node mx = root["matrix"]) {
    if (!mx.IsSequence()) throw InvalidArgument("matrix", "must be a list");
    for (std::size_t i = 0; i < mx.size(); ++i)
      for (auto& e : expand_matrix(mx[i], "matrix[" + std::to_string(i) + "]", base_dir, defaults))
        m.experiments.push_back(std::move(e));
  }
  check_limit(limits::experiments, static_cast<long double>(m.experiments.size()), "manifest (experiments after matrix expansion)");
  if (const YAML::Node p = root["pending"]) {
    if (!p.IsSequence()) throw InvalidArgument("pending", "must be a list of strings");
    for (std::size_t i = 0; i < p.size(); ++i) m.pending.push_back(scalar(p[i], "pending[" + std::to_string(i) + "]"));
  }
  if (m.experiments.empty()) throw InvalidArgument("experiments", "the manifest defines no experiment");
  static const std::regex id_ok("[A-Za-z0-9][A-Za-z0-9._-]*");
  std::map<std::string, std::size_t> seen;
  for (std::size_t i = 0; i < m.experiments.size(); ++i) {
    const auto& id = m.experiments[i].id;
    if (!std::regex_match(id, id_ok))
      throw InvalidArgument("experiments[" + std::to_string(i) + "].id",
                            "'" + id + "' must be letters, digits, '.', '_' or '-' (it names a folder)");
    if (auto [it, fresh] = seen.emplace(id, i); !fresh)
      throw InvalidArgument("id", "duplicate experiment id '" + id + "' (experiments #" + std::to_string(it->second + 1) +
                                      " and #" + std::to_string(i + 1) + " after matrix expansion)");
  }
  return m;
} catch (const YAML::Exception& e) {  // a conversion deep inside (e.g. a list where a number goes)
  throw FileError(path_for_messages, std::string("YAML: ") + e.what());
}

Manifest load_manifest(const std::string& path) {
  const std::string text = read_file(path, "the manifest");
  const fs::path abs = fs::absolute(path).lexically_normal();
  return parse_manifest(text, abs.parent_path().string(), abs.string());
}

nlohmann::json Experiment::definition() const {
  nlohmann::json j;
  j["id"] = id;
  j["kind"] = to_string(kind);
  j["input"] = input;
  j["input_is_trace"] = input_is_trace;
  j["compensation"] = compensation;
  if (simulate) {
    j["simulate"] = {{"scene", simulate->scene}, {"profile", simulate->profile}, {"axis", simulate->axis},
                     {"seed", simulate->seed}, {"seconds", simulate->seconds}, {"options", simulate->options}};
  }
  nlohmann::json t = nlohmann::json::object();
  if (truth.tau_frames) t["tau_frames"] = *truth.tau_frames;
  if (truth.b_mm) t["b_mm"] = *truth.b_mm;
  if (!truth.ct_mesh.empty()) t["ct_mesh"] = truth.ct_mesh;
  if (!truth.cam_from_ct.empty()) t["cam_from_ct"] = truth.cam_from_ct;
  j["truth"] = t;
  j["groups"] = groups;
  j["args"] = args;
  j["timeout_s"] = timeout_s;
  return j;
}

std::string Experiment::hash() const {
  std::string text = definition().dump();
  // A given input that changes on disk reruns the experiment too (size and mtime; for a folder,
  // of its direct entries).
  auto stamp = [&](const fs::path& p) {
    struct stat st {};
    if (::stat(p.c_str(), &st) == 0)
      text += "|" + p.filename().string() + ":" + std::to_string(st.st_size) + ":" + std::to_string(st.st_mtim.tv_sec) +
              "." + std::to_string(st.st_mtim.tv_nsec);
  };
  if (!input.empty()) {
    std::error_code ec;
    if (fs::is_directory(input, ec)) {
      std::vector<fs::path> entries;
      for (const auto& d : fs::directory_iterator(input, ec)) entries.push_back(d.path());
      std::sort(entries.begin(), entries.end());
      for (const auto& p : entries) stamp(p);
    } else {
      stamp(input);
    }
  }
  std::uint64_t h = 1469598103934665603ull;  // FNV-1a 64
  for (unsigned char ch : text) {
    h ^= ch;
    h *= 1099511628211ull;
  }
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

std::pair<int, int> parse_shard(const std::string& text) {
  static const std::regex re("([0-9]+)/([0-9]+)");
  std::smatch m;
  if (!std::regex_match(text, m, re)) throw InvalidArgument("--shard", "expected i/n with 0 <= i < n (got '" + text + "')");
  const int i = std::stoi(m[1]), n = std::stoi(m[2]);
  if (n < 1 || i >= n) throw InvalidArgument("--shard", "expected i/n with 0 <= i < n (got '" + text + "')");
  return {i, n};
}

void EvaluateOptions::validate() const {
  if (out_dir.empty()) throw InvalidArgument("out_dir", "missing (--out DIR)");
  if (jobs < 0 || jobs > 256) throw InvalidArgument("jobs", "must be in 0..256 (0: one a core; got " + std::to_string(jobs) + ")");
  if (threads_per_job < 0 || threads_per_job > 256)
    throw InvalidArgument("threads_per_job", "must be in 0..256 (got " + std::to_string(threads_per_job) + ")");
  if (shard_count < 1 || shard_index < 0 || shard_index >= shard_count)
    throw InvalidArgument("shard", "expected 0 <= i < n (got " + std::to_string(shard_index) + "/" + std::to_string(shard_count) + ")");
  if (!run && shard_count > 1) throw InvalidArgument("shard", "--shard runs experiments; it cannot be combined with --no-run");
  if (force && resume) throw InvalidArgument("force", "--force and --resume contradict each other");
  if (retry_failed && !resume) throw InvalidArgument("retry_failed", "--retry-failed only applies with --resume");
  if (run && mcscan_exe.empty()) throw InvalidArgument("mcscan_exe", "missing");
}

}  // namespace mcscan::pipeline
