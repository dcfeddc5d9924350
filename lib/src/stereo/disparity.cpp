#include "mcscan/stereo/disparity.h"

#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>  // constants only: the functions through lk_flow.h

#include "mcscan/core/error.h"
#include "mcscan/stereo/lk_flow.h"

namespace mcscan::stereo {

void DisparitySettings::validate() const {
  if (min_disparity < 0) throw InvalidArgument("min_disparity", "must be >= 0");
  if (num_disparities < 16 || num_disparities % 16 != 0)
    throw InvalidArgument("num_disparities", "must be a positive multiple of 16 (got " + std::to_string(num_disparities) + ")");
  if (block_size < 1 || block_size % 2 == 0 || block_size > 21)
    throw InvalidArgument("block_size", "must be odd in 1..21 (got " + std::to_string(block_size) + ")");
  if (p1 < 0 || p2 < 0 || (p2 > 0 && p2 <= p1)) throw InvalidArgument("p2", "must be 0 (automatic) or > p1 >= 0");
  if (uniqueness_ratio < 0 || uniqueness_ratio > 100) throw InvalidArgument("uniqueness_ratio", "must be 0..100");
  if (speckle_window < 0) throw InvalidArgument("speckle_window", "must be >= 0");
  if (speckle_range < 0) throw InvalidArgument("speckle_range", "must be >= 0");
}

BandDisparity::BandDisparity(const StereoRectifier& rectifier, const DisparitySettings& s) : rect_(&rectifier), s_(s) {
  s_.validate();
  sgbm_ = cv::StereoSGBM::create(s_.min_disparity, s_.num_disparities, s_.block_size);
  sgbm_->setUniquenessRatio(s_.uniqueness_ratio);
  sgbm_->setDisp12MaxDiff(s_.disp12_max_diff);
  sgbm_->setSpeckleWindowSize(s_.speckle_window);
  sgbm_->setSpeckleRange(s_.speckle_range);
  sgbm_->setMode(s_.mode);
}

void BandDisparity::set_range(int min_disparity, int num_disparities) {
  DisparitySettings s = s_;
  s.min_disparity = min_disparity;
  s.num_disparities = num_disparities;
  s.validate();
  s_ = s;
  sgbm_->setMinDisparity(min_disparity);
  sgbm_->setNumDisparities(num_disparities);
}

cv::Rect BandDisparity::band_for(const cv::Rect& region, cv::Size size) const {
  const int half = s_.block_size / 2 + 1;
  const int reach = s_.min_disparity + s_.num_disparities + half;
  cv::Rect band(region.x - reach, region.y - half, region.width + reach + half, region.height + 2 * half);
  return band & cv::Rect(cv::Point(0, 0), size);
}

cv::Mat BandDisparity::match(const cv::Mat& l0, const cv::Mat& r0, const cv::Rect& band, const cv::Rect& region) {
  cv::Mat l = l0, r = r0;
  if (l.channels() == 3) {  // match on grey: a third of the matching cost
    cv::cvtColor(l0, l, cv::COLOR_BGR2GRAY);
    cv::cvtColor(r0, r, cv::COLOR_BGR2GRAY);
  }
  last_l_ = l;
  last_r_ = r;
  last_band_ = band;
  if (channels_ != l.channels()) {
    channels_ = l.channels();
    const int area = s_.block_size * s_.block_size * channels_;
    sgbm_->setP1(s_.p1 > 0 ? s_.p1 : 8 * area);
    sgbm_->setP2(s_.p2 > 0 ? s_.p2 : 32 * area);
  }
  cv::Mat d16;
  sgbm_->compute(l, r, d16);
  cv::Mat out(region.size(), CV_32F);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const int ox = region.x - band.x, oy = region.y - band.y;
  for (int y = 0; y < region.height; ++y) {
    const short* src = d16.ptr<short>(y + oy) + ox;
    float* dst = out.ptr<float>(y);
    for (int x = 0; x < region.width; ++x)
      dst[x] = src[x] < s_.min_disparity * 16 ? nan : static_cast<float>(src[x]) / 16.0f;
  }
  return out;
}

cv::Mat BandDisparity::compute(const cv::Mat& raw_left, const cv::Mat& raw_right, const cv::Rect& region_in,
                               cv::Rect* region_out) {
  const cv::Size size = rect_->size();
  const cv::Rect region = region_in & cv::Rect(cv::Point(0, 0), size);
  if (region.area() == 0) throw InvalidArgument("region", "disparity region lies outside the image");
  const cv::Rect band = band_for(region, size);
  cv::Mat l, r;
  rect_->rectify_left(raw_left, band, l);
  rect_->rectify_right(raw_right, band, r);
  if (region_out) *region_out = region;
  return match(l, r, band, region);
}

cv::Mat BandDisparity::compute_rectified(const cv::Mat& L, const cv::Mat& R, const cv::Rect& region_in,
                                         cv::Rect* region_out) {
  if (L.size() != R.size() || L.type() != R.type())
    throw InvalidArgument("image", "left and right differ in size or type");
  const cv::Rect region = region_in & cv::Rect(cv::Point(0, 0), L.size());
  if (region.area() == 0) throw InvalidArgument("region", "disparity region lies outside the image");
  const cv::Rect band = band_for(region, L.size());
  if (region_out) *region_out = region;
  return match(L(band), R(band), band, region);
}

void BandDisparity::refine(const std::vector<cv::Point2f>& pts, std::vector<float>& disp, int window_px,
                           float max_row_px, float max_change_px) const {
  if (last_l_.empty()) throw InvariantError("BandDisparity::refine before compute");
  refine_disparities(last_l_, last_band_.tl(), last_r_, last_band_.tl(), pts, disp, window_px, 1, max_row_px, max_change_px);
}

namespace {
// Lucas-Kanade along the rows for points [begin, end); L and R are images or pyramids.
void refine_range(cv::InputArray L, cv::Point lo, cv::InputArray R, cv::Point ro, const std::vector<cv::Point2f>& pts,
                  std::vector<float>& disp, int window_px, int levels, float max_row_px, float max_change_px,
                  std::size_t begin, std::size_t end) {
  if (pts.size() != disp.size()) throw InvalidArgument("disp", "one initial disparity per point");
  if (begin > end || end > pts.size()) throw InvalidArgument("end", "point range outside the points");
  std::vector<cv::Point2f> pl, pr;
  std::vector<std::size_t> idx;
  const cv::Point2f l0(static_cast<float>(lo.x), static_cast<float>(lo.y));
  const cv::Point2f r0(static_cast<float>(ro.x), static_cast<float>(ro.y));
  for (std::size_t i = begin; i < end; ++i) {
    if (std::isnan(disp[i])) continue;
    pl.push_back(pts[i] - l0);
    pr.push_back(pts[i] - r0 - cv::Point2f(disp[i], 0.f));
    idx.push_back(i);
  }
  if (pl.empty()) return;
  std::vector<uchar> status;
  std::vector<float> err;
  lk_flow(L, R, pl, pr, status, err, cv::Size(window_px, window_px), levels,
          cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 20, 0.005),
          cv::OPTFLOW_USE_INITIAL_FLOW, 1e-6);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t k = 0; k < idx.size(); ++k) {
    float& d = disp[idx[k]];
    const cv::Point2f ql = pl[k] + l0, qr = pr[k] + r0;
    const float nd = ql.x - qr.x;
    if (!status[k] || std::abs(qr.y - ql.y) > max_row_px || std::abs(nd - d) > max_change_px || !(nd > 0)) d = nan;
    else d = nd;
  }
}
}  // namespace

void refine_disparities(const cv::Mat& L, cv::Point lo, const cv::Mat& R, cv::Point ro, const std::vector<cv::Point2f>& pts,
                        std::vector<float>& disp, int window_px, int levels, float max_row_px, float max_change_px) {
  refine_range(L, lo, R, ro, pts, disp, window_px, levels, max_row_px, max_change_px, 0, pts.size());
}

void build_lk_pyramid(const cv::Mat& grey, int window_px, int levels, bool derivatives, std::vector<cv::Mat>& pyramid) {
  lk_pyramid(grey, pyramid, cv::Size(window_px, window_px), levels, derivatives);
}

void refine_disparities(const std::vector<cv::Mat>& Lp, cv::Point lo, const std::vector<cv::Mat>& Rp, cv::Point ro,
                        const std::vector<cv::Point2f>& pts, std::vector<float>& disp, int window_px, int levels,
                        float max_row_px, float max_change_px, std::size_t begin, std::size_t end) {
  if (Lp.empty() || Rp.empty()) throw InvalidArgument("pyramid", "empty pyramid (build_lk_pyramid first)");
  refine_range(Lp, lo, Rp, ro, pts, disp, window_px, levels, max_row_px, max_change_px, begin, end);
}

float sample_disparity(const cv::Mat& d, float x, float y, float max_spread) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  if (x0 < 0 || y0 < 0 || x0 + 1 >= d.cols || y0 + 1 >= d.rows) return std::numeric_limits<float>::quiet_NaN();
  const float ax = x - x0, ay = y - y0;
  const float v[4] = {d.at<float>(y0, x0), d.at<float>(y0, x0 + 1), d.at<float>(y0 + 1, x0), d.at<float>(y0 + 1, x0 + 1)};
  const float w[4] = {(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay};
  float sw = 0, s = 0, lo = 1e30f, hi = -1e30f;
  for (int i = 0; i < 4; ++i) {
    if (std::isnan(v[i])) continue;
    sw += w[i];
    s += w[i] * v[i];
    lo = std::min(lo, v[i]);
    hi = std::max(hi, v[i]);
  }
  if (sw <= 1e-6f || hi - lo > max_spread) return std::numeric_limits<float>::quiet_NaN();
  return s / sw;
}

}  // namespace mcscan::stereo
