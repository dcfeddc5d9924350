#include "mcscan/io/chart.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fmt/format.h>
#include <fstream>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"

namespace mcscan::io {
namespace {

/// Drawing primitives, implemented for PNG (cv::Mat) and SVG (text).
struct Surface {
  virtual ~Surface() = default;
  virtual void line(cv::Point2d a, cv::Point2d b, const cv::Scalar& c, double w, bool dashed) = 0;
  virtual void polyline(const std::vector<cv::Point2d>& p, const cv::Scalar& c, double w, bool dashed) = 0;
  virtual void dot(cv::Point2d p, double r, const cv::Scalar& c) = 0;
  /// anchor: 0 left, 1 centre, 2 right; rotated: vertical text reading upward.
  virtual void text(cv::Point2d p, const std::string& s, double size, const cv::Scalar& c, int anchor, bool rotated = false) = 0;
};

constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

struct Png : Surface {
  cv::Mat img;
  Png(int w, int h) : img(h, w, CV_8UC3, cv::Scalar(255, 255, 255)) {}
  static cv::Point P(cv::Point2d p) { return {static_cast<int>(std::lround(p.x)), static_cast<int>(std::lround(p.y))}; }
  void line(cv::Point2d a, cv::Point2d b, const cv::Scalar& c, double w, bool dashed) override {
    if (!dashed) {
      cv::line(img, P(a), P(b), c, std::max(1, static_cast<int>(std::lround(w))), cv::LINE_AA);
      return;
    }
    const double len = cv::norm(b - a);
    for (double s = 0; s < len; s += 10) {
      const cv::Point2d p = a + (b - a) * (s / len), q = a + (b - a) * (std::min(s + 6, len) / len);
      cv::line(img, P(p), P(q), c, std::max(1, static_cast<int>(std::lround(w))), cv::LINE_AA);
    }
  }
  void polyline(const std::vector<cv::Point2d>& p, const cv::Scalar& c, double w, bool dashed) override {
    if (dashed) {
      for (std::size_t i = 1; i < p.size(); i += 2) line(p[i - 1], p[i], c, w, false);
      return;
    }
    std::vector<cv::Point> q;
    for (const auto& x : p) q.push_back(P(x));
    cv::polylines(img, q, false, c, std::max(1, static_cast<int>(std::lround(w))), cv::LINE_AA);
  }
  void dot(cv::Point2d p, double r, const cv::Scalar& c) override {
    cv::circle(img, P(p), std::max(1, static_cast<int>(std::lround(r))), c, cv::FILLED, cv::LINE_AA);
  }
  void text(cv::Point2d p, const std::string& s, double size, const cv::Scalar& c, int anchor, bool rotated) override {
    const double scale = size / 30.0;
    int base = 0;
    const cv::Size sz = cv::getTextSize(s, kFont, scale, 1, &base);
    if (!rotated) {
      const double x = p.x - (anchor == 1 ? sz.width / 2.0 : anchor == 2 ? sz.width : 0);
      cv::putText(img, s, P({x, p.y}), kFont, scale, c, 1, cv::LINE_AA);
      return;
    }
    cv::Mat t(sz.height + base + 2, sz.width + 2, CV_8UC3, cv::Scalar(255, 255, 255));
    cv::putText(t, s, {1, sz.height + 1}, kFont, scale, c, 1, cv::LINE_AA);
    cv::rotate(t, t, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int x = static_cast<int>(p.x) - t.cols / 2, y = static_cast<int>(p.y) - t.rows / 2;
    const cv::Rect r = cv::Rect(x, y, t.cols, t.rows) & cv::Rect(0, 0, img.cols, img.rows);
    if (r.area() > 0) t(cv::Rect(r.x - x, r.y - y, r.width, r.height)).copyTo(img(r));
  }
};

std::string hex(const cv::Scalar& bgr) {
  return fmt::format("#{:02x}{:02x}{:02x}", static_cast<int>(bgr[2]), static_cast<int>(bgr[1]), static_cast<int>(bgr[0]));
}

std::string esc(const std::string& s) {
  std::string o;
  for (char c : s) o += c == '<' ? "&lt;" : c == '>' ? "&gt;" : c == '&' ? "&amp;" : std::string(1, c);
  return o;
}

struct Svg : Surface {
  std::ostringstream s;
  Svg(int w, int h) {
    s << fmt::format("<svg xmlns='http://www.w3.org/2000/svg' width='{}' height='{}' font-family='sans-serif'>\n", w, h);
    s << "<rect width='100%' height='100%' fill='white'/>\n";
  }
  static std::string dash(bool d) { return d ? " stroke-dasharray='6 4'" : ""; }
  void line(cv::Point2d a, cv::Point2d b, const cv::Scalar& c, double w, bool d) override {
    s << fmt::format("<line x1='{:.1f}' y1='{:.1f}' x2='{:.1f}' y2='{:.1f}' stroke='{}' stroke-width='{}'{}/>\n", a.x, a.y,
                     b.x, b.y, hex(c), w, dash(d));
  }
  void polyline(const std::vector<cv::Point2d>& p, const cv::Scalar& c, double w, bool d) override {
    s << fmt::format("<polyline fill='none' stroke='{}' stroke-width='{}'{} points='", hex(c), w, dash(d));
    for (const auto& q : p) s << fmt::format("{:.1f},{:.1f} ", q.x, q.y);
    s << "'/>\n";
  }
  void dot(cv::Point2d p, double r, const cv::Scalar& c) override {
    s << fmt::format("<circle cx='{:.1f}' cy='{:.1f}' r='{}' fill='{}'/>\n", p.x, p.y, r, hex(c));
  }
  void text(cv::Point2d p, const std::string& t, double size, const cv::Scalar& c, int anchor, bool rotated) override {
    const char* a = anchor == 1 ? "middle" : anchor == 2 ? "end" : "start";
    s << fmt::format("<text x='{:.1f}' y='{:.1f}' font-size='{:.0f}' fill='{}' text-anchor='{}'{}>{}</text>\n", p.x,
                     rotated ? p.y : p.y, size * 0.9, hex(c), rotated ? "middle" : a,
                     rotated ? fmt::format(" transform='rotate(-90 {:.1f} {:.1f})'", p.x, p.y) : std::string(), esc(t));
  }
};

std::string tick_label(double v, double step) {
  const int dec = std::max(0, static_cast<int>(std::ceil(-std::log10(step) - 1e-9)));
  if (std::abs(v) < step * 1e-6) v = 0;
  return fmt::format("{:.{}f}", v, dec);
}

void range_of(const ChartPanel& p, double& lo, double& hi) {
  lo = INFINITY, hi = -INFINITY;
  for (const auto& s : p.series)
    for (double v : s.y)
      if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  for (const auto& m : p.marks)
    if (!m.vertical) lo = std::min(lo, m.at), hi = std::max(hi, m.at);
  if (!std::isfinite(lo)) lo = 0, hi = 1;
  const double pad = std::max(0.06 * (hi - lo), 1e-6);
  lo -= pad, hi += pad;
}

void draw(Surface& g, const Chart& c) {
  const cv::Scalar black(0, 0, 0), grey(225, 225, 225), dark(90, 90, 90);
  const double left = 82, right = 24, top = c.subtitle.empty() ? 44 : 62, bottom = 56, gap = 18;
  // Legend entries (all panels) in a row under the title.
  std::vector<const ChartSeries*> legend;
  for (const auto& p : c.panels)
    for (const auto& s : p.series)
      if (!s.label.empty()) legend.push_back(&s);
  const double legend_h = legend.empty() ? 0 : 22;
  const double plot_top = top + legend_h, plot_w = c.width - left - right;
  const double plot_h_total = c.height - plot_top - bottom - gap * (c.panels.size() - 1);
  double x0 = INFINITY, x1 = -INFINITY;
  for (const auto& p : c.panels)
    for (const auto& s : p.series)
      for (double v : s.x)
        if (std::isfinite(v)) x0 = std::min(x0, v), x1 = std::max(x1, v);
  if (!std::isfinite(x0)) x0 = 0, x1 = 1;
  if (x1 <= x0) x1 = x0 + 1;
  auto X = [&](double x) { return left + (x - x0) / (x1 - x0) * plot_w; };
  g.text({left, 24}, c.title, 17, black, 0);
  if (!c.subtitle.empty()) g.text({left, 44}, c.subtitle, 13, dark, 0);
  double lx = left;
  for (const auto* s : legend) {
    const double y = top + 10;
    g.line({lx, y - 4}, {lx + 26, y - 4}, s->bgr, std::max(2.0, s->width), s->dashed);
    if (s->dots) g.dot({lx + 13, y - 4}, 2.5, s->bgr);
    g.text({lx + 32, y}, s->label, 13, black, 0);
    lx += 32 + 7.2 * static_cast<double>(s->label.size()) + 26;
  }
  double weights = 0;
  for (const auto& p : c.panels) weights += p.weight;
  double py = plot_top;
  const auto xt = nice_ticks(x0, x1, 10);
  const double xstep = xt.size() > 1 ? xt[1] - xt[0] : 1;
  for (std::size_t k = 0; k < c.panels.size(); ++k) {
    const ChartPanel& p = c.panels[k];
    const double ph = plot_h_total * p.weight / weights;
    double y0 = p.y0, y1 = p.y1;
    if (!p.fixed_y) range_of(p, y0, y1);
    auto Y = [&](double y) { return py + (y1 - y) / (y1 - y0) * ph; };
    const auto yt = nice_ticks(y0, y1, p.weight >= 1 ? 6 : 3);
    const double ystep = yt.size() > 1 ? yt[1] - yt[0] : 1;
    for (double t : yt) {
      if (t < y0 - 1e-12 || t > y1 + 1e-12) continue;
      g.line({left, Y(t)}, {left + plot_w, Y(t)}, grey, 1, false);
      g.text({left - 6, Y(t) + 5}, tick_label(t, ystep), 13, black, 2);
    }
    for (double t : xt) {
      if (t < x0 - 1e-12 || t > x1 + 1e-12) continue;
      g.line({X(t), py}, {X(t), py + ph}, grey, 1, false);
      if (k + 1 == c.panels.size()) g.text({X(t), py + ph + 18}, tick_label(t, xstep), 13, black, 1);
    }
    for (const auto& m : p.marks) {
      if (m.vertical) {
        g.line({X(m.at), py}, {X(m.at), py + ph}, m.bgr, 1.5, true);
        if (!m.label.empty()) g.text({X(m.at) + (X(m.at) > left + 0.7 * plot_w ? -4 : 4), py + ph - 8}, m.label, 12, m.bgr, X(m.at) > left + 0.7 * plot_w ? 2 : 0);
      } else {
        g.line({left, Y(m.at)}, {left + plot_w, Y(m.at)}, m.bgr, 1, true);
        if (!m.label.empty()) g.text({left + plot_w - 4, Y(m.at) - 4}, m.label, 12, m.bgr, 2);
      }
    }
    for (const auto& s : p.series) {
      std::vector<cv::Point2d> pts;
      auto flush = [&] {
        if (pts.size() >= 2) g.polyline(pts, s.bgr, s.width, s.dashed);
        pts.clear();
      };
      for (std::size_t i = 0; i < std::min(s.x.size(), s.y.size()); ++i) {
        if (!std::isfinite(s.y[i]) || !std::isfinite(s.x[i])) {
          flush();
          continue;
        }
        const double y = std::clamp(s.y[i], y0, y1);
        pts.emplace_back(X(s.x[i]), Y(y));
        if (s.dots) g.dot(pts.back(), 1.8, s.bgr);
      }
      flush();
    }
    g.line({left, py}, {left + plot_w, py}, black, 1, false);
    g.line({left, py + ph}, {left + plot_w, py + ph}, black, 1, false);
    g.line({left, py}, {left, py + ph}, black, 1, false);
    g.line({left + plot_w, py}, {left + plot_w, py + ph}, black, 1, false);
    g.text({22, py + ph / 2}, p.ylabel, 13, black, 1, true);
    py += ph + gap;
  }
  g.text({left + plot_w / 2, static_cast<double>(c.height) - 14}, c.xlabel, 14, black, 1);
}

}  // namespace

std::vector<double> nice_ticks(double lo, double hi, int n) {
  if (!(hi > lo) || !std::isfinite(lo) || !std::isfinite(hi)) return {lo};
  // The 1-2-5 step nearest (in ratio) to the range / n.
  const double raw = (hi - lo) / std::max(n, 1);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  double step = mag;
  for (double m : {2.0, 5.0, 10.0})
    if (std::abs(std::log(m * mag / raw)) < std::abs(std::log(step / raw))) step = m * mag;
  std::vector<double> t;
  for (long k = static_cast<long>(std::ceil(lo / step - 1e-9)); k * step <= hi + step * 1e-9; ++k) t.push_back(k * step);
  return t;
}

void write_chart(const std::string& path, const Chart& chart) {
  if (chart.panels.empty()) throw InvalidArgument("plot", "nothing to plot");
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char ch) { return std::tolower(ch); });
  if (ext == ".svg") {
    Svg g(chart.width, chart.height);
    draw(g, chart);
    g.s << "</svg>\n";
    write_text_atomic(path, g.s.str());
    return;
  }
  if (ext != ".png") throw InvalidArgument("plot", "file must end in .png or .svg (got '" + path + "')");
  Png g(chart.width, chart.height);
  draw(g, chart);
  write_image_atomic(path, g.img);
}

}  // namespace mcscan::io
