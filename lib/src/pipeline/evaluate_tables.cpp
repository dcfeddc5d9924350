// Aggregates of evaluation results: the paper's Table 1 (motion model), Table 2 (tumour location
// and diameter), the NCC summary of its stabilisation figure, closed-loop sessions, failures.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/pipeline/evaluate_report.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace mcscan::pipeline {

Stat stat_of(const std::vector<double>& v) {
  Stat s;
  s.n = v.size();
  if (v.empty()) return s;
  s.mean = std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
  s.min = *std::min_element(v.begin(), v.end());
  s.max = *std::max_element(v.begin(), v.end());
  if (v.size() > 1) {
    double ss = 0;
    for (double x : v) ss += (x - s.mean) * (x - s.mean);
    s.std = std::sqrt(ss / static_cast<double>(v.size() - 1));
  }
  return s;
}

std::string Table::markdown() const {
  std::string s = "### " + title + "\n\n";
  if (rows.empty()) return s + "_No results._\n" + (note.empty() ? "" : "\n" + note + "\n");
  auto row = [](const std::vector<std::string>& cells) {
    std::string r = "|";
    for (const auto& c : cells) r += " " + c + " |";
    return r + "\n";
  };
  s += row(header);
  s += "|";
  for (std::size_t i = 0; i < header.size(); ++i) s += i == 0 ? "---|" : "---:|";
  s += "\n";
  for (const auto& r : rows) s += row(r);
  if (!note.empty()) s += "\n" + note + "\n";
  return s;
}

std::string Table::csv() const {
  auto cell = [](const std::string& c) {
    if (c.find_first_of(",\"\n") == std::string::npos) return c;
    std::string q = "\"";
    for (char ch : c) q += ch == '"' ? std::string("\"\"") : std::string(1, ch);
    return q + "\"";
  };
  std::string s;
  auto line = [&](const std::vector<std::string>& cells) {
    for (std::size_t i = 0; i < cells.size(); ++i) s += (i ? "," : "") + cell(cells[i]);
    s += "\n";
  };
  line(header);
  for (const auto& r : rows) line(r);
  return s;
}

namespace {

std::string fmt(double v, int digits) {
  if (!std::isfinite(v)) return "–";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", digits, v);
  return buf;
}
std::string pm(const Stat& s, int digits) {
  if (s.n == 0) return "–";
  if (s.n == 1) return fmt(s.mean, digits) + " (n = 1)";  // one trial: no spread to show
  return fmt(s.mean, digits) + " ± " + fmt(s.std, digits);
}
std::string fnum(double v) {  // CSV: full precision
  if (!std::isfinite(v)) return "";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

std::string group(const json& r, const std::string& key, const std::string& fallback = "") {
  if (r.contains("groups") && r["groups"].contains(key) && r["groups"][key].is_string()) return r["groups"][key];
  return fallback;
}
std::optional<double> number(const json& r, const char* section, const char* key) {
  if (!r.contains(section) || !r[section].is_object()) return std::nullopt;
  const auto it = r[section].find(key);
  if (it == r[section].end() || !it->is_number()) return std::nullopt;
  return it->get<double>();
}
bool ok(const json& r) { return r.value("status", "") == "ok"; }

std::string scene_label(const json& r) {
  std::string s = group(r, "phantom", group(r, "scene", "-"));
  const std::string v = group(r, "variant");
  return v.empty() ? s : s + " (" + v + ")";
}

// Keys in order of first appearance.
template <typename K>
struct Ordered {
  std::vector<K> keys;
  void add(const K& k) {
    if (std::find(keys.begin(), keys.end(), k) == keys.end()) keys.push_back(k);
  }
};

// Profiles in numeric order ("1" < "2" < "10"), whatever order the results came in.
void sort_profiles(std::vector<std::string>& p) {
  std::stable_sort(p.begin(), p.end(), [](const std::string& a, const std::string& b) {
    return a.size() != b.size() ? a.size() < b.size() : a < b;
  });
}
// Keys (pairs / tuples of scene, profile, ...) ordered by the scene's first appearance, then by
// profile number.
template <typename T>
void sort_by_profile(std::vector<T>& keys) {
  std::vector<std::string> scenes;
  for (const auto& k : keys)
    if (std::find(scenes.begin(), scenes.end(), std::get<0>(k)) == scenes.end()) scenes.push_back(std::get<0>(k));
  auto rank = [&](const T& k) {
    const std::string& p = std::get<1>(k);
    return std::make_tuple(std::find(scenes.begin(), scenes.end(), std::get<0>(k)) - scenes.begin(), p.size(), p);
  };
  std::stable_sort(keys.begin(), keys.end(), [&](const T& a, const T& b) { return rank(a) < rank(b); });
}

std::string profile_name(const std::string& p) { return p == "-" ? "" : "Profile " + p; }

Table make_table1(const std::vector<json>& results) {
  Table t;
  t.name = "table1";
  t.title = "Table 1: breathing-model parameters, estimated vs ground truth (mean ± std over trials)";
  struct Acc {
    std::vector<double> tau, b, tau_gt, b_gt, tau_traj, b_traj;
    std::size_t runs = 0, not_converged = 0, failed = 0, missing = 0;
  };
  std::map<std::pair<std::string, std::string>, Acc> acc;
  Ordered<std::string> scenes, profiles;
  for (const auto& r : results) {
    if (r.value("kind", "") != "fit-motion") continue;
    const std::string sc = scene_label(r), pr = group(r, "profile", "-");
    scenes.add(sc);
    profiles.add(pr);
    Acc& a = acc[{sc, pr}];
    ++a.runs;
    if (!ok(r)) {
      ++(r.value("status", "") == "missing" ? a.missing : a.failed);
      continue;
    }
    const bool conv = !r["metrics"].contains("converged") || r["metrics"]["converged"] == true;
    if (!conv) {
      ++a.not_converged;
      continue;
    }
    if (auto v = number(r, "metrics", "tau_frames")) a.tau.push_back(*v);
    if (auto v = number(r, "metrics", "b_mm")) a.b.push_back(*v);
    if (auto v = number(r, "truth", "tau_frames")) a.tau_gt.push_back(*v);
    if (auto v = number(r, "truth", "b_mm")) a.b_gt.push_back(*v);
    if (auto v = number(r, "truth", "tau_trajectory_fit_frames")) a.tau_traj.push_back(*v);
    if (auto v = number(r, "truth", "b_trajectory_fit_mm")) a.b_traj.push_back(*v);
  }
  // Paper shape: rows scene estimated / ground truth, columns profile x (tau, b).
  sort_profiles(profiles.keys);
  t.header = {""};
  for (const auto& p : profiles.keys) {
    const std::string pn = profile_name(p).empty() ? "" : profile_name(p) + " ";
    t.header.push_back(pn + "τ (frames)");
    t.header.push_back(pn + "b (mm)");
  }
  t.header.push_back("trials used / run");
  std::string counts_note;
  for (const auto& sc : scenes.keys) {
    std::vector<std::string> est{sc + " estimated"}, gt{sc + " ground truth"}, traj{sc + " fit to the true trajectory"};
    std::size_t used = 0, runs = 0;
    bool show_traj = false;  // only where the realised motion differs from the nominal (jitter)
    for (const auto& p : profiles.keys) {
      const auto it = acc.find({sc, p});
      if (it == acc.end()) {
        for (int k = 0; k < 2; ++k) est.push_back("–"), gt.push_back("–"), traj.push_back("–");
        continue;
      }
      const Acc& a = it->second;
      traj.push_back(pm(stat_of(a.tau_traj), 2));
      traj.push_back(pm(stat_of(a.b_traj), 2));
      if (!a.tau_traj.empty() && !a.tau_gt.empty() &&
          (std::abs(stat_of(a.tau_traj).mean - stat_of(a.tau_gt).mean) > 0.05 || std::abs(stat_of(a.b_traj).mean - stat_of(a.b_gt).mean) > 0.005))
        show_traj = true;
      est.push_back(pm(stat_of(a.tau), 2));
      est.push_back(pm(stat_of(a.b), 2));
      gt.push_back(a.tau_gt.empty() ? "–" : fmt(stat_of(a.tau_gt).mean, 2));
      gt.push_back(a.b_gt.empty() ? "–" : fmt(stat_of(a.b_gt).mean, 2));
      used += a.tau.size();
      runs += a.runs;
      if (a.failed || a.not_converged || a.missing) {
        std::string what;
        if (a.failed) what += std::to_string(a.failed) + " failed";
        if (a.not_converged) what += (what.empty() ? "" : ", ") + std::to_string(a.not_converged) + " not converged";
        if (a.missing) what += (what.empty() ? "" : ", ") + std::to_string(a.missing) + " not run yet";
        counts_note += "- " + sc + (p == "-" ? "" : ", " + profile_name(p)) + ": " + what + " (excluded)\n";
      }
    }
    est.push_back(std::to_string(used) + " / " + std::to_string(runs));
    gt.push_back("");
    traj.push_back("");
    t.rows.push_back(est);
    t.rows.push_back(gt);
    if (show_traj) t.rows.push_back(traj);
  }
  t.note = "τ in frames of the recording (25 Hz for the endoscope), b in mm; mean ± sample std over the trials of a profile (all axes). "
           "Ground truth: the profile's nominal τ and b; where the motion has cycle-to-cycle jitter, a third row gives Eq. (1) "
           "fitted to the simulator's true trajectory (`fit-motion --trace ground_truth.csv`): what a perfect tracker would give.";
  if (!counts_note.empty()) t.note += "\n\n" + counts_note;
  return t;
}

Table make_table1_csv(const std::vector<json>& results) {
  // Long form for machines: one row per scene and profile.
  Table t;
  t.name = "table1";
  t.header = {"scene", "profile", "trials", "used", "tau_mean_frames", "tau_std_frames", "tau_gt_frames", "b_mean_mm", "b_std_mm", "b_gt_mm"};
  std::map<std::pair<std::string, std::string>, std::vector<const json*>> by;
  Ordered<std::pair<std::string, std::string>> keys;
  for (const auto& r : results) {
    if (r.value("kind", "") != "fit-motion") continue;
    const auto k = std::make_pair(scene_label(r), group(r, "profile", "-"));
    keys.add(k);
    by[k].push_back(&r);
  }
  sort_by_profile(keys.keys);
  for (const auto& k : keys.keys) {
    std::vector<double> tau, b, tg, bg;
    for (const json* r : by[k]) {
      if (!ok(*r) || ((*r)["metrics"].contains("converged") && (*r)["metrics"]["converged"] != true)) continue;
      if (auto v = number(*r, "metrics", "tau_frames")) tau.push_back(*v);
      if (auto v = number(*r, "metrics", "b_mm")) b.push_back(*v);
      if (auto v = number(*r, "truth", "tau_frames")) tg.push_back(*v);
      if (auto v = number(*r, "truth", "b_mm")) bg.push_back(*v);
    }
    const Stat st = stat_of(tau), sb = stat_of(b);
    t.rows.push_back({k.first, k.second, std::to_string(by[k].size()), std::to_string(st.n), fnum(st.n ? st.mean : NAN),
                      fnum(st.n ? st.std : NAN), fnum(tg.empty() ? NAN : stat_of(tg).mean), fnum(sb.n ? sb.mean : NAN),
                      fnum(sb.n ? sb.std : NAN), fnum(bg.empty() ? NAN : stat_of(bg).mean)});
  }
  return t;
}

// Table 2 (tumour experiments) and the closed-loop sessions share the location/diameter errors;
// the paper's loft and the CGAL alpha wrap side by side (sessions mesh both; a tumour experiment
// reports the method it ran).
Table make_table2(const std::vector<json>& results, Table* csv_out) {
  Table t;
  t.name = "table2";
  t.title = "Table 2: tumour location and diameter error vs CT (mean ± std over trials)";
  struct Acc {
    std::vector<double> loc[2], dia[2];  // [0] loft, [1] wrap
  };
  std::map<std::pair<std::string, std::string>, Acc> acc;
  std::map<std::pair<std::string, std::string>, std::size_t> runs;
  Ordered<std::pair<std::string, std::string>> cols;
  for (const auto& r : results) {
    // Tumour experiments, and closed-loop sessions with compensation (the paper's Table 2 setup).
    const std::string kind = r.value("kind", "");
    if (kind != "tumour" && !(kind == "session" && group(r, "compensation", "with") == "with")) continue;
    const auto k = std::make_pair(scene_label(r), group(r, "profile", "-"));
    cols.add(k);
    ++runs[k];
    if (!ok(r)) continue;
    Acc& a = acc[k];
    if (number(r, "metrics", "loft_location_error_mm") || number(r, "metrics", "wrap_location_error_mm")) {
      for (int m = 0; m < 2; ++m) {
        const std::string pre = m == 0 ? "loft_" : "wrap_";
        if (auto v = number(r, "metrics", (pre + "location_error_mm").c_str())) a.loc[m].push_back(*v);
        if (auto v = number(r, "metrics", (pre + "diameter_error_mm").c_str())) a.dia[m].push_back(std::abs(*v));
      }
    } else {
      std::string method = "loft";
      if (r.contains("metrics") && r["metrics"].is_object()) method = r["metrics"].value("method", r["metrics"].value("mesh_method", "loft"));
      const int m = method == "wrap" ? 1 : 0;
      if (auto v = number(r, "metrics", "location_error_mm")) a.loc[m].push_back(*v);
      if (auto v = number(r, "metrics", "diameter_error_mm")) a.dia[m].push_back(std::abs(*v));
    }
  }
  t.header = {""};
  std::vector<std::string> loc[2] = {{"Location error, loft (mm)"}, {"Location error, alpha wrap (mm)"}};
  std::vector<std::string> dia[2] = {{"Diameter error, loft (mm)"}, {"Diameter error, alpha wrap (mm)"}};
  std::vector<std::string> n{"trials used (loft / wrap) / run"};
  csv_out->name = "table2";
  csv_out->header = {"phantom", "profile", "trials", "method", "used", "location_mean_mm", "location_std_mm", "diameter_mean_mm", "diameter_std_mm"};
  sort_by_profile(cols.keys);
  bool any_wrap = false;
  for (const auto& k : cols.keys) {
    t.header.push_back(k.first + (profile_name(k.second).empty() ? "" : " " + profile_name(k.second)));
    Stat l[2], d[2];
    for (int m = 0; m < 2; ++m) {
      l[m] = stat_of(acc[k].loc[m]);
      d[m] = stat_of(acc[k].dia[m]);
      loc[m].push_back(pm(l[m], 2));
      dia[m].push_back(pm(d[m], 2));
      if (m == 1 && l[m].n) any_wrap = true;
      if (l[m].n || m == 0)
        csv_out->rows.push_back({k.first, k.second, std::to_string(runs[k]), m == 0 ? "loft" : "wrap", std::to_string(l[m].n),
                                 fnum(l[m].n ? l[m].mean : NAN), fnum(l[m].n ? l[m].std : NAN), fnum(d[m].n ? d[m].mean : NAN),
                                 fnum(d[m].n ? d[m].std : NAN)});
    }
    n.push_back(std::to_string(l[0].n) + " / " + std::to_string(l[1].n) + " / " + std::to_string(runs[k]));
  }
  if (!cols.keys.empty()) {
    t.rows = {loc[0], dia[0]};
    if (any_wrap) {
      t.rows.push_back(loc[1]);
      t.rows.push_back(dia[1]);
    }
    t.rows.push_back(n);
  }
  t.note = "Location error: distance between the centroids of the reconstructed and the CT tumour mesh; diameter error: "
           "|equivalent-sphere diameter difference| (`mcscan compare`). Loft: the paper's slice-to-slice triangle strips; "
           "alpha wrap: CGAL::alpha_wrap_3 on the same contour points. From tumour experiments (segment, mesh, compare) "
           "and closed-loop sessions with motion compensation (`mcscan live`), which mesh both.";
  return t;
}

Table make_ncc(const std::vector<json>& results, Table* csv_out) {
  Table t;
  t.name = "ncc";
  t.title = "NCC to the exhale frame, with and without motion compensation (mean ± std over trials of the per-sequence mean)";
  struct Acc {
    std::vector<double> mean, min, p05;
    std::size_t runs = 0;
  };
  std::map<std::tuple<std::string, std::string, std::string>, Acc> acc;
  Ordered<std::string> scenes, profiles;
  for (const auto& r : results) {
    if (r.value("kind", "") != "ncc") continue;
    const std::string sc = scene_label(r), pr = group(r, "profile", "-"), comp = group(r, "compensation", "with");
    scenes.add(sc);
    profiles.add(pr);
    Acc& a = acc[{sc, pr, comp}];
    ++a.runs;
    if (!ok(r)) continue;
    if (auto v = number(r, "metrics", "mean")) a.mean.push_back(*v);
    if (auto v = number(r, "metrics", "min")) a.min.push_back(*v);
    if (auto v = number(r, "metrics", "p05")) a.p05.push_back(*v);
  }
  sort_profiles(profiles.keys);
  t.header = {""};
  for (const auto& p : profiles.keys) t.header.push_back(profile_name(p).empty() ? "NCC" : profile_name(p));
  csv_out->name = "ncc";
  csv_out->header = {"scene", "profile", "compensation", "trials", "used", "ncc_mean", "ncc_std", "ncc_min", "ncc_p05_mean"};
  for (const auto& sc : scenes.keys) {
    std::vector<std::string> with{sc + " with MC"}, without{sc + " without MC"}, gain{sc + " gain"};
    for (const auto& p : profiles.keys) {
      const Stat w = stat_of(acc[{sc, p, "with"}].mean), wo = stat_of(acc[{sc, p, "without"}].mean);
      with.push_back(pm(w, 3));
      without.push_back(pm(wo, 3));
      gain.push_back(w.n && wo.n ? fmt(w.mean - wo.mean, 3) : "–");
      for (const char* c : {"with", "without"}) {
        const Acc& a = acc[{sc, p, c}];
        if (!a.runs) continue;
        const Stat m = stat_of(a.mean);
        csv_out->rows.push_back({sc, p, c, std::to_string(a.runs), std::to_string(m.n), fnum(m.n ? m.mean : NAN), fnum(m.n ? m.std : NAN),
                                 fnum(a.min.empty() ? NAN : stat_of(a.min).min), fnum(a.p05.empty() ? NAN : stat_of(a.p05).mean)});
      }
    }
    t.rows.push_back(with);
    t.rows.push_back(without);
    t.rows.push_back(gain);
  }
  t.note = "NCC in [0, 1] of every frame against the frame at the exhale position (`mcscan ncc --reference exhale`); "
           "with MC: the probe follows the tissue (`simulate ultrasound --mode compensated`), without: it rests still "
           "(`--mode static`).";
  return t;
}

Table make_sessions(const std::vector<json>& results) {
  Table t;
  t.name = "sessions";
  t.title = "Closed-loop sessions (`mcscan live`): mean over trials";
  t.header = {"scene", "profile", "compensation", "sessions used / run", "NCC mean", "NCC min", "location error (mm)",
              "diameter error (mm)", "Hausdorff (mm)", "Dice", "compensation residual (mm RMS)", "latency p99 (ms)",
              "real-time factor"};
  struct Acc {
    std::vector<double> ncc, nmin, loc, dia, hd, dice, res, p99, rt;
    std::size_t runs = 0;
  };
  std::map<std::tuple<std::string, std::string, std::string>, Acc> acc;
  Ordered<std::tuple<std::string, std::string, std::string>> keys;
  for (const auto& r : results) {
    if (r.value("kind", "") != "session") continue;
    const auto k = std::make_tuple(scene_label(r), group(r, "profile", "-"), group(r, "compensation", "with"));
    keys.add(k);
    Acc& a = acc[k];
    ++a.runs;
    if (!ok(r)) continue;
    if (auto v = number(r, "metrics", "ncc_mean")) a.ncc.push_back(*v);
    if (auto v = number(r, "metrics", "ncc_min")) a.nmin.push_back(*v);
    if (auto v = number(r, "metrics", "location_error_mm")) a.loc.push_back(*v);
    if (auto v = number(r, "metrics", "diameter_error_mm")) a.dia.push_back(std::abs(*v));
    if (auto v = number(r, "metrics", "hausdorff_mm")) a.hd.push_back(*v);
    if (auto v = number(r, "metrics", "dice")) a.dice.push_back(*v);
    if (auto v = number(r, "metrics", "compensation_residual_mm_rms")) a.res.push_back(*v);
    if (auto v = number(r, "metrics", "latency_p99_ms")) a.p99.push_back(*v);
    if (auto v = number(r, "metrics", "realtime_factor")) a.rt.push_back(*v);
  }
  sort_by_profile(keys.keys);
  for (const auto& k : keys.keys) {
    const Acc& a = acc[k];
    t.rows.push_back({std::get<0>(k), std::get<1>(k), std::get<2>(k), std::to_string(a.ncc.size()) + " / " + std::to_string(a.runs),
                      pm(stat_of(a.ncc), 3), a.nmin.empty() ? "–" : fmt(stat_of(a.nmin).min, 3), pm(stat_of(a.loc), 2),
                      pm(stat_of(a.dia), 2), pm(stat_of(a.hd), 2), pm(stat_of(a.dice), 3), pm(stat_of(a.res), 2), a.p99.empty() ? "–" : fmt(stat_of(a.p99).max, 2),
                      a.rt.empty() ? "–" : fmt(stat_of(a.rt).mean, 2)});
  }
  return t;
}

Table make_failures(const std::vector<json>& results) {
  Table t;
  t.name = "failures";
  t.title = "Failed and missing experiments";
  t.header = {"experiment", "kind", "status", "why"};
  for (const auto& r : results) {
    if (ok(r)) continue;
    std::string m = r.value("message", "");
    for (auto& ch : m)
      if (ch == '|' || ch == '\n') ch = ' ';
    t.rows.push_back({r.value("id", ""), r.value("kind", ""), r.value("status", ""), m});
  }
  return t;
}

struct CsvTwins {
  Table table1, table2, ncc;
};
CsvTwins csv_twins(const std::vector<json>& results) {
  CsvTwins c;
  c.table1 = make_table1_csv(results);
  make_table2(results, &c.table2);
  make_ncc(results, &c.ncc);
  return c;
}

void write_text(const fs::path& p, const std::string& s) { io::write_text_atomic(p.string(), s); }

}  // namespace

Aggregates aggregate(const Manifest& manifest, const std::vector<json>& results) {
  (void)manifest;
  Aggregates a;
  Table unused;
  a.table1 = make_table1(results);
  a.table2 = make_table2(results, &unused);
  a.ncc = make_ncc(results, &unused);
  a.sessions = make_sessions(results);
  a.failures = make_failures(results);
  for (const auto& r : results) {
    const std::string s = r.value("status", "");
    ++(s == "ok" ? a.ok : s == "failed" ? a.failed : a.missing);
  }
  return a;
}

std::vector<std::string> write_tables(const Aggregates& a, const Manifest& manifest, const std::string& out_dir) {
  // The CSVs are long-form (one row per group, numbers at full precision); the Markdown has the
  // paper's shape. Both come from the same results.
  std::vector<json> results = read_results(manifest, out_dir);
  const CsvTwins c = csv_twins(results);
  std::vector<std::string> written;
  const fs::path out(out_dir);
  auto both = [&](const Table& md, const Table& csv) {
    write_text(out / (md.name + ".md"), md.markdown());
    write_text(out / (md.name + ".csv"), csv.csv());
    written.push_back((out / (md.name + ".md")).string());
    written.push_back((out / (md.name + ".csv")).string());
  };
  both(a.table1, c.table1);
  both(a.table2, c.table2);
  both(a.ncc, c.ncc);
  both(a.sessions, a.sessions);
  both(a.failures, a.failures);
  std::string md = "# Results of `" + manifest.name + "`\n\n";
  if (!manifest.description.empty()) md += manifest.description + "\n\n";
  md += std::to_string(a.ok) + " experiments ok, " + std::to_string(a.failed) + " failed, " + std::to_string(a.missing) +
        " missing (of " + std::to_string(manifest.experiments.size()) + ").\n\n";
  for (const Table* t : {&a.table1, &a.table2, &a.ncc, &a.sessions})
    if (!t->rows.empty()) md += t->markdown() + "\n";
  // Failed experiments are listed; missing ones only counted (failures.md lists them too).
  Table failed = a.failures;
  failed.title = "Failed experiments";
  failed.rows.clear();
  for (const auto& r : a.failures.rows)
    if (r.size() > 2 && r[2] == "failed") failed.rows.push_back(r);
  if (!failed.rows.empty()) md += failed.markdown() + "\n";
  if (a.missing) md += std::to_string(a.missing) + " experiments have no result yet (listed in failures.md).\n\n";
  if (!manifest.pending.empty()) {
    md += "### Pending\n\n";
    for (const auto& p : manifest.pending) md += "- " + p + "\n";
  }
  write_text(out / "results.md", md);
  written.push_back((out / "results.md").string());
  return written;
}

}  // namespace mcscan::pipeline
