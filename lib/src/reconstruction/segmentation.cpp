// Segmenters: automatic baseline (speckle filter, Otsu, morphology, seeded component), masks, and the
// sweep-level active ellipse (segment_sweep) with its scoring against reference contours.
#include "mcscan/reconstruction/segmentation.h"

#include <spdlog/fmt/fmt.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <opencv2/core/optim.hpp>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>
#include <optional>
#include <regex>

#include "mcscan/core/error.h"
#include "mcscan/io/media.h"
#include "polar_contour.h"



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
  if (!(sweep_scale >= 0.1 && sweep_scale <= 1)) throw InvalidArgument("sweep_scale", "must be in [0.1, 1]");
  if (!(sweep_max_shift_px >= 1 && sweep_max_shift_px <= 200)) throw InvalidArgument("sweep_max_shift_px", "must be in [1, 200]");
  if (!(sweep_max_area_change > 1)) throw InvalidArgument("sweep_max_area_change", "must be > 1");
  if (!(sweep_min_area_px >= 3)) throw InvalidArgument("sweep_min_area_px", "must be >= 3");
  if (!(sweep_min_cnr >= 0)) throw InvalidArgument("sweep_min_cnr", "must be >= 0");
  if (!(sweep_min_evidence >= 0)) throw InvalidArgument("sweep_min_evidence", "must be >= 0");
  if (sweep_max_lost_frames < 0) throw InvalidArgument("sweep_max_lost_frames", "must be >= 0");
  if (sweep_seed_search_frames < 0) throw InvalidArgument("sweep_seed_search_frames", "must be >= 0");
  if (!(sweep_free_boundary_gain >= 1)) throw InvalidArgument("sweep_free_boundary_gain", "must be >= 1");
  if (!(sweep_region_gain >= 0)) throw InvalidArgument("sweep_region_gain", "must be >= 0");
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
  const cv::Mat mask = io::load_image(it->second, cv::IMREAD_UNCHANGED);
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

// ---------------------------------------------------------------------------------------------
// Sweep-level segmentation: an active ellipse tracked from the seed frame toward both ends.
namespace mcscan::reconstruction {
namespace {

cv::Mat filled_polygon(const std::vector<Eigen::Vector2d>& pts, cv::Size size) {
  cv::Mat m = cv::Mat::zeros(size, CV_8U);
  if (pts.size() < 3) return m;
  std::vector<cv::Point> poly;
  poly.reserve(pts.size());
  for (const auto& p : pts) poly.emplace_back(int(std::lround(p.x())), int(std::lround(p.y())));
  cv::fillPoly(m, std::vector<std::vector<cv::Point>>{poly}, cv::Scalar(255));
  return m;
}

/// The mask with its enclosed holes (zeros not connected to the border) set.
cv::Mat fill_holes(const cv::Mat& mask) {
  cv::Mat padded;
  cv::copyMakeBorder(mask, padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::floodFill(padded, cv::Point(0, 0), cv::Scalar(128));
  return padded(cv::Rect(1, 1, mask.cols, mask.rows)) != 128;
}

/// 255 where a pixel lies between the first and the last set pixel of its row and of its column.
cv::Mat span_fill(const cv::Mat& m) {
  cv::Mat rows = cv::Mat::zeros(m.size(), CV_8U), cols = cv::Mat::zeros(m.size(), CV_8U);
  std::vector<int> top(std::size_t(m.cols), -1), bottom(std::size_t(m.cols), -1);
  for (int y = 0; y < m.rows; ++y) {
    const uchar* p = m.ptr<uchar>(y);
    int first = -1, last = -1;
    for (int x = 0; x < m.cols; ++x)
      if (p[x]) {
        if (first < 0) first = x;
        last = x;
        if (top[std::size_t(x)] < 0) top[std::size_t(x)] = y;
        bottom[std::size_t(x)] = y;
      }
    if (first >= 0) rows.row(y).colRange(first, last + 1).setTo(255);
  }
  for (int x = 0; x < m.cols; ++x)
    if (top[std::size_t(x)] >= 0) cols.col(x).rowRange(top[std::size_t(x)], bottom[std::size_t(x)] + 1).setTo(255);
  return rows & cols;
}

/// One frame at the working scale.
struct WorkFrame {
  cv::Mat s;       // speckle-reduced (median + Gaussian), CV_32F
  cv::Mat imaged;  // 255 where the probe receives echo (not an uncoupled, black area)
  cv::Mat imaged_cum;  // CV_32S, cols + 1: per row, the count of imaged pixels left of x
  double imaged_fraction = 0;
};

WorkFrame prepare(const cv::Mat& image, double scale, int median, double sigma) {
  const cv::Mat gray = to_gray8(image);
  cv::Mat small;
  if (scale < 1) cv::resize(gray, small, cv::Size(), scale, scale, cv::INTER_AREA);
  else small = gray;
  WorkFrame w;
  cv::Mat med;
  cv::medianBlur(small, med, median);
  med.convertTo(w.s, CV_32F);
  if (sigma > 0) cv::GaussianBlur(w.s, w.s, cv::Size(), sigma);
  // Imaged: a local mean above the electronic noise floor (a few grey levels); enclosed
  // (anechoic) areas count as imaged.
  cv::Mat local;
  const int k = std::max(3, int(std::lround(16 * scale)) | 1);
  cv::blur(small, local, cv::Size(k, k));
  // An anechoic area between echoes both along its row and along its column is imaged too (the dark fluid
  // around a gland inside a sector's fan); a column or a side band without echo is not.
  w.imaged = fill_holes(local > 10) | span_fill(local > 10);
  cv::erode(w.imaged, w.imaged, disk(std::max(1, int(std::lround(8 * scale)))));  // the dim edge of the imaged area
  w.imaged_fraction = double(cv::countNonZero(w.imaged)) / double(w.imaged.total());
  w.imaged_cum = cv::Mat::zeros(w.imaged.rows, w.imaged.cols + 1, CV_32S);
  for (int y = 0; y < w.imaged.rows; ++y) {
    const uchar* m = w.imaged.ptr<uchar>(y);
    int* cum = w.imaged_cum.ptr<int>(y);
    for (int x = 0; x < w.imaged.cols; ++x) cum[x + 1] = cum[x] + (m[x] ? 1 : 0);
  }
  return w;
}

/// An ellipse at the working scale: centre, semi-axes, angle (rad).
struct Ellipse {
  double cx = 0, cy = 0, a = 1, b = 1, theta = 0;
  double area() const { return CV_PI * a * b; }
};

/// Contrast of the ellipse's edge: the mean of an inner band (normalised radius 1 - w_in .. 1)
/// against an outer band (1 .. 1 + w_out), over imaged pixels, in pooled standard deviations.
/// Positive: brighter inside.
struct EdgeContrast {
  double mean_in = 0, mean_out = 0, sd_in = 0, sd_out = 0;
  double n_in = 0, n_out = 0;
  double unimaged = 0;  // fraction of the ellipse's interior outside the imaged area
  bool valid = false;
  double cnr() const {
    return valid ? (mean_in - mean_out) / std::max(1e-6, std::sqrt(0.5 * (sd_in * sd_in + sd_out * sd_out))) : 0.0;
  }
};

constexpr double kBandPx = 6;  // width of both bands, working px (about 2 speckle grains)

EdgeContrast edge_contrast(const WorkFrame& w, const Ellipse& e) {
  EdgeContrast c;
  const double rmean = std::sqrt(e.a * e.b);
  const double out = 1.0 + kBandPx / rmean, in = std::max(0.0, 1.0 - kBandPx / rmean);
  const double ct = std::cos(e.theta), st = std::sin(e.theta);
  const double ia2 = 1.0 / (e.a * e.a), ib2 = 1.0 / (e.b * e.b);
  // Normalised radius squared along a row: r2(dx) = A dx^2 + B dx + C (dx, dy from the centre).
  const double A = ct * ct * ia2 + st * st * ib2, B1 = 2 * ct * st * (ia2 - ib2), C1 = st * st * ia2 + ct * ct * ib2;
  auto span = [&](double B, double C, double k, double* lo, double* hi) {  // dx with r2 <= k
    const double disc = B * B - 4 * A * (C - k);
    if (disc < 0) return false;
    const double sq = std::sqrt(disc);
    *lo = (-B - sq) / (2 * A), *hi = (-B + sq) / (2 * A);
    return true;
  };
  const double in2 = in * in, out2 = out * out;
  const double ext = std::max(e.a, e.b) * out + 1;
  double s_in = 0, q_in = 0, s_out = 0, q_out = 0, inside = 0, inside_imaged = 0;
  for (int y = int(std::floor(e.cy - ext)); y <= int(std::ceil(e.cy + ext)); ++y) {
    const double dy = y - e.cy, B = B1 * dy, C = C1 * dy * dy;
    double lo = 0, hi = 0;
    if (!span(B, C, out2, &lo, &hi)) continue;
    double ilo = 0, ihi = -1;
    if (span(B, C, 1.0, &ilo, &ihi)) {  // interior: its imaged share from the row's prefix sums
      const int xa = int(std::ceil(e.cx + ilo)), xb = int(std::floor(e.cx + ihi));
      if (xb >= xa) {
        inside += xb - xa + 1;
        if (y >= 0 && y < w.s.rows) {
          const int ca = std::clamp(xa, 0, w.s.cols), cb = std::clamp(xb + 1, 0, w.s.cols);
          const int* cum = w.imaged_cum.ptr<int>(y);
          inside_imaged += cum[cb] - cum[ca];
        }
      }
    }
    if (y < 0 || y >= w.s.rows) continue;
    double clo = 1, chi = -1;  // the core inside the inner band (skipped)
    if (in2 > 0 && span(B, C, in2, &clo, &chi)) clo += 1, chi -= 1;
    const float* s = w.s.ptr<float>(y);
    const uchar* m = w.imaged.ptr<uchar>(y);
    const int x0 = std::max(0, int(std::ceil(e.cx + lo))), x1 = std::min(w.s.cols - 1, int(std::floor(e.cx + hi)));
    for (int x = x0; x <= x1; ++x) {
      const double dx = x - e.cx;
      if (dx > clo && dx < chi) {
        x = int(std::ceil(e.cx + chi)) - 1;
        continue;
      }
      if (!m[x]) continue;
      const double r2 = (A * dx + B) * dx + C;
      if (r2 > out2 || r2 < in2) continue;
      const double val = s[x];
      if (r2 <= 1.0) s_in += val, q_in += val * val, c.n_in += 1;
      else s_out += val, q_out += val * val, c.n_out += 1;
    }
  }
  c.unimaged = inside > 0 ? 1.0 - inside_imaged / inside : 1.0;
  if (c.n_in < 12 || c.n_out < 12) return c;
  c.mean_in = s_in / c.n_in;
  c.mean_out = s_out / c.n_out;
  c.sd_in = std::sqrt(std::max(0.0, q_in / c.n_in - c.mean_in * c.mean_in));
  c.sd_out = std::sqrt(std::max(0.0, q_out / c.n_out - c.mean_out * c.mean_out));
  c.valid = true;
  return c;
}

/// Mean of the filtered image against the distance from the ellipse's edge, approximated as
/// (normalised radius - 1) x sqrt(a b), in 1 px bins from -kProfilePx to +kProfilePx (imaged
/// pixels; NaN for an empty bin).
constexpr int kProfilePx = 12;
std::vector<double> radial_profile(const WorkFrame& w, const Ellipse& e) {
  const int nb = 2 * kProfilePx + 1;
  std::vector<double> sum(std::size_t(nb), 0.0), n(std::size_t(nb), 0.0);
  const double rmean = std::sqrt(e.a * e.b);
  const double ext = std::max(e.a, e.b) * (1 + (kProfilePx + 1) / rmean) + 1;
  const double ct = std::cos(e.theta), st = std::sin(e.theta);
  const double ia2 = 1.0 / (e.a * e.a), ib2 = 1.0 / (e.b * e.b);
  const int x0 = std::max(0, int(std::floor(e.cx - ext))), x1 = std::min(w.s.cols - 1, int(std::ceil(e.cx + ext)));
  const int y0 = std::max(0, int(std::floor(e.cy - ext))), y1 = std::min(w.s.rows - 1, int(std::ceil(e.cy + ext)));
  for (int y = y0; y <= y1; ++y) {
    const float* sp = w.s.ptr<float>(y);
    const uchar* m = w.imaged.ptr<uchar>(y);
    for (int x = x0; x <= x1; ++x) {
      if (!m[x]) continue;
      const double dx = x - e.cx, dy = y - e.cy;
      const double u = ct * dx + st * dy, v = -st * dx + ct * dy;
      const double d = (std::sqrt(u * u * ia2 + v * v * ib2) - 1) * rmean;
      const int k = int(std::lround(d)) + kProfilePx;
      if (k < 0 || k >= nb) continue;
      sum[std::size_t(k)] += sp[x], n[std::size_t(k)] += 1;
    }
  }
  for (int k = 0; k < nb; ++k) sum[std::size_t(k)] = n[std::size_t(k)] > 0 ? sum[std::size_t(k)] / n[std::size_t(k)] : NAN;
  return sum;
}

/// A hyperechoic rim (capsule) at the inclusion's boundary biases the edge contrast: the
/// maximum lies at the rim's outer foot for a bright inclusion, at its inner foot for a dark one.
/// If the radial profile has such a ridge near the edge (above both the interior and the exterior
/// level), returns its position (px from the edge, sub-bin), else 0.
double rim_offset(const std::vector<double>& prof) {
  const int c = kProfilePx;
  auto level = [&](int from, int to) {
    double s = 0, n = 0;
    for (int k = from; k <= to; ++k)
      if (!std::isnan(prof[std::size_t(c + k)])) s += prof[std::size_t(c + k)], n += 1;
    return n > 0 ? s / n : NAN;
  };
  const double in = level(-kProfilePx, -8), out = level(8, kProfilePx);
  if (std::isnan(in) || std::isnan(out)) return 0.0;
  int best = 0;
  for (int k = -6; k <= 6; ++k)
    if (!std::isnan(prof[std::size_t(c + k)]) && (std::isnan(prof[std::size_t(c + best)]) || prof[std::size_t(c + k)] > prof[std::size_t(c + best)]))
      best = k;
  const double peak = prof[std::size_t(c + best)];
  if (std::isnan(peak) || best == -6 || best == 6) return 0.0;
  if (peak - std::max(in, out) < std::max(2.0, 0.15 * std::abs(in - out))) return 0.0;
  // The ridge's centre: midway between its half-height points, each against the level on its own
  // side. The maximum itself leans toward the brighter side (the blurred ridge sits on a blurred
  // step): inward for a bright inclusion, outward for a dark one.
  auto half_point = [&](int dir, double level) -> double {
    const double h = 0.5 * (peak + level);
    for (int k = best; std::abs(k + dir) <= kProfilePx; k += dir) {
      const double a = prof[std::size_t(c + k)], b = prof[std::size_t(c + k + dir)];
      if (std::isnan(a) || std::isnan(b)) return NAN;
      if (b <= h) return k + dir * (a - h) / (a - b);
    }
    return NAN;
  };
  const double lo = half_point(-1, in), hi = half_point(+1, out);
  if (!std::isnan(lo) && !std::isnan(hi)) return 0.5 * (lo + hi);
  // Else the parabola through the peak bin and its neighbours.
  const double l = prof[std::size_t(c + best - 1)], r = prof[std::size_t(c + best + 1)];
  double sub = 0;
  if (!std::isnan(l) && !std::isnan(r) && l - 2 * peak + r < 0) sub = std::clamp(0.5 * (l - r) / (l - 2 * peak + r), -0.5, 0.5);
  return best + sub;
}

/// Cost for the downhill simplex: minus the signed edge contrast, plus a penalty for leaving the
/// neighbourhood of the previous frame's ellipse (shift, area change) or becoming degenerate.
constexpr double kUnimagedWeight = 0.5;

class EllipseCost : public cv::MinProblemSolver::Function {
 public:
  EllipseCost(const WorkFrame& w, bool bright, std::optional<Ellipse> prev, double max_shift, double max_log_area,
              double min_axis, double max_axis)
      : w_(w), sign_(bright ? 1.0 : -1.0), prev_(prev), max_shift_(max_shift), max_log_area_(max_log_area),
        min_axis_(min_axis), max_axis_(max_axis) {}
  int getDims() const override { return 5; }
  static Ellipse unpack(const double* x) { return {x[0], x[1], std::exp(x[2]), std::exp(x[3]), x[4]}; }
  double calc(const double* x) const override {
    const Ellipse e = unpack(x);
    double pen = 0;
    for (double r : {e.a, e.b}) {
      if (r < min_axis_) pen += (min_axis_ - r) * 0.5;
      if (r > max_axis_) pen += (r - max_axis_) * 0.5;
    }
    const double ratio = std::max(e.a, e.b) / std::min(e.a, e.b);
    if (ratio > 4) pen += ratio - 4;
    if (prev_) {  // neighbouring slices of one inclusion: similar place and size
      const double d = std::hypot(e.cx - prev_->cx, e.cy - prev_->cy) / max_shift_;
      pen += 0.5 * d * d + (d > 1 ? 10 * (d - 1) : 0);
      const double la = std::abs(std::log(e.area() / prev_->area())) / max_log_area_;
      pen += 0.5 * la * la + (la > 1 ? 10 * (la - 1) : 0);
    }
    const EdgeContrast c = edge_contrast(w_, e);
    if (!c.valid) return 10 + pen;
    // Where the inclusion runs out of the imaged area nothing bounds it: prefer the imaged part.
    return -sign_ * c.cnr() + pen + kUnimagedWeight * c.unimaged;
  }

 private:
  const WorkFrame& w_;
  double sign_;
  std::optional<Ellipse> prev_;
  double max_shift_, max_log_area_, min_axis_, max_axis_;
};

Ellipse refine(const cv::Ptr<EllipseCost>& cost, const Ellipse& start, double* value) {
  cv::Ptr<cv::DownhillSolver> solver = cv::DownhillSolver::create();
  solver->setFunction(cost);
  const double step_px = std::max(1.5, 0.15 * std::sqrt(start.a * start.b));
  solver->setInitStep(cv::Mat(std::vector<double>{step_px, step_px, 0.12, 0.12, 0.2}).t());
  solver->setTermCriteria(cv::TermCriteria(cv::TermCriteria::MAX_ITER + cv::TermCriteria::EPS, 300, 1e-4));
  cv::Mat x = (cv::Mat_<double>(1, 5) << start.cx, start.cy, std::log(start.a), std::log(start.b), start.theta);
  *value = solver->minimize(x);
  return EllipseCost::unpack(x.ptr<double>());
}

struct FitResult {
  Ellipse e;
  EdgeContrast contrast;
  double cost = 0;
};

/// The ellipse refined from each of `starts` (downhill simplex), in the order of `starts`.
std::vector<FitResult> fit_each(const WorkFrame& w, bool bright, const std::optional<Ellipse>& prev,
                                const std::vector<Ellipse>& starts, double max_shift, double max_log_area) {
  const double min_axis = 3.0, max_axis = 0.45 * std::max(w.s.cols, w.s.rows);
  auto cost = cv::makePtr<EllipseCost>(w, bright, prev, max_shift, max_log_area, min_axis, max_axis);
  std::vector<FitResult> out;
  for (const Ellipse& s : starts) {
    FitResult r;
    r.e = refine(cost, s, &r.cost);
    r.contrast = edge_contrast(w, r.e);
    out.push_back(r);
  }
  return out;
}

/// The lowest-cost ellipse of fit_each.
FitResult fit(const WorkFrame& w, bool bright, const std::optional<Ellipse>& prev, const std::vector<Ellipse>& starts,
              double max_shift, double max_log_area) {
  const std::vector<FitResult> all = fit_each(w, bright, prev, starts, max_shift, max_log_area);
  FitResult best;
  best.cost = 1e300;
  for (const FitResult& r : all)
    if (r.cost < best.cost) best = r;
  return best;
}

double evidence_of(const EdgeContrast& c, bool bright) {
  return (bright ? 1 : -1) * c.cnr() * std::sqrt(std::min(c.n_in, c.n_out));
}

/// The seed is the projected centre of the pre-operative inclusion: a candidate centred away
/// from it (by more than half its mean radius) is less likely the section of that inclusion.
double centring_weight(const Ellipse& e, cv::Point2d seed) {
  const double d = std::hypot(e.cx - seed.x, e.cy - seed.y) / (0.5 * std::sqrt(e.a * e.b));
  return std::exp(-0.5 * d * d);
}

constexpr int kContourRays = 72;

cv::Point2d polygon_centroid(const std::vector<cv::Point2d>& p) {
  const cv::Moments m = cv::moments(std::vector<cv::Point2f>(p.begin(), p.end()));
  return std::abs(m.m00) > 1e-9 ? cv::Point2d(m.m10 / m.m00, m.m01 / m.m00) : p.front();
}

/// The ellipse with the polygon's area moments (centre, axes, orientation).
Ellipse equivalent_ellipse(const std::vector<cv::Point2d>& p) {
  const cv::Moments m = cv::moments(std::vector<cv::Point2f>(p.begin(), p.end()));
  const double a00 = std::abs(m.m00);
  if (a00 < 1e-9) return Ellipse{p.front().x, p.front().y, 1, 1, 0};
  const double mu20 = m.mu20 / m.m00, mu02 = m.mu02 / m.m00, mu11 = m.mu11 / m.m00;
  const double common = std::sqrt(std::max(0.0, 0.25 * (mu20 - mu02) * (mu20 - mu02) + mu11 * mu11));
  const double l1 = 0.5 * (mu20 + mu02) + common, l2 = std::max(1e-6, 0.5 * (mu20 + mu02) - common);
  return Ellipse{m.m10 / m.m00, m.m01 / m.m00, 2 * std::sqrt(l1), 2 * std::sqrt(l2), 0.5 * std::atan2(2 * mu11, mu20 - mu02)};
}

std::vector<cv::Point2d> ellipse_polygon(const Ellipse& e, int n = kContourRays) {
  std::vector<cv::Point2d> p;
  const double ct = std::cos(e.theta), st = std::sin(e.theta);
  for (int k = 0; k < n; ++k) {
    const double t = 2 * CV_PI * k / n, u = e.a * std::cos(t), v = e.b * std::sin(t);
    p.emplace_back(e.cx + ct * u - st * v, e.cy + st * u + ct * v);
  }
  return p;
}

/// Starting ellipses for the seed frame: circles and ellipses of several sizes and orientations
/// at and around the seed; the few with the most evidence (contrast x sqrt(band pixels): a long
/// consistent edge rather than a speckle blob).
std::vector<Ellipse> seed_starts(const WorkFrame& w, cv::Point2d seed, bool bright) {
  std::vector<std::pair<double, Ellipse>> scored;
  const double rmax = 0.3 * std::max(w.s.cols, w.s.rows);
  // The seed is the projected pre-operative centre: the section's centre may be off by a fraction
  // of its size, so centres around the seed too.
  const double offsets[5][2] = {{0, 0}, {0.5, 0}, {-0.5, 0}, {0, 0.5}, {0, -0.5}};
  for (double r = 5; r <= rmax; r *= 1.2)
    for (const auto& o : offsets)
      for (double ratio : {1.0, 1.5, 2.2})
        for (double th : {0.0, CV_PI / 4, CV_PI / 2, 3 * CV_PI / 4}) {
          if (ratio == 1.0 && th > 0) continue;
          const Ellipse e{seed.x + o[0] * r, seed.y + o[1] * r, r * std::sqrt(ratio), r / std::sqrt(ratio), th};
          const EdgeContrast c = edge_contrast(w, e);
          if (c.valid) scored.emplace_back(evidence_of(c, bright) * centring_weight(e, seed), e);
        }
  std::sort(scored.begin(), scored.end(), [](const auto& p, const auto& q) { return p.first > q.first; });
  std::vector<Ellipse> out;
  for (std::size_t i = 0; i < scored.size() && i < 6; ++i) out.push_back(scored[i].second);
  return out;
}

/// A capsule: the rim resolved on at least half of the frames found. Sections found without it (the
/// rim not resolved there, or a free boundary: both at the rim's outer foot) are moved along their
/// rays from the centroid by the nearest frame's rim offset, so that no section leaves the crest.
void keep_on_rim(std::vector<FrameContour>& out, const std::vector<double>& rim_px, cv::Size size) {
  std::vector<std::size_t> rimmed;
  std::size_t found = 0;
  for (std::size_t i = 0; i < out.size(); ++i) {
    if (!out[i].found) continue;
    ++found;
    if (rim_px[i] != 0) rimmed.push_back(i);
  }
  if (rimmed.empty() || 2 * rimmed.size() < found) return;
  for (std::size_t i = 0; i < out.size(); ++i) {
    FrameContour& fc = out[i];
    if (!fc.found || rim_px[i] != 0) continue;
    const std::size_t j = *std::min_element(rimmed.begin(), rimmed.end(), [i](std::size_t a, std::size_t b) {
      return std::abs(long(a) - long(i)) < std::abs(long(b) - long(i));
    });
    std::vector<cv::Point2d> poly;
    for (const auto& p : fc.points_px) poly.emplace_back(p.x(), p.y());
    const cv::Point2d c = polygon_centroid(poly);
    std::vector<Eigen::Vector2d> moved;
    for (const auto& p : poly) {
      const double d = std::hypot(p.x - c.x, p.y - c.y);
      const cv::Point2d q = d > 0 ? c + (p - c) * std::max(0.5, 1.0 + rim_px[j] / d) : p;
      moved.emplace_back(std::clamp(q.x, 0.0, size.width - 1.0), std::clamp(q.y, 0.0, size.height - 1.0));
    }
    try {
      validate_contour_px(moved, "frame " + std::to_string(i));
    } catch (const InvalidArgument&) {
      continue;  // kept as found
    }
    fc.points_px = std::move(moved);
    fc.message += fmt::format("; moved {:+.1f} px onto the rim found in frame {}", rim_px[j], j);
  }
}

}  // namespace

std::vector<FrameContour> segment_sweep(const std::vector<cv::Mat>& frames, std::size_t seed_frame,
                                        const Eigen::Vector2d& seed_px, const AutoSegmentOptions& opt,
                                        const ProgressFn& progress) {
  opt.validate();
  if (frames.empty()) throw InvalidArgument("frames", "the sweep has no frames");
  if (seed_frame >= frames.size())
    throw InvalidArgument("seed_frame", fmt::format("{} is beyond the last frame ({})", seed_frame, frames.size() - 1));
  const cv::Size size = frames[seed_frame].size();
  for (std::size_t i = 0; i < frames.size(); ++i)
    if (frames[i].size() != size)
      throw InvalidArgument("frames", fmt::format("frame {} is {}x{}, frame {} is {}x{}", i, frames[i].cols,
                                                  frames[i].rows, seed_frame, size.width, size.height));
  if (!(seed_px.allFinite() && seed_px.x() >= 0 && seed_px.y() >= 0 && seed_px.x() < size.width && seed_px.y() < size.height))
    throw InvalidArgument("seed_px", fmt::format("({:.1f}, {:.1f}) is outside the {}x{} image", seed_px.x(), seed_px.y(),
                                                 size.width, size.height));
  const double sc = opt.sweep_scale;
  const double px_area = 1.0 / (sc * sc);  // full-resolution pixels per working pixel
  const int median = opt.median_px > 0 ? std::max(3, int(std::lround(opt.median_px * sc)) | 1) : 5;
  const double sigma = opt.smooth_sigma_px * sc;
  const double shift = opt.sweep_max_shift_px * sc;
  const double max_log_area = std::log(opt.sweep_max_area_change);
  std::vector<FrameContour> out(frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) out[i].frame = i;
  std::size_t done = 0;

  // The found decision: imaged, large enough, contrast at the edge. free_poly: the free boundary
  // the last decision kept (working px; empty: the ellipse).
  std::vector<cv::Point2d> free_poly;
  std::optional<bool> region_model;  // region contours for this sweep (chosen on the first frame found)
  std::vector<double> rim_px(frames.size(), 0.0);  // the rim offset applied to each found frame, px
  auto decide = [&](std::size_t i, const WorkFrame& w, const FitResult& r, bool bright,
                    const std::vector<cv::Point2d>& propagated = {}) {
    FrameContour& fc = out[i];
    fc = FrameContour{};
    fc.frame = i;
    rim_px[i] = 0;
    // The free boundary where the section is not an ellipse: a polar active contour about the
    // ellipse, or the previous frame's free boundary propagated (polar_contour about it); the one
    // with more edge evidence, kept when it clearly exceeds the ellipse outline's.
    free_poly.clear();
    detail::BandContrast bc;
    if (opt.sweep_free_boundary) {
      const std::vector<cv::Point2d> ep = ellipse_polygon(r.e);
      const detail::BandContrast be = detail::polygon_contrast(w.s, w.imaged, ep, kBandPx);
      const double floor_ev = opt.sweep_free_boundary_gain * std::max(0.0, be.valid ? be.evidence(bright) : 0.0);
      std::vector<std::vector<cv::Point2d>> cands{propagated};
      if (r.contrast.valid) {
        const cv::Point2d c(r.e.cx, r.e.cy);
        cands.push_back(detail::polar_contour(w.s, w.imaged, c, detail::polygon_radii(ep, c, kContourRays), 0.7, 1.4,
                                              bright, kBandPx, 1.0));
      }
      double best_ev = floor_ev;
      for (const auto& pc : cands) {
        if (pc.size() < 3) continue;
        const detail::BandContrast bp = detail::polygon_contrast(w.s, w.imaged, pc, kBandPx);
        if (bp.valid && bp.evidence(bright) > best_ev) free_poly = pc, bc = bp, best_ev = bp.evidence(bright);
      }
    }
    const bool free = !free_poly.empty();
    const double mean_in = free ? bc.mean_in : r.contrast.mean_in, mean_out = free ? bc.mean_out : r.contrast.mean_out;
    const double cnr = (bright ? 1 : -1) * (free ? bc.cnr() : r.contrast.cnr());
    // Evidence: the contrast in units of the standard error of a band mean (pixels at the working
    // scale; the maximum over the ellipse parameters of pure speckle stays well below).
    const double evidence =
        free ? bc.evidence(bright) : cnr * std::sqrt(std::min(r.contrast.n_in, r.contrast.n_out));
    const double unimaged = free ? bc.unimaged : r.contrast.unimaged;
    double area = r.e.area() * px_area;
    if (free) area = std::abs(cv::contourArea(std::vector<cv::Point2f>(free_poly.begin(), free_poly.end()))) * px_area;
    const std::string stats = fmt::format("mean {:.0f} inside vs {:.0f} outside its edge, CNR {:.2f}, evidence {:.0f}",
                                          mean_in, mean_out, cnr, evidence);
    if (w.imaged_fraction < 0.02) fc.message = "no echo in the frame (probe uncoupled)";
    else if (!r.contrast.valid && !free) fc.message = "the ellipse left the imaged area";
    else if (unimaged > 0.5)
      fc.message = fmt::format("{:.0f} % of the ellipse is outside the imaged area", 100 * unimaged);
    else if (cnr < opt.sweep_min_cnr) fc.message = fmt::format("no edge: {} (sweep_min_cnr {:.2f})", stats, opt.sweep_min_cnr);
    else if (evidence < opt.sweep_min_evidence)
      fc.message = fmt::format("too weak an edge: {} (sweep_min_evidence {:.0f})", stats, opt.sweep_min_evidence);
    else if (area < opt.sweep_min_area_px)
      fc.message = fmt::format("{:.0f} px is below sweep_min_area_px ({:.0f}): the inclusion leaves the plane", area,
                               opt.sweep_min_area_px);
    else if (area > opt.max_area_fraction * double(size.area()))
      fc.message = fmt::format("{:.0f} px is more than max_area_fraction of the image", area);
    if (!fc.message.empty()) return false;
    // The boundary at the rim's crest, if the inclusion has one.
    Ellipse e = r.e;
    const double rim = free ? 0.0 : rim_offset(radial_profile(w, e));
    const double f = std::max(0.5, 1.0 + rim / std::sqrt(e.a * e.b));
    e.a *= f, e.b *= f;
    // Region-based refinement (two-phase Chan-Vese along rays) of the outline found: an inclusion
    // whose section is not an ellipse, or whose edge is blurred or broken by internal dark bands,
    // is followed; a rimmed one keeps its boundary on the rim's crest.
    bool region = false;
    detail::RegionContourStats rs;
    if (opt.sweep_region_contour && rim == 0 && region_model.value_or(true)) {
      const std::vector<cv::Point2d> prior = free ? free_poly : ellipse_polygon(e);
      const cv::Point2d c = polygon_centroid(prior);
      std::vector<cv::Point2d> rc = detail::region_contour(w.s, w.imaged, c, detail::polygon_radii(prior, c, kContourRays),
                                                           bright, kBandPx, detail::RegionContourOptions{}, &rs);
      if (rc.size() >= 3) {
        const double contrast = (bright ? 1 : -1) * (rs.c_in - rs.c_out);
        const double e_new = detail::region_functional(w.s, w.imaged, rc, bright, rs.level, contrast);
        const std::vector<cv::Point2d> ep = ellipse_polygon(e);
        const double e_old = detail::region_functional(w.s, w.imaged, ep, bright, rs.level, contrast);
        const double perim = cv::arcLength(std::vector<cv::Point2f>(ep.begin(), ep.end()), true);
        rs.gain = (e_new - e_old) / perim;
        if (!region_model) region_model = rs.gain >= opt.sweep_region_gain;
        if (*region_model) free_poly = std::move(rc), region = true;
      }
    }
    // The first frame found (the seed's) chooses the model for the sweep: the region contour if it
    // fits the section better than the ellipse by sweep_region_gain per boundary pixel; a rimmed
    // section (a capsule) or an elliptical one keeps the ellipse.
    if (!region_model) region_model = false;
    std::vector<cv::Point2d> poly;
    if (free || region) {
      for (const auto& p : free_poly) poly.emplace_back(p.x / sc, p.y / sc);
    } else {
      std::vector<cv::Point> ip;
      cv::ellipse2Poly(cv::Point2d(e.cx / sc, e.cy / sc), cv::Size2d(e.a / sc, e.b / sc), e.theta * 180 / CV_PI, 0, 360,
                       4, ip);
      for (const auto& p : ip) poly.emplace_back(p.x, p.y);
    }
    // Clip to the image (the inclusion can extend past the imaged area; its polygon cannot).
    fc.points_px.clear();
    for (const auto& p : poly) {
      const Eigen::Vector2d q(std::clamp(p.x, 0.0, size.width - 1.0), std::clamp(p.y, 0.0, size.height - 1.0));
      if (fc.points_px.empty() || (q - fc.points_px.back()).norm() > 0) fc.points_px.push_back(q);
    }
    if (fc.points_px.size() > 1 && fc.points_px.front() == fc.points_px.back()) fc.points_px.pop_back();
    try {
      validate_contour_px(fc.points_px, "frame " + std::to_string(i));
    } catch (const InvalidArgument& e) {
      fc.points_px.clear();
      fc.message = e.what();
      return false;
    }
    fc.found = true;
    rim_px[i] = rim / sc;
    fc.message = fmt::format("{} {:.0f}x{:.0f} px at ({:.0f}, {:.0f}), {:.0f} deg{}; {}",
                             region ? "region contour" : free ? "free boundary about the ellipse" : "ellipse", 2 * e.a / sc, 2 * e.b / sc, e.cx / sc,
                             e.cy / sc, e.theta * 180 / CV_PI,
                             rim != 0 ? fmt::format(" (on its rim, {:+.1f} px)", rim / sc) : std::string(), stats);
    if (region)
      fc.message += fmt::format("; region {:.0f}+-{:.0f} inside, {:.0f}+-{:.0f} outside (level {:.0f}), {:+.2f} over the ellipse",
                                rs.c_in, rs.sd_in, rs.c_out, rs.sd_out, rs.level, rs.gain);
    return true;
  };

  // Seed frame: the ellipse around the seed with the strongest edge (both polarities when
  // automatic: the one with more evidence). If the seed frame has none, the nearest frame within
  // sweep_seed_search_frames that has one starts the tracking.
  const cv::Point2d seed(seed_px.x() * sc, seed_px.y() * sc);
  bool bright = opt.polarity != AutoSegmentOptions::Polarity::dark;
  FitResult r0;
  std::vector<cv::Point2d> free_poly_seed;
  auto detect = [&](std::size_t i) {
    const WorkFrame w = prepare(frames[i], sc, median, sigma);
    FrameContour& fc = out[i];
    fc = FrameContour{};
    fc.frame = i;
    if (w.imaged_fraction < 0.02) {
      fc.message = "no echo in the frame (probe uncoupled)";
      return false;
    }
    if (w.imaged.at<uchar>(cv::Point(seed)) == 0) {
      fc.message = "the seed is in an unimaged (black) area";
      return false;
    }
    struct Candidate {
      double ev;
      FitResult r;
      bool bright;
    };
    std::vector<Candidate> cands;
    for (bool b : {true, false}) {
      if (opt.polarity != AutoSegmentOptions::Polarity::automatic && b != bright) continue;
      const std::vector<Ellipse> starts = seed_starts(w, seed, b);
      if (starts.empty()) continue;
      // Each start refined; ranked by evidence weighted by how well it is centred on the seed
      // (which it must contain).
      for (const FitResult& r : fit_each(w, b, std::nullopt, starts, shift, max_log_area)) {
        if (std::hypot(r.e.cx - seed.x, r.e.cy - seed.y) > std::max(r.e.a, r.e.b)) continue;
        cands.push_back({evidence_of(r.contrast, b) * centring_weight(r.e, seed), r, b});
      }
    }
    if (cands.empty()) {
      fc.message = "no ellipse with an edge around the seed";
      return false;
    }
    // The best-ranked; the next ones only while those before it ran out of the imaged area (a seed
    // off the centre can rank such an ellipse first). A weak edge ends the search: trying more
    // candidates there would only pick speckle.
    std::stable_sort(cands.begin(), cands.end(), [](const Candidate& p, const Candidate& q) { return p.ev > q.ev; });
    const Candidate* best = nullptr;
    std::string first_message;
    for (const Candidate& c : cands) {
      if (decide(i, w, c.r, c.bright)) {
        best = &c;
        break;
      }
      if (first_message.empty()) first_message = fc.message;
      if (fc.message.find("imaged area") == std::string::npos) break;
    }
    if (!best) {
      fc.message = first_message;
      return false;
    }
    free_poly_seed = free_poly;
    r0 = best->r;
    bright = best->bright;
    return true;
  };
  std::optional<std::size_t> start;
  for (int k = 0; k <= opt.sweep_seed_search_frames && !start; ++k)
    for (int sgn : {-1, +1}) {
      const long i = long(seed_frame) + sgn * k;
      if ((k == 0 && sgn > 0) || i < 0 || i >= long(frames.size())) continue;
      if (detect(std::size_t(i))) {
        start = std::size_t(i);
        break;
      }
    }
  if (!start) {
    out[seed_frame].message = "seed frame: " + out[seed_frame].message;
    for (auto& fc : out)
      if (fc.frame != seed_frame)
        fc.found = false, fc.points_px.clear(), fc.message = "no inclusion at the seed to track (" + out[seed_frame].message + ")";
    report(progress, frames.size(), frames.size());
    return out;
  }
  const std::size_t first = *start;
  if (first != seed_frame) out[first].message += fmt::format(" (tracking starts here: nothing at the seed in frame {})", seed_frame);
  report(progress, ++done, frames.size());

  const std::vector<cv::Point2d> seed_free = free_poly_seed;
  for (int dir : {-1, +1}) {
    std::optional<Ellipse> prev = seed_free.empty() ? r0.e : equivalent_ellipse(seed_free);
    std::vector<cv::Point2d> prev_free = seed_free;
    int lost = 0;
    for (long i = long(first) + dir; i >= 0 && i < long(frames.size()); i += dir) {
      FrameContour& fc = out[std::size_t(i)];
      report(progress, ++done, frames.size());
      if (lost > opt.sweep_max_lost_frames) {
        fc.message = fmt::format("tracking stopped: not found in {} frames in a row", lost);
        continue;
      }
      const WorkFrame w = prepare(frames[std::size_t(i)], sc, median, sigma);
      std::vector<Ellipse> starts{*prev};
      for (double f : {0.8, 1.2}) {
        Ellipse e = *prev;
        e.a *= f, e.b *= f;
        starts.push_back(e);
      }
      const FitResult r = fit(w, bright, prev, starts, shift * (lost + 1), max_log_area * (lost + 1));
      // Temporal propagation of a free boundary: the polar contour about the previous one.
      std::vector<cv::Point2d> propagated;
      if (!prev_free.empty()) {
        const cv::Point2d c = polygon_centroid(prev_free);
        propagated = detail::polar_contour(w.s, w.imaged, c, detail::polygon_radii(prev_free, c, kContourRays), 0.8, 1.25,
                                           bright, kBandPx, 1.0);
      }
      if (decide(std::size_t(i), w, r, bright, propagated)) {
        prev = free_poly.empty() ? r.e : equivalent_ellipse(free_poly);
        prev_free = free_poly;
        lost = 0;
      } else {
        ++lost;
      }
    }
  }
  keep_on_rim(out, rim_px, size);
  return out;
}

SegmentationScore score_segmentation(const std::vector<FrameContour>& reference, const std::vector<FrameContour>& result,
                                     int width, int height, double min_reference_area_px) {
  if (width <= 0 || height <= 0) throw InvalidArgument("width/height", fmt::format("must be positive, got {}x{}", width, height));
  SegmentationScore s;
  const cv::Size size(width, height);
  std::vector<const FrameContour*> by_frame;
  for (const auto& f : result) {
    if (f.frame >= by_frame.size()) by_frame.resize(f.frame + 1, nullptr);
    by_frame[f.frame] = &f;
  }
  double dice_sum = 0, err_sum = 0;
  s.min_dice = 1.0;
  for (const auto& ref : reference) {
    ++s.frames;
    const FrameContour* got = ref.frame < by_frame.size() ? by_frame[ref.frame] : nullptr;
    const bool found = got && got->found && got->points_px.size() >= 3;
    if (found) ++s.found;
    cv::Mat a;
    double ref_area = 0;
    if (ref.found) {
      a = filled_polygon(ref.points_px, size);
      ref_area = cv::countNonZero(a);
    }
    const bool counted = ref.found && ref_area >= min_reference_area_px;
    if (counted) ++s.reference_frames;
    if (!found) continue;
    if (!ref.found) {
      ++s.false_positives;
      continue;
    }
    if (counted) ++s.recalled;
    ++s.hits;
    const cv::Mat b = filled_polygon(got->points_px, size);
    const double nb = cv::countNonZero(b), both = cv::countNonZero(a & b);
    const double dice = ref_area + nb > 0 ? 2 * both / (ref_area + nb) : 0.0;
    dice_sum += dice;
    s.min_dice = std::min(s.min_dice, dice);
    const cv::Moments ma = cv::moments(a, true), mb = cv::moments(b, true);
    double err = 0;
    if (ma.m00 > 0 && mb.m00 > 0)
      err = std::hypot(ma.m10 / ma.m00 - mb.m10 / mb.m00, ma.m01 / ma.m00 - mb.m01 / mb.m00);
    err_sum += err;
    s.max_centroid_error_px = std::max(s.max_centroid_error_px, err);
  }
  if (s.hits == 0) s.min_dice = 0;
  s.mean_dice = s.hits ? dice_sum / double(s.hits) : 0.0;
  s.mean_centroid_error_px = s.hits ? err_sum / double(s.hits) : 0.0;
  s.recall = s.reference_frames ? double(s.recalled) / double(s.reference_frames) : 0.0;
  s.false_positive_fraction = s.frames ? double(s.false_positives) / double(s.frames) : 0.0;
  return s;
}

}  // namespace mcscan::reconstruction
