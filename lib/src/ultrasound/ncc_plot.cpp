// NCC curves as in the paper's Fig. 4: PNG drawn with OpenCV, or SVG written by hand.
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include "mcscan/io/media.h"
#include "mcscan/core/error.h"
#include "mcscan/ultrasound/ncc.h"

namespace mcscan::ultrasound {
namespace {

constexpr int kW = 960, kH = 480, kLeft = 70, kRight = 20, kTop = 40, kBottom = 55;
const cv::Scalar kColours[] = {{200, 90, 20}, {40, 40, 220}, {40, 160, 40}, {160, 40, 160}, {0, 140, 220}};

bool ends_with(const std::string& s, const std::string& suf) {
  return s.size() >= suf.size() && s.compare(s.size() - suf.size(), suf.size(), suf) == 0;
}

std::string hex(const cv::Scalar& bgr) {
  char b[8];
  std::snprintf(b, sizeof b, "#%02x%02x%02x", static_cast<int>(bgr[2]), static_cast<int>(bgr[1]), static_cast<int>(bgr[0]));
  return b;
}

std::string esc(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '<') o += "&lt;";
    else if (c == '>') o += "&gt;";
    else if (c == '&') o += "&amp;";
    else o += c;
  }
  return o;
}

std::string fmt(double v, int prec = 3) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(prec);
  s << v;
  return s.str();
}

}  // namespace

void plot_ncc(const std::string& path, const std::vector<NccCurve>& curves, const std::string& title) {
  if (curves.empty()) throw InvalidArgument("curves", "nothing to plot");
  std::size_t n = 0;
  for (const auto& c : curves) n = std::max(n, c.ncc.size());
  const double xmax = std::max<double>(1.0, static_cast<double>(n) - 1);
  const double pw = kW - kLeft - kRight, ph = kH - kTop - kBottom;
  auto X = [&](double i) { return kLeft + pw * i / xmax; };
  auto Y = [&](double v) { return kTop + ph * (1.0 - std::clamp(v, 0.0, 1.0)); };
  // x ticks: about 10
  const double raw_step = xmax / 10;
  const double mag = std::pow(10.0, std::floor(std::log10(std::max(raw_step, 1.0))));
  double step = mag;
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * mag >= raw_step) {
      step = m * mag;
      break;
    }

  if (ends_with(path, ".svg")) {
    std::ostringstream s;
    s << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << kW << "\" height=\"" << kH << "\" font-family=\"sans-serif\" font-size=\"13\">\n";
    s << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n";
    for (int k = 0; k <= 10; ++k) {
      const double y = Y(k / 10.0);
      s << "<line x1=\"" << kLeft << "\" x2=\"" << kLeft + pw << "\" y1=\"" << y << "\" y2=\"" << y
        << "\" stroke=\"#dddddd\"/>\n";
      s << "<text x=\"" << kLeft - 8 << "\" y=\"" << y + 4 << "\" text-anchor=\"end\">" << fmt(k / 10.0, 1) << "</text>\n";
    }
    for (double i = 0; i <= xmax + 1e-9; i += step)
      s << "<text x=\"" << X(i) << "\" y=\"" << kTop + ph + 18 << "\" text-anchor=\"middle\">" << static_cast<long>(i) << "</text>\n";
    s << "<rect x=\"" << kLeft << "\" y=\"" << kTop << "\" width=\"" << pw << "\" height=\"" << ph
      << "\" fill=\"none\" stroke=\"black\"/>\n";
    s << "<text x=\"" << kLeft + pw / 2 << "\" y=\"" << kH - 12 << "\" text-anchor=\"middle\">frame</text>\n";
    s << "<text x=\"18\" y=\"" << kTop + ph / 2 << "\" text-anchor=\"middle\" transform=\"rotate(-90 18 " << kTop + ph / 2 << ")\">NCC</text>\n";
    if (!title.empty()) s << "<text x=\"" << kW / 2 << "\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">" << esc(title) << "</text>\n";
    for (std::size_t c = 0; c < curves.size(); ++c) {
      const std::string col = hex(kColours[c % 5]);
      s << "<polyline fill=\"none\" stroke=\"" << col << "\" stroke-width=\"1.5\" points=\"";
      bool first = true;
      for (std::size_t i = 0; i < curves[c].ncc.size(); ++i) {
        const double v = curves[c].ncc[i];
        if (!std::isfinite(v)) continue;
        s << (first ? "" : " ") << X(static_cast<double>(i)) << "," << Y(v);
        first = false;
      }
      s << "\"/>\n";
      const double ly = kTop + ph - 12 - 18.0 * (curves.size() - 1 - c);
      const auto sm = summarize(curves[c].ncc);
      s << "<line x1=\"" << kLeft + pw - 260 << "\" x2=\"" << kLeft + pw - 235 << "\" y1=\"" << ly - 4 << "\" y2=\"" << ly - 4
        << "\" stroke=\"" << col << "\" stroke-width=\"2\"/>\n";
      s << "<text x=\"" << kLeft + pw - 228 << "\" y=\"" << ly << "\">" << esc(curves[c].label) << " (mean " << fmt(sm.mean) << ")</text>\n";
    }
    s << "</svg>\n";
    std::ofstream out(path);
    if (!out) throw FileError(path, "cannot write");
    out << s.str();
    if (!out) throw FileError(path, "write failed");
    return;
  }
  if (!ends_with(path, ".png")) throw InvalidArgument("plot", "'" + path + "': expected a .png or .svg file name");
  cv::Mat img(kH, kW, CV_8UC3, cv::Scalar(255, 255, 255));
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  for (int k = 0; k <= 10; ++k) {
    const int y = static_cast<int>(std::lround(Y(k / 10.0)));
    cv::line(img, {kLeft, y}, {kLeft + static_cast<int>(pw), y}, cv::Scalar(221, 221, 221), 1);
    cv::putText(img, fmt(k / 10.0, 1), {kLeft - 38, y + 5}, font, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  for (double i = 0; i <= xmax + 1e-9; i += step) {
    const std::string t = std::to_string(static_cast<long>(i));
    cv::putText(img, t, {static_cast<int>(X(i)) - 4 * static_cast<int>(t.size()), kTop + static_cast<int>(ph) + 20}, font, 0.45,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  cv::rectangle(img, cv::Rect(kLeft, kTop, static_cast<int>(pw), static_cast<int>(ph)), cv::Scalar(0, 0, 0), 1);
  cv::putText(img, "frame", {kLeft + static_cast<int>(pw) / 2 - 20, kH - 10}, font, 0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::putText(img, "NCC", {8, kTop - 12}, font, 0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  if (!title.empty()) cv::putText(img, title, {kLeft + 60, 26}, font, 0.6, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  for (std::size_t c = 0; c < curves.size(); ++c) {
    std::vector<cv::Point> pts;
    auto flush = [&] {
      if (pts.size() >= 2) cv::polylines(img, pts, false, kColours[c % 5], 2, cv::LINE_AA);
      else if (pts.size() == 1) cv::circle(img, pts[0], 2, kColours[c % 5], cv::FILLED);
      pts.clear();
    };
    for (std::size_t i = 0; i < curves[c].ncc.size(); ++i) {
      const double v = curves[c].ncc[i];
      if (!std::isfinite(v)) {
        flush();
        continue;
      }
      pts.emplace_back(static_cast<int>(std::lround(X(static_cast<double>(i)))), static_cast<int>(std::lround(Y(v))));
    }
    flush();
    const int ly = kTop + static_cast<int>(ph) - 12 - 20 * static_cast<int>(curves.size() - 1 - c);
    const auto sm = summarize(curves[c].ncc);
    cv::line(img, {kLeft + static_cast<int>(pw) - 300, ly - 5}, {kLeft + static_cast<int>(pw) - 270, ly - 5}, kColours[c % 5], 2);
    cv::putText(img, curves[c].label + " (mean " + fmt(sm.mean) + ")", {kLeft + static_cast<int>(pw) - 262, ly}, font, 0.45,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  try {
    if (!io::write_image(path, img)) throw FileError(path, "cannot write PNG");
  } catch (const cv::Exception& e) {
    throw FileError(path, std::string("cannot write PNG: ") + e.what());
  }
}

}  // namespace mcscan::ultrasound
