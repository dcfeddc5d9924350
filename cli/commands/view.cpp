// mcscan view: one frame of an ultrasound sequence as a PNG with pixel and millimetre axes, to
// pick a `segment --seed` (pixels, column,row) and check it (`--seed` draws it).
#include <spdlog/spdlog.h>

#include <cmath>
#include <filesystem>
#include <fmt/format.h>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "../command.h"
#include "mcscan/core/error.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {
namespace {

/// A 1-2-5 step giving about `n` intervals over `range`.
double nice_step(double range, int n) {
  const double raw = range / std::max(n, 1);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0})
    if (m * p >= raw) return m * p;
  return 10 * p;
}

cv::Mat to_bgr8(const cv::Mat& im) {
  cv::Mat g = im;
  if (im.depth() != CV_8U) cv::normalize(im, g, 0, 255, cv::NORM_MINMAX, CV_8U);
  cv::Mat bgr;
  if (g.channels() == 1) cv::cvtColor(g, bgr, cv::COLOR_GRAY2BGR);
  else bgr = g.clone();
  return bgr;
}

}  // namespace

void setup_view(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, out;
    long long frame = -1;
    std::vector<double> seed;
    double scale = 0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "Ultrasound sequence (.mha/.igs.mha/.mhd)")->required()->check(CLI::ExistingFile);
  app.add_option("--frame", o->frame, "Frame index (default: the middle frame)")->check(CLI::NonNegativeNumber);
  app.add_option("--seed", o->seed, "Draw this seed pixel x,y (column,row), as segment --seed takes it")
      ->delimiter(',')
      ->expected(2)
      ->check(CLI::NonNegativeNumber);
  app.add_option("--scale", o->scale, "Zoom factor of the image (default: at least 640 px wide)")->check(CLI::Range(0.1, 16.0));
  app.add_option("--out", o->out, "PNG to write")->required();
  app.footer("Axes: pixels (bottom, left; what --seed takes) and millimetres from the image origin (top, right).");
  app.callback([o, &run] {
    run = [o]() -> int {
      const auto seq = ultrasound::read_sequence(o->sequence);
      if (seq.frames.empty()) throw FileError(o->sequence, "has no frames");
      const std::size_t k = o->frame < 0 ? seq.frames.size() / 2 : static_cast<std::size_t>(o->frame);
      if (k >= seq.frames.size())
        throw InvalidArgument("--frame", fmt::format("{} is beyond the last frame ({})", k, seq.frames.size() - 1));
      const cv::Mat src = to_bgr8(seq.frames[k].image);
      const double s = o->scale > 0 ? o->scale : std::max(1.0, std::ceil(640.0 / src.cols));
      cv::Mat im;
      cv::resize(src, im, cv::Size(), s, s, s >= 1 ? cv::INTER_NEAREST : cv::INTER_AREA);
      const int L = 62, R = 62, T = 64, B = 58;
      cv::Mat canvas(im.rows + T + B, im.cols + L + R, CV_8UC3, cv::Scalar(255, 255, 255));
      im.copyTo(canvas(cv::Rect(L, T, im.cols, im.rows)));
      const auto font = cv::FONT_HERSHEY_SIMPLEX;
      const cv::Scalar black(0, 0, 0), grid(0, 200, 255), blue(160, 60, 0);
      auto X = [&](double px) { return L + static_cast<int>(std::lround((px + 0.5) * s)); };
      auto Y = [&](double px) { return T + static_cast<int>(std::lround((px + 0.5) * s)); };
      auto text = [&](const std::string& t, cv::Point p, double size, const cv::Scalar& c, int align) {
        int base = 0;
        const cv::Size sz = cv::getTextSize(t, font, size, 1, &base);
        if (align == 1) p.x -= sz.width / 2;
        if (align == 2) p.x -= sz.width;
        cv::putText(canvas, t, p, font, size, c, 1, cv::LINE_AA);
      };
      // Pixel axes (bottom, left) with a faint grid: the coordinates --seed takes.
      const double sp = nice_step(std::max(src.cols, src.rows), 8);
      for (double v = 0; v < src.cols; v += sp) {
        cv::line(canvas, {X(v), T}, {X(v), T + im.rows}, grid, 1);
        cv::line(canvas, {X(v), T + im.rows}, {X(v), T + im.rows + 5}, black, 1);
        text(fmt::format("{:g}", v), {X(v), T + im.rows + 20}, 0.42, black, 1);
      }
      for (double v = 0; v < src.rows; v += sp) {
        cv::line(canvas, {L, Y(v)}, {L + im.cols, Y(v)}, grid, 1);
        cv::line(canvas, {L - 5, Y(v)}, {L, Y(v)}, black, 1);
        text(fmt::format("{:g}", v), {L - 8, Y(v) + 5}, 0.42, black, 2);
      }
      text("x (px, column)", {L + im.cols / 2, T + im.rows + 44}, 0.5, black, 1);
      text("y (px, row)", {4, T - 28}, 0.45, black, 0);  // above the mm ticks, clear of them
      // Millimetre axes (top, right) from the sequence's pixel spacing.
      const double sx = seq.spacing_mm.x(), sy = seq.spacing_mm.y();
      const double smm = nice_step(std::max(src.cols * sx, src.rows * sy), 8);
      for (double mm = 0; mm <= src.cols * sx; mm += smm) {
        const int x = X(mm / sx - 0.5);
        cv::line(canvas, {x, T - 5}, {x, T}, blue, 1);
        text(fmt::format("{:g}", mm), {x, T - 9}, 0.42, blue, 1);
      }
      for (double mm = 0; mm <= src.rows * sy; mm += smm) {
        const int y = Y(mm / sy - 0.5);
        cv::line(canvas, {L + im.cols, y}, {L + im.cols + 5, y}, blue, 1);
        text(fmt::format("{:g}", mm), {L + im.cols + 8, y + 5}, 0.42, blue, 0);
      }
      text("mm", {L + im.cols + 8, T - 28}, 0.45, blue, 0);
      cv::rectangle(canvas, {L - 1, T - 1}, {L + im.cols, T + im.rows}, black, 1);
      const double t = seq.frames[k].timestamp_s;
      // The title: the file's name (not its folders), shrunk to fit the picture's width.
      const std::string title = fmt::format("{}  frame {} of {}{}  ({}x{} px, {:.3g} x {:.3g} mm/px)",
                                            std::filesystem::path(o->sequence).filename().string(), k, seq.frames.size(),
                                            std::isfinite(t) ? fmt::format(", t = {:.2f} s", t) : std::string(), src.cols,
                                            src.rows, sx, sy);
      double tsize = 0.45;
      for (int base = 0; tsize > 0.25 && cv::getTextSize(title, font, tsize, 1, &base).width > canvas.cols - 8;) tsize -= 0.02;
      text(title, {4, 20}, tsize, black, 0);
      if (!o->seed.empty()) {
        const cv::Point c(X(o->seed[0]), Y(o->seed[1]));
        cv::drawMarker(canvas, c, cv::Scalar(0, 0, 255), cv::MARKER_CROSS, 24, 2, cv::LINE_AA);
        text(fmt::format("seed {:g},{:g}", o->seed[0], o->seed[1]), c + cv::Point(14, -10), 0.5, cv::Scalar(0, 0, 255), 0);
        if (o->seed[0] >= src.cols || o->seed[1] >= src.rows)
          spdlog::warn("--seed {:g},{:g} is outside the {}x{} image", o->seed[0], o->seed[1], src.cols, src.rows);
      }
      bool ok = false;
      try {
        ok = cv::imwrite(o->out, canvas);
      } catch (const cv::Exception& e) {
        throw FileError(o->out, std::string("cannot write: ") + e.what());
      }
      if (!ok) throw FileError(o->out, "cannot write the image (.png or .jpg)");
      std::printf("frame %zu of %zu (%dx%d px, %.3g x %.3g mm/px) -> %s\n", k, seq.frames.size(), src.cols, src.rows, sx,
                  sy, o->out.c_str());
      return 0;
    };
  });
}

}  // namespace mcscan::cli
