#include "mcscan/motion/trace.h"

#include <algorithm>
#include <cmath>
#include <fmt/format.h>
#include <fstream>
#include <optional>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/limits.h"

namespace mcscan::motion {

std::vector<double> DisplacementTrace::t_frames() const {
  std::vector<double> f;
  f.reserve(t_s.size());
  for (double t : t_s) f.push_back((t - t_s.front()) * fps);
  return f;
}

namespace {

std::vector<std::string> split(const std::string& line, char sep) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : line) {
    if (c == sep) { out.push_back(cur); cur.clear(); } else cur += c;
  }
  out.push_back(cur);
  return out;
}

bool parse_number(std::string s, bool decimal_comma, double& v) {
  s.erase(std::remove_if(s.begin(), s.end(), [](char c) { return c == ' ' || c == '\t' || c == '"'; }), s.end());
  if (decimal_comma) std::replace(s.begin(), s.end(), ',', '.');
  if (s.empty()) return false;
  char* end = nullptr;
  v = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size() && std::isfinite(v);
}

// std::getline with a cap: a file without line breaks (/dev/zero, a binary file) is an error, not
// gigabytes of one line.
bool read_line(std::istream& in, std::string& line, std::size_t max_bytes, const std::string& path, int lineno) {
  line.clear();
  std::streambuf* sb = in.rdbuf();
  for (;;) {
    const int c = sb->sbumpc();
    if (c == std::char_traits<char>::eof()) return !line.empty();
    if (c == '\n') return true;
    if (line.size() >= max_bytes)
      throw FileError(path, fmt::format("line {}: longer than {} bytes (not a trace file? set {} to raise the limit)",
                                        lineno, max_bytes, limits::trace_line_bytes.env));
    line.push_back(static_cast<char>(c));
  }
}

}  // namespace

namespace {
struct Row {
  int line;
  double t_s;
  Eigen::Vector3d p;
};

// Parses every data row of the file (times in s, positions in mm); no ordering checks.
std::vector<Row> parse_rows(const std::string& path, bool& breathing) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot open trace file");
  std::string line;
  int lineno = 0;
  bool decided = false;
  breathing = false;
  std::vector<Row> rows;
  // CSV columns: t,x,y,z by position, or by header name (e.g. the simulator's ground_truth.csv:
  // frame,t_s,dx_mm,dy_mm,dz_mm).
  std::vector<std::size_t> cols{0, 1, 2, 3};
  std::size_t width = 4;
  bool first_row = true;
  const std::size_t max_line = limit_value(limits::trace_line_bytes);
  const std::uint64_t max_samples = limit_value(limits::trace_samples);
  while (read_line(in, line, max_line, path, lineno + 1)) {
    ++lineno;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    if (!decided) {
      breathing = line.find(';') != std::string::npos;
      decided = true;
    }
    const auto f = split(line, breathing ? ';' : ',');
    if (!breathing && first_row) {
      first_row = false;
      double x;
      if (!parse_number(f[0], false, x)) {  // a header
        auto find = [&](std::initializer_list<const char*> names) -> std::optional<std::size_t> {
          for (std::size_t i = 0; i < f.size(); ++i) {
            std::string h = f[i];
            h.erase(std::remove_if(h.begin(), h.end(), [](char c) { return c == ' ' || c == '"'; }), h.end());
            std::transform(h.begin(), h.end(), h.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
            for (const char* n : names)
              if (h == n) return i;
          }
          return std::nullopt;
        };
        const auto t = find({"t", "t_s", "time", "time_s"}), cx = find({"x", "x_mm", "dx", "dx_mm"}),
                   cy = find({"y", "y_mm", "dy", "dy_mm"}), cz = find({"z", "z_mm", "dz", "dz_mm"});
        if (t && cx && cy && cz) {
          cols = {*t, *cx, *cy, *cz};
          width = f.size();
        } else if (f.size() != 4) {
          throw FileError(path, fmt::format("line 1: header '{}' has no columns t (or t_s), x, y, z (or dx_mm, dy_mm, dz_mm)", line));
        }
        continue;
      }
    }
    first_row = false;
    const std::size_t need = breathing ? 5 : width;
    if (f.size() != need) {
      throw FileError(path, fmt::format("line {}: expected {} {}-separated fields ({}), got {}", lineno, need,
                                        breathing ? "semicolon" : "comma",
                                        breathing ? "Frame;Timestamp;x;y;z" : (width == 4 ? "t,x,y,z" : "as in the header"), f.size()));
    }
    std::vector<double> v(breathing ? 5 : 4);
    bool ok = true;
    if (breathing) {
      for (std::size_t i = 0; i < 5 && ok; ++i) ok = parse_number(f[i], true, v[i]);
    } else {
      for (std::size_t i = 0; i < 4 && ok; ++i) ok = parse_number(f[cols[i]], false, v[i]);
    }
    if (!ok) {
      if (breathing && rows.empty() && lineno == 1) continue;  // header line
      throw FileError(path, fmt::format("line {}: not a number in '{}'", lineno, line));
    }
    if (breathing) {
      if (std::all_of(v.begin(), v.end(), [](double x) { return x == 0.0; })) continue;  // padding row
      v.erase(v.begin());   // drop the frame counter
      v[0] *= 1e-3;         // ms -> s
    }
    if (rows.size() >= max_samples) check_limit(limits::trace_samples, static_cast<long double>(rows.size()) + 1, path);
    rows.push_back({lineno, v[0], Eigen::Vector3d(v[1], v[2], v[3])});
  }
  return rows;
}

DisplacementTrace make_trace(const std::string& path, const std::vector<Row>& rows, std::size_t a, std::size_t b) {
  DisplacementTrace tr;
  tr.source = path;
  for (std::size_t i = a; i < b; ++i) {
    tr.t_s.push_back(rows[i].t_s);
    tr.d_mm.push_back(rows[i].p - rows[a].p);
  }
  std::vector<double> dt;
  for (std::size_t i = 1; i < tr.t_s.size(); ++i) dt.push_back(tr.t_s[i] - tr.t_s[i - 1]);
  if (!dt.empty()) {
    std::nth_element(dt.begin(), dt.begin() + static_cast<std::ptrdiff_t>(dt.size() / 2), dt.end());
    tr.fps = 1.0 / dt[dt.size() / 2];
  }
  return tr;
}

}  // namespace

std::vector<DisplacementTrace> read_trace_segments(const std::string& path) {
  bool breathing = false;
  std::vector<Row> all = parse_rows(path, breathing);
  // A time that does not increase is either one corrupted stamp (the next row continues after the
  // previous one: the row is dropped) or a reset of the clock (a new segment starts).
  std::vector<Row> rows;
  std::vector<std::size_t> starts{0};
  std::vector<std::string> notes;
  std::size_t dropped = 0;
  for (std::size_t i = 0; i < all.size(); ++i) {
    if (rows.size() > starts.back() && !(all[i].t_s > rows.back().t_s)) {
      const bool glitch = i + 1 < all.size() && all[i + 1].t_s > rows.back().t_s;
      if (glitch) {
        notes.push_back(fmt::format("line {}: time {} s does not increase (previous {} s, next {} s); row dropped",
                                    all[i].line, all[i].t_s, rows.back().t_s, all[i + 1].t_s));
        ++dropped;
        continue;
      }
      notes.push_back(fmt::format("line {}: time resets to {} s after {} s; a new segment starts", all[i].line,
                                  all[i].t_s, rows.back().t_s));
      starts.push_back(rows.size());
    }
    rows.push_back(all[i]);
  }
  if (dropped * 100 > all.size())
    throw FileError(path, fmt::format("{} of {} rows have out-of-order timestamps (first: {})", dropped, all.size(),
                                      notes.front()));
  (void)breathing;
  starts.push_back(rows.size());
  std::vector<DisplacementTrace> out;
  for (std::size_t s = 0; s + 1 < starts.size(); ++s) {
    if (starts[s + 1] - starts[s] < 2) continue;  // a lone row between two resets
    DisplacementTrace tr = make_trace(path, rows, starts[s], starts[s + 1]);
    tr.segment = out.size();
    tr.first_line = rows[starts[s]].line;
    tr.last_line = rows[starts[s + 1] - 1].line;
    tr.warnings = notes;
    out.push_back(std::move(tr));
  }
  for (auto& tr : out) tr.segments = out.size();
  if (out.empty()) throw FileError(path, fmt::format("only {} samples; a trace needs at least 8", rows.size()));
  return out;
}

DisplacementTrace read_trace(const std::string& path) {
  std::vector<DisplacementTrace> seg = read_trace_segments(path);
  std::size_t best = 0;
  for (std::size_t i = 1; i < seg.size(); ++i)
    if (seg[i].t_s.size() > seg[best].t_s.size()) best = i;
  DisplacementTrace tr = std::move(seg[best]);
  if (tr.t_s.size() < 8)
    throw FileError(path, fmt::format("only {} samples; a trace needs at least 8", tr.t_s.size()));
  if (tr.segments > 1)
    tr.warnings.push_back(fmt::format("the clock resets: {} segments; using the longest, segment {} (lines {}-{}, {} samples)",
                                      tr.segments, tr.segment + 1, tr.first_line, tr.last_line, tr.t_s.size()));
  return tr;
}

}  // namespace mcscan::motion
