// Segmenters: automatic baseline (speckle filter, Otsu, morphology, seeded component) and masks.
#include "mcscan/reconstruction/segmentation.h"

#include <spdlog/fmt/fmt.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>

#include "mcscan/core/error.h"

namespace mcscan::reconstruction {
namespace {

cv::Mat to_gray8(const cv::Mat& image) {
  if (image.empty()) throw InvalidArgument("image", "is empty");
  cv::Mat g = image;
  if (g.channels() == 3) cv::cvtColor(g, g, cv::COLOR_BGR2GRAY);
  else if (g.channels() == 4) cv::cvtColor(g, g, cv::COLOR_BGRA2GRAY);
  else if (g.channels() != 1) throw InvalidArgument("image", "has " + std::to_string(g.channels()) + " channels");
  if (g.depth() != CV_8U) {
    cv::Mat out;
    cv::normalize(g, out, 0, 255, cv::NORM_MINMAX, CV_8U);
    return out;
  }
  return g;
}

/// Otsu's threshold over the pixels where mask != 0.
double otsu(const cv::Mat& gray, const cv::Mat& mask) {
  double hist[256] = {0};
  double n = 0;
  for (int y = 0; y < gray.rows; ++y) {
    const uchar* g = gray.ptr<uchar>(y);
    const uchar* m = mask.ptr<uchar>(y);
    for (int x = 0; x < gray.cols; ++x)
      if (m[x]) hist[g[x]] += 1, n += 1;
  }
  if (n == 0) return 128;
  double sum = 0;
  for (int i = 0; i < 256; ++i) sum += i * hist[i];
  double w0 = 0, sum0 = 0, best = -1, t = 0;
  for (int i = 0; i < 256; ++i) {
    w0 += hist[i];
    if (w0 == 0 || w0 == n) continue;
    sum0 += i * hist[i];
    const double m0 = sum0 / w0, m1 = (sum - sum0) / (n - w0);
    const double between = w0 * (n - w0) * (m0 - m1) * (m0 - m1);
    if (between > best) best = between, t = i;
  }
  return t;
}

/// Speckle grain size: the largest lag (px, along rows or columns) at which the autocorrelation
/// of the high-passed image over `mask` is still above one half.
int speckle_half_width(const cv::Mat& g, const cv::Mat& mask) {
  cv::Mat f, background;
  g.convertTo(f, CV_32F);
  cv::GaussianBlur(f, background, cv::Size(), 12.0);  // remove anatomy-scale structure
  f -= background;
  cv::Scalar mu, sd;
  cv::meanStdDev(f, mu, sd, mask);
  if (sd[0] <= 0) return 1;
  f -= mu[0];
  const double var = sd[0] * sd[0];
  int best = 1;
  for (int axis = 0; axis < 2; ++axis)
    for (int lag = 1; lag <= 30; ++lag) {
      const cv::Rect a = axis == 0 ? cv::Rect(0, 0, f.cols - lag, f.rows) : cv::Rect(0, 0, f.cols, f.rows - lag);
      const cv::Rect b = axis == 0 ? cv::Rect(lag, 0, f.cols - lag, f.rows) : cv::Rect(0, lag, f.cols, f.rows - lag);
      if (a.width <= 0 || a.height <= 0) break;
      cv::Mat both = mask(a) & mask(b);
      const double n = cv::countNonZero(both);
      if (n < 100) break;
      cv::Mat prod = f(a).mul(f(b));
      const double corr = cv::sum(prod.setTo(0, ~both))[0] / n / var;
      if (corr < 0.5) break;
      best = std::max(best, lag);
    }
  return best;
}

cv::Mat disk(int r) { return cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)); }

}  // namespace

std::vector<Eigen::Vector2d> outer_contour(const cv::Mat& mask_in, double simplify_px) {
  cv::Mat mask = mask_in != 0;
  std::vector<std::vector<cv::Point>> cs;
  cv::findContours(mask, cs, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  if (cs.empty()) return {};
  const auto largest = std::max_element(cs.begin(), cs.end(), [](const auto& a, const auto& b) {
    return cv::contourArea(a) < cv::contourArea(b);
  });
  std::vector<cv::Point> poly;
  if (simplify_px > 0) cv::approxPolyDP(*largest, poly, simplify_px, true);
  else poly = *largest;
  std::vector<Eigen::Vector2d> out;
  out.reserve(poly.size());
  for (const auto& p : poly) out.emplace_back(p.x, p.y);
  return out;
}

void AutoSegmentOptions::validate() const {
  if (seed_px && !seed_px->allFinite()) throw InvalidArgument("seed_px", "is not finite");
  if (median_px != 0 && (median_px < 1 || median_px % 2 == 0 || median_px > 31))
    throw InvalidArgument("median_px", "must be 0 (automatic) or odd in [1, 31], got " + std::to_string(median_px));
  if (!(smooth_sigma_px >= 0)) throw InvalidArgument("smooth_sigma_px", "must be >= 0");
  if (open_px < 0 || open_px > 50) throw InvalidArgument("open_px", "must be in [0, 50]");
  if (close_px < 0 || close_px > 50) throw InvalidArgument("close_px", "must be in [0, 50]");
  if (!(min_area_px >= 3)) throw InvalidArgument("min_area_px", "must be >= 3");
  if (!(max_area_fraction > 0 && max_area_fraction <= 1)) throw InvalidArgument("max_area_fraction", "must be in (0, 1]");
  if (!(max_seed_distance_px >= 0)) throw InvalidArgument("max_seed_distance_px", "must be >= 0");
  if (!(simplify_px >= 0)) throw InvalidArgument("simplify_px", "must be >= 0");
  if (!(max_growth >= 1.0)) throw InvalidArgument("max_growth", "must be >= 1");
  if (track_margin_px < 0 || track_margin_px > 200) throw InvalidArgument("track_margin_px", "must be in [0, 200]");
  if (!(min_contrast >= 0)) throw InvalidArgument("min_contrast", "must be >= 0");
  if (!(min_cnr >= 0)) throw InvalidArgument("min_cnr", "must be >= 0");
}

AutoSegmenter::AutoSegmenter(AutoSegmentOptions opt) : opt_(std::move(opt)) { opt_.validate(); }

FrameContour AutoSegmenter::segment(const cv::Mat& image, std::size_t frame) {
  FrameContour out;
  out.frame = frame;
  const cv::Mat gray = to_gray8(image);
  region_ = cv::Mat::zeros(gray.size(), CV_8U);
  Eigen::Vector2d seed = seed_ ? *seed_ : opt_.seed_px ? *opt_.seed_px : Eigen::Vector2d(gray.cols / 2.0, gray.rows / 2.0);
  if (!(seed.x() >= 0 && seed.y() >= 0 && seed.x() < gray.cols && seed.y() < gray.rows))
    throw InvalidArgument("seed_px", fmt::format("({:.1f}, {:.1f}) is outside the {}x{} image", seed.x(), seed.y(),
                                                 gray.cols, gray.rows));
  // Speckle reduction.
  // Imaged area: outside a curvilinear fan the pixels are exactly 0.
  cv::Mat imaged = gray > 0;
  cv::morphologyEx(imaged, imaged, cv::MORPH_CLOSE, disk(3));
  if (std::size_t(cv::countNonZero(imaged)) < gray.total() / 20) imaged.setTo(255);
  int median = opt_.median_px;
  if (median == 0) {  // automatic: about 2.5 speckle grains (its autocorrelation half width)
    if (!auto_median_) auto_median_ = std::clamp(2 * int(std::lround(1.25 * speckle_half_width(gray, imaged))) + 1, 3, 25);
    median = *auto_median_;
  }
  cv::Mat f;
  cv::medianBlur(gray, f, median);
  if (opt_.smooth_sigma_px > 0) cv::GaussianBlur(f, f, cv::Size(), opt_.smooth_sigma_px);
  const cv::Point sp(int(seed.x()), int(seed.y()));
  // The seed's level over a neighbourhood larger than a speckle grain decides the polarity.
  const cv::Rect win = cv::Rect(sp.x - 10, sp.y - 10, 21, 21) & cv::Rect(0, 0, f.cols, f.rows);
  const double seed_level = cv::mean(f(win))[0];
  double t = 0.0;
  bool bright = true;
  std::string where;
  // Threshold, morphology, the component at (or nearest) the seed, holes filled.
  auto grow = [&](double offset) -> bool {
    cv::Mat bin = bright ? f > t + offset : f < t - offset;
    bin &= imaged;
    bin &= window_;
    if (opt_.open_px > 0) cv::morphologyEx(bin, bin, cv::MORPH_OPEN, disk(opt_.open_px));
    if (opt_.close_px > 0) cv::morphologyEx(bin, bin, cv::MORPH_CLOSE, disk(opt_.close_px));
    if (opt_.track && !prev_region_.empty() && opt_.track_margin_px > 0) {
      // The previous frame's region, grown by the margin, bounds this one (neighbouring slices).
      cv::Mat allowed;
      cv::dilate(prev_region_, allowed, disk(opt_.track_margin_px));
      bin &= allowed;
      cv::morphologyEx(bin, bin, cv::MORPH_OPEN, disk(std::max(2, opt_.open_px + 1)));
    }
    cv::Mat labels, stats, centroids;
    const int n = cv::connectedComponentsWithStats(bin, labels, stats, centroids, 8, CV_32S);
    int pick = labels.at<int>(sp);
    if (pick == 0) {  // the nearest large enough component within reach
      std::vector<double> best(std::size_t(n), 1e300);
      for (int y = 0; y < labels.rows; ++y) {
        const int* l = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x)
          if (l[x]) best[std::size_t(l[x])] = std::min(best[std::size_t(l[x])], std::hypot(x - seed.x(), y - seed.y()));
      }
      double d = opt_.max_seed_distance_px;
      for (int k = 1; k < n; ++k)
        if (stats.at<int>(k, cv::CC_STAT_AREA) >= opt_.min_area_px && best[std::size_t(k)] <= d)
          d = best[std::size_t(k)], pick = k;
    }
    region_.setTo(0);
    if (pick == 0) return false;
    std::vector<std::vector<cv::Point>> cs;
    cv::findContours(cv::Mat(labels == pick), cs, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
    cv::drawContours(region_, cs, -1, cv::Scalar(255), cv::FILLED);
    return true;
  };
  // Contrast with the tissue around the region: noise or an empty (uncoupled) frame has none.
  std::string contrast_msg;
  auto contrast_ok = [&](std::string* why) {
    cv::Mat ring;
    cv::dilate(region_, ring, disk(8));
    ring &= ~region_;
    ring &= imaged;
    if (cv::countNonZero(ring) == 0 || cv::countNonZero(region_) == 0) {
      *why = "no surroundings";
      return false;
    }
    cv::Scalar mi, si, mo, so;
    cv::meanStdDev(f, mi, si, region_);
    cv::meanStdDev(f, mo, so, ring);
    const double contrast = std::abs(mi[0] - mo[0]);
    const double cnr = contrast / std::max(1e-9, std::sqrt(0.5 * (si[0] * si[0] + so[0] * so[0])));
    *why = fmt::format("mean {:.1f} vs {:.1f}, CNR {:.2f}", mi[0], mo[0], cnr);
    return contrast >= opt_.min_contrast && cnr >= opt_.min_cnr;
  };
  // Local Otsu: windows of growing size centred on the seed; the first whose component at the
  // seed closes inside the window (does not run into a window edge inside the image) is taken.
  // Local thresholds cope with depth-dependent brightness and dark uncoupled columns.
  const cv::Rect full(0, 0, f.cols, f.rows);
  double offset = 0.0;
  int raised = 0;
  const int sizes[] = {128, 192, 288, 432, 648, 0};
  for (int w : sizes) {
    const cv::Rect roi = w > 0 ? cv::Rect(sp.x - w / 2, sp.y - w / 2, w, w) & full : full;
    window_ = cv::Mat::zeros(f.size(), CV_8U);
    window_(roi).setTo(255);
    const cv::Mat population = imaged & window_;
    if (cv::countNonZero(population) < 4 * opt_.min_area_px) continue;
    t = otsu(f, population);
    bright = opt_.polarity == AutoSegmentOptions::Polarity::bright ||
             (opt_.polarity == AutoSegmentOptions::Polarity::automatic &&
              (opt_.track && prev_bright_ ? *prev_bright_ : seed_level > t));
    where = fmt::format("seed ({:.0f}, {:.0f}), {} threshold {:.0f} in a {}x{} window", seed.x(), seed.y(),
                        bright ? "bright" : "dark", t, roi.width, roi.height);
    offset = opt_.threshold_offset;
    raised = 0;
    if (!grow(offset)) continue;
    // Tracking: a region that suddenly grows has leaked into neighbouring tissue through a
    // bridge; raise the threshold until it is back within max_growth of the previous region.
    if (opt_.track && prev_area_ > 0)
      while (cv::countNonZero(region_) > opt_.max_growth * prev_area_ && raised < 15) {
        offset += 3.0;
        ++raised;
        if (!grow(offset)) break;
      }
    if (roi == full) break;
    // Does the region reach an edge of the window that lies inside the image?
    const cv::Rect bb = cv::boundingRect(region_);
    const bool open_edge = (bb.x <= roi.x && roi.x > 0) || (bb.y <= roi.y && roi.y > 0) ||
                           (bb.br().x >= roi.br().x && roi.br().x < f.cols) ||
                           (bb.br().y >= roi.br().y && roi.br().y < f.rows);
    if (cv::countNonZero(region_) >= opt_.min_area_px && !open_edge && contrast_ok(&contrast_msg)) break;
  }
  if (where.empty() || cv::countNonZero(region_) == 0) {
    out.message = "no inclusion at or near the " +
                  (where.empty() ? fmt::format("seed ({:.0f}, {:.0f})", seed.x(), seed.y()) : where);
    region_.setTo(0);
    return out;
  }
  if (cv::countNonZero(region_) == 0) {
    out.message = "the region vanished while limiting its growth (" + where + ")";
    return out;
  }
  const double area = cv::countNonZero(region_);
  if (area < opt_.min_area_px) {
    out.message = fmt::format("region of {:.0f} px is below min_area_px ({})", area, where);
    return out;
  }
  if (area > opt_.max_area_fraction * double(gray.total())) {
    out.message = fmt::format("region of {:.0f} px leaks into the background ({})", area, where);
    return out;
  }
  if (!contrast_ok(&contrast_msg)) {
    out.message = fmt::format("region of {:.0f} px has too little contrast with its surroundings ({}; {})", area,
                              contrast_msg, where);
    region_.setTo(0);
    return out;
  }
  // Outer contour; a simplified outline can touch itself at narrow necks: retry on a smoothed
  // region, then unsimplified.
  std::string invalid;
  for (int attempt = 0; attempt < 3; ++attempt) {
    cv::Mat r = region_;
    if (attempt == 1) cv::morphologyEx(region_, r, cv::MORPH_OPEN, disk(2));
    out.points_px = outer_contour(r, attempt == 2 ? 0.0 : opt_.simplify_px);
    try {
      validate_contour_px(out.points_px, "frame " + std::to_string(frame));
      invalid.clear();
      break;
    } catch (const InvalidArgument& e) {
      invalid = e.what();
    }
  }
  if (!invalid.empty()) {
    out.points_px.clear();
    out.message = invalid;
    return out;
  }
  out.found = true;
  prev_area_ = area;
  prev_region_ = region_.clone();
  prev_bright_ = bright;
  out.message = fmt::format("{:.0f} px ({}{})", area, where,
                            raised ? fmt::format(", raised by {:.0f} to stop a leak", offset - opt_.threshold_offset) : "");
  if (median != opt_.median_px) out.message += fmt::format(", median {} px", median);
  if (opt_.track) {  // deepest interior point: robust for concave regions
    cv::Mat dist;
    cv::distanceTransform(region_, dist, cv::DIST_L2, 3);
    cv::Point best;
    cv::minMaxLoc(dist, nullptr, nullptr, nullptr, &best);
    seed_ = Eigen::Vector2d(best.x, best.y);
  }
  return out;
}

MaskSegmenter::MaskSegmenter(const std::string& folder, int label) : folder_(folder), label_(label) {
  namespace fs = std::filesystem;
  if (!fs::is_directory(folder)) throw FileError(folder, "is not a folder of label masks");
  if (label < 0 || label > 65535) throw InvalidArgument("label", "must be in [0, 65535]");
  static const std::regex last_number("([0-9]+)[^0-9]*$");
  for (const auto& e : fs::directory_iterator(folder)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    if (!e.is_regular_file() || ext != ".png") continue;
    std::smatch m;
    const std::string stem = e.path().stem().string();
    if (!std::regex_search(stem, m, last_number))
      throw FileError(e.path().string(), "mask file name has no frame number (e.g. mask_0007.png)");
    const std::size_t frame = std::stoul(m[1].str());
    for (const auto& [f, p] : files_)
      if (f == frame) throw FileError(e.path().string(), "a second mask for frame " + std::to_string(frame) + " (" + p + ")");
    files_.emplace_back(frame, e.path().string());
  }
  if (files_.empty()) throw FileError(folder, "no .png label masks in the folder");
  std::sort(files_.begin(), files_.end());
}

FrameContour MaskSegmenter::segment(const cv::Mat& image, std::size_t frame) {
  FrameContour out;
  out.frame = frame;
  const auto it = std::find_if(files_.begin(), files_.end(), [&](const auto& f) { return f.first == frame; });
  if (it == files_.end()) {
    out.message = "no mask for this frame";
    return out;
  }
  const cv::Mat mask = cv::imread(it->second, cv::IMREAD_UNCHANGED);
  if (mask.empty()) throw FileError(it->second, "cannot read the mask image");
  if (mask.channels() != 1) throw FileError(it->second, "a label mask must have one channel");
  if (!image.empty() && mask.size() != image.size())
    throw FileError(it->second, fmt::format("mask is {}x{} but the frame is {}x{}", mask.cols, mask.rows, image.cols,
                                            image.rows));
  cv::Mat inside;
  if (label_ == 0) inside = mask != 0;
  else inside = mask == label_;
  if (cv::countNonZero(inside) == 0) {
    out.message = "the mask is empty" + (label_ ? " for label " + std::to_string(label_) : std::string());
    return out;
  }
  out.points_px = outer_contour(inside, 0.5);
  try {
    validate_contour_px(out.points_px, it->second);
  } catch (const InvalidArgument& e) {
    out.points_px.clear();
    out.message = e.what();
    return out;
  }
  out.found = true;
  out.message = it->second;
  return out;
}

Contours segment_frames(const std::vector<cv::Mat>& images, Segmenter& segmenter, const ProgressFn& progress) {
  Contours c;
  c.method = segmenter.name();
  if (!images.empty()) c.width = images.front().cols, c.height = images.front().rows;
  for (std::size_t i = 0; i < images.size(); ++i) {
    c.frames.push_back(segmenter.segment(images[i], i));
    report(progress, i + 1, images.size());
  }
  return c;
}

}  // namespace mcscan::reconstruction
