// report.html of `mcscan evaluate`: report/template.html with the npm libraries (chart.js, three.js)
// and the results inlined, so the file opens from disk without a server or network.
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/pipeline/evaluate_report.h"
#include "mcscan/reconstruction/compare.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace mcscan::pipeline {
namespace {

// Files of report/node_modules the report inlines (pinned in report/package.json).
struct Lib {
  const char* specifier;  // import-map name ("" for a classic script)
  const char* path;       // under node_modules
};
const Lib kChartJs{"", "chart.js/dist/chart.umd.js"};
const Lib kModules[] = {
    {"three", "three/build/three.module.min.js"},
    {"three/addons/controls/OrbitControls.js", "three/examples/jsm/controls/OrbitControls.js"},
    {"three/addons/loaders/STLLoader.js", "three/examples/jsm/loaders/STLLoader.js"},
    {"three/addons/loaders/PLYLoader.js", "three/examples/jsm/loaders/PLYLoader.js"},
    {"three/addons/loaders/OBJLoader.js", "three/examples/jsm/loaders/OBJLoader.js"},
};

std::string base64(const std::string& in) {
  static const char* t = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((in.size() + 2) / 3 * 4);
  std::size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    const unsigned v = (static_cast<unsigned char>(in[i]) << 16) | (static_cast<unsigned char>(in[i + 1]) << 8) |
                       static_cast<unsigned char>(in[i + 2]);
    out += t[(v >> 18) & 63];
    out += t[(v >> 12) & 63];
    out += t[(v >> 6) & 63];
    out += t[v & 63];
  }
  if (i + 1 == in.size()) {
    const unsigned v = static_cast<unsigned char>(in[i]) << 16;
    out += t[(v >> 18) & 63];
    out += t[(v >> 12) & 63];
    out += "==";
  } else if (i + 2 == in.size()) {
    const unsigned v = (static_cast<unsigned char>(in[i]) << 16) | (static_cast<unsigned char>(in[i + 1]) << 8);
    out += t[(v >> 18) & 63];
    out += t[(v >> 12) & 63];
    out += t[(v >> 6) & 63];
    out += '=';
  }
  return out;
}

// JSON safe inside <script>: "</" becomes "<\/" (the same string in JSON).
std::string script_safe(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '<' && i + 1 < s.size() && s[i + 1] == '/') out += "<\\";
    else out += s[i];
  }
  return out;
}

// JavaScript safe inside a classic <script>: only "</script" would end it early.
std::string js_safe(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s.compare(i, 8, "</script") == 0) {
      out += "<\\/script";
      i += 7;
    } else {
      out += s[i];
    }
  }
  return out;
}

std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '&': out += "&amp;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string replace_once(std::string s, const std::string& key, const std::string& value, const std::string& template_path) {
  const auto p = s.find(key);
  if (p == std::string::npos) throw FileError(template_path, "has no " + key + " placeholder");
  return s.replace(p, key.size(), value);
}

bool report_dir_ok(const fs::path& d) {
  std::error_code ec;
  if (!fs::exists(d / "template.html", ec)) return false;
  if (!fs::exists(d / "node_modules" / kChartJs.path, ec)) return false;
  for (const auto& m : kModules)
    if (!fs::exists(d / "node_modules" / m.path, ec)) return false;
  return true;
}

json mesh_entry(const std::string& path) {
  std::error_code ec;
  const auto size = fs::file_size(path, ec);
  if (ec || size == 0 || size > 20u * 1024 * 1024) return nullptr;
  std::string ext = fs::path(path).extension().string();
  for (auto& ch : ext) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  if (ext != ".stl" && ext != ".ply" && ext != ".obj") return nullptr;
  return {{"name", fs::path(path).filename().string()}, {"format", ext.substr(1)}, {"base64", base64(read_file(path, "the mesh", std::uintmax_t{1} << 30))}};
}

}  // namespace

std::string find_report_dir(const std::string& mcscan_exe) {
  std::vector<fs::path> tried;
  if (const char* env = std::getenv("MCSCAN_REPORT_DIR"); env && *env) {
    if (report_dir_ok(env)) return fs::absolute(env).string();
    throw FileError(env, "MCSCAN_REPORT_DIR has no template.html or misses libraries in node_modules/ (run scripts/report-deps)");
  }
  std::vector<fs::path> starts;
  std::error_code ec;
  const fs::path exe = fs::canonical(mcscan_exe, ec);
  if (!ec) {
    // An installation: <prefix>/bin/mcscan and <prefix>/share/mcscan/report (cli/CMakeLists.txt).
    const fs::path installed = exe.parent_path().parent_path() / "share" / "mcscan" / "report";
    tried.push_back(installed);
    if (report_dir_ok(installed)) return installed.string();
    starts.push_back(exe.parent_path());
  }
  starts.push_back(fs::current_path(ec));
  for (fs::path d : starts) {
    for (int up = 0; up < 6 && !d.empty(); ++up) {
      tried.push_back(d / "report");
      if (report_dir_ok(d / "report")) return (d / "report").string();
      if (d == d.parent_path()) break;
      d = d.parent_path();
    }
  }
  std::string list;
  for (const auto& t : tried) list += (list.empty() ? "" : ", ") + t.string();
  throw FileError("report/", "the report template or its npm libraries (chart.js, three) are missing: run scripts/report-deps "
                             "(npm ci in report/) or set MCSCAN_REPORT_DIR; searched " + list);
}

std::string write_report(const Manifest& manifest, const Aggregates& a, const std::vector<json>& results,
                         const std::string& out_dir, const std::string& report_dir) {
  const fs::path rd(report_dir);
  const fs::path template_path = rd / "template.html";
  std::string html = read_file(template_path.string(), "the report template");

  // Libraries: chart.js as a classic script, three.js and its addons as data: URLs in an import map.
  json imports = json::object();
  for (const auto& m : kModules)
    imports[m.specifier] = "data:text/javascript;base64," + base64(read_file((rd / "node_modules" / m.path).string(), "a report library"));
  const std::string chart = read_file((rd / "node_modules" / kChartJs.path).string(), "a report library");

  // Data for the page: tables, per-experiment series, metrics, meshes.
  json data;
  data["manifest"] = {{"name", manifest.name}, {"description", manifest.description}, {"path", manifest.path},
                      {"experiments", manifest.experiments.size()}, {"pending", manifest.pending}};
  data["counts"] = {{"ok", a.ok}, {"failed", a.failed}, {"missing", a.missing}};
  json tables = json::array();
  for (const Table* t : {&a.table1, &a.table2, &a.ncc, &a.sessions, &a.failures})
    tables.push_back({{"name", t->name}, {"title", t->title}, {"header", t->header}, {"rows", t->rows}, {"note", t->note}});
  data["tables"] = tables;
  json exps = json::array();
  json meshes = json::array();
  constexpr std::size_t kMaxMeshViews = 12;
  for (const auto& r : results) {
    json e{{"id", r.value("id", "")}, {"kind", r.value("kind", "")}, {"status", r.value("status", "")},
           {"groups", r.value("groups", json::object())}, {"metrics", r.value("metrics", json::object())},
           {"truth", r.value("truth", json::object())}};
    if (r.contains("series") && r["series"].is_object()) e["series"] = r["series"];
    exps.push_back(e);
    if (r.value("status", "") != "ok" || !r.contains("files") || meshes.size() >= kMaxMeshViews) continue;
    const json& files = r["files"];
    if (!files.contains("mesh") || !files.contains("ct_mesh")) continue;
    json mesh = mesh_entry(files["mesh"].get<std::string>());
    json ct = mesh_entry(files["ct_mesh"].get<std::string>());
    if (mesh.is_null() || ct.is_null()) continue;
    json view{{"id", r.value("id", "")}, {"mesh", mesh}, {"ct", ct}, {"metrics", r.value("metrics", json::object())}};
    // The CT mesh is drawn in the camera frame, as `compare --ct-to-cam` puts it.
    if (files.contains("cam_from_ct")) {
      try {
        const Eigen::Matrix4d cam_from_ct = reconstruction::read_transform_file(files["cam_from_ct"].get<std::string>()).matrix();
        json cm = json::array();
        for (int i = 0; i < 4; ++i)
          for (int k = 0; k < 4; ++k) cm.push_back(cam_from_ct(i, k));  // row-major
        view["cam_from_ct"] = cm;
      } catch (const Error& ex) {
        view["warning"] = std::string("CT mesh shown in its own frame: ") + ex.what();
      }
    }
    if (r.contains("definition") && r["definition"].contains("args") && r["definition"]["args"].contains("compare")) {
      const auto& ca = r["definition"]["args"]["compare"];
      for (std::size_t i = 0; i + 1 < ca.size(); ++i)
        if (ca[i] == "--units" && ca[i + 1] == "m") view["ct_scale"] = 1000.0;
    }
    meshes.push_back(view);
  }
  data["experiments"] = exps;
  data["meshes"] = meshes;

  html = replace_once(html, "__MCSCAN_TITLE__", html_escape("mcscan evaluate: " + manifest.name), template_path.string());
  html = replace_once(html, "__MCSCAN_IMPORTMAP__", script_safe(json{{"imports", imports}}.dump()), template_path.string());
  html = replace_once(html, "/*__MCSCAN_CHARTJS__*/", js_safe(chart), template_path.string());
  html = replace_once(html, "__MCSCAN_DATA__", script_safe(data.dump()), template_path.string());
  const fs::path out = fs::path(out_dir) / "report.html";
  io::write_text_atomic(out.string(), html);
  return out.string();
}

}  // namespace mcscan::pipeline
