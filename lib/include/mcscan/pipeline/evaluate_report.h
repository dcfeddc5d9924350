#pragma once
// Aggregation of `mcscan evaluate` results into the paper's tables (CSV + Markdown) and the
// self-contained HTML report. See docs/evaluation.md.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "mcscan/pipeline/evaluate.h"

namespace mcscan::pipeline {

/// A simple table: header + rows of already formatted cells.
struct Table {
  std::string name;   // file stem: table1, table2, ncc, sessions, failures
  std::string title;  // Markdown heading
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  std::string note;  // text under the table (units, what mean ± std is over)

  std::string markdown() const;
  std::string csv() const;
};

/// Mean and sample standard deviation (0 for one value); n = count.
struct Stat {
  std::size_t n = 0;
  double mean = 0.0, std = 0.0, min = 0.0, max = 0.0;
};
Stat stat_of(const std::vector<double>& v);

struct Aggregates {
  Table table1;    // tau, b: estimated mean ± std vs ground truth, per scene and profile
  Table table2;    // location, diameter error per phantom and profile
  Table ncc;       // NCC mean with / without compensation per scene and profile
  Table sessions;  // closed-loop sessions: profile x compensation
  Table failures;  // failed / missing experiments and why
  std::size_t ok = 0, failed = 0, missing = 0;
};

/// Reads OUT/experiments/<id>/result.json of every experiment of the manifest (a result whose
/// hash is not the experiment's current one counts as missing).
std::vector<nlohmann::json> read_results(const Manifest& manifest, const std::string& out_dir);

/// Builds the tables from result JSONs (those of run_experiment).
Aggregates aggregate(const Manifest& manifest, const std::vector<nlohmann::json>& results);

/// Writes OUT/<table>.csv and .md for each table and OUT/results.md (all tables); returns paths.
std::vector<std::string> write_tables(const Aggregates& a, const Manifest& manifest,
                                      const std::string& out_dir);

/// The report folder of the source tree (template.html, node_modules/ with the npm libraries of
/// report/package.json): $MCSCAN_REPORT_DIR, else a `report/` found upwards from the executable
/// and from the working directory. Throws FileError naming what was searched and
/// `scripts/report-deps` when the template or a library is absent.
std::string find_report_dir(const std::string& mcscan_exe = "/proc/self/exe");

/// Writes OUT/report.html: one file with the tables, plots (motion traces with fitted models,
/// NCC curves with/without compensation, error distributions) and a three.js view of a tumour
/// mesh against its CT mesh, every library and data file inlined. Returns its path.
std::string write_report(const Manifest& manifest, const Aggregates& a,
                         const std::vector<nlohmann::json>& results, const std::string& out_dir,
                         const std::string& report_dir);

}  // namespace mcscan::pipeline
