#include "mcscan/motion/motion_estimator.h"


#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <exception>
#include <fmt/format.h>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>
#include <string_view>
#include <utility>

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"
#include "mcscan/io/prefetch.h"
#include "mcscan/motion/farneback.h"
#include "two_threads.h"

namespace mcscan::motion {

void MotionEstimatorSettings::validate() const {
  if (roi.width < 0 || roi.height < 0) throw InvalidArgument("roi", "width and height must be >= 0");
  if (!(auto_roi_fraction > 0.05 && auto_roi_fraction <= 1)) throw InvalidArgument("auto_roi_fraction", "must be in (0.05, 1]");
  if (grid_step_px < 1) throw InvalidArgument("grid_step_px", "must be >= 1");
  if (!(fb_threshold_px > 0)) throw InvalidArgument("fb_threshold_px", "must be > 0");
  if (flow_margin_px < 0) throw InvalidArgument("flow_margin_px", "must be >= 0");
  if (!(fb_pyr_scale > 0 && fb_pyr_scale < 1)) throw InvalidArgument("fb_pyr_scale", "must be in (0, 1)");
  if (fb_levels < 1) throw InvalidArgument("fb_levels", "must be >= 1");
  if (fb_winsize < 3) throw InvalidArgument("fb_winsize", "must be >= 3");
  if (fb_iterations < 1) throw InvalidArgument("fb_iterations", "must be >= 1");
  if (fb_backward_iterations < 1) throw InvalidArgument("fb_backward_iterations", "must be >= 1");
  if (fb_poly_n != 5 && fb_poly_n != 7) throw InvalidArgument("fb_poly_n", "must be 5 or 7");
  if (!(fb_poly_sigma > 0)) throw InvalidArgument("fb_poly_sigma", "must be > 0");
  disparity.validate();
  if (disparity_margin_px < 1) throw InvalidArgument("disparity_margin_px", "must be >= 1");
  if (!(min_texture >= 0)) throw InvalidArgument("min_texture", "must be >= 0");
  if (!(min_valid_ratio >= 0 && min_valid_ratio <= 1)) throw InvalidArgument("min_valid_ratio", "must be in [0, 1]");
  if (min_consistent_points < 1) throw InvalidArgument("min_consistent_points", "must be >= 1");
  if (threads < 0 || threads > 2) throw InvalidArgument("threads", "must be 0 (estimate_motion: the thread budget), 1 or 2");
}

double texture_score(const cv::Mat& image) {
  if (image.empty()) return 0.0;
  cv::Mat g;
  if (image.channels() == 3) cv::cvtColor(image, g, cv::COLOR_BGR2GRAY);
  else g = image;
  cv::Mat gx, gy, mag;
  cv::Sobel(g, gx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(g, gy, CV_32F, 0, 1, 3, 0.125);
  cv::magnitude(gx, gy, mag);
  return cv::mean(mag)[0];
}

namespace {
cv::Mat to_grey(const cv::Mat& m) {
  if (m.channels() == 1) return m;
  cv::Mat g;
  cv::cvtColor(m, g, m.channels() == 4 ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGR2GRAY);
  return g;
}
// Band-pass for tracking: 128 + 2 (I - Gauss(I, sigma)), 8-bit. Keeps the texture, drops shading.
cv::Mat highpass(const cv::Mat& grey, double sigma) {
  if (sigma <= 0) return grey;
  cv::Mat blur, out;
  cv::GaussianBlur(grey, blur, cv::Size(), sigma, sigma, cv::BORDER_REPLICATE);
  cv::addWeighted(grey, 2.0, blur, -2.0, 128.0, out, CV_8U);
  return out;
}
inline cv::Point2f bilinear_flow(const cv::Mat& flow, float x, float y) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const float ax = x - x0, ay = y - y0;
  const auto& a = flow.at<cv::Point2f>(y0, x0);
  const auto& b = flow.at<cv::Point2f>(y0, x0 + 1);
  const auto& c = flow.at<cv::Point2f>(y0 + 1, x0);
  const auto& d = flow.at<cv::Point2f>(y0 + 1, x0 + 1);
  return (1 - ay) * ((1 - ax) * a + ax * b) + ay * ((1 - ax) * c + ax * d);
}

double median_of(std::vector<double>& v) {
  const std::size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  double m = v[k];
  if (v.size() % 2 == 0) m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k)));
  return m;
}
}  // namespace

constexpr int kLkWindow = 11, kLkLevels = 2;  // frame t's row-wise disparity (Lucas-Kanade)
constexpr int kLevel0Bands = 8;  // level 0's expansion is shared in row bands (two threads)

struct MotionEstimator::Impl {
  Impl(const io::StereoCalibration& c, const MotionEstimatorSettings& s)
      : settings(s), rect(c), ref_disp(rect, s.disparity), frame_disp(rect, s.disparity) {}
  MotionEstimatorSettings settings;
  stereo::StereoRectifier rect;
  stereo::BandDisparity ref_disp, frame_disp;
  cv::Rect roi_raw, roi_rect, flow_rect;
  bool automatic = false;
  std::string reason;
  cv::Mat ref_grey, flow_f, flow_b, cur_grey;
  std::vector<cv::Point2f> grid;
  std::vector<Eigen::Vector3d> ref_points;
  bool have_reference = false;
  bool warm = false;
  // scratch
  std::vector<cv::Point2f> cand_pt;
  std::vector<int> cand_idx;
  std::vector<float> cand_d;
  std::vector<float> ref_d;        // reference disparity per grid point
  cv::Point shift{0, 0}, prev_shift{0, 0};           // flow window offset of the current frame (follows the tissue)
  float dmax_ref = 0, dmed_ref = 0;
  cv::Mat right_grey;
  cv::Rect right_window;  // rectified right window the last estimate read (empty: the whole image)
  cv::Rect right_got;     // the same, for the frame whose disparity runs next
  std::vector<double> dx, dy;          // tracking: the 2D motion of the consistent points
  std::vector<double> d3x, d3y, d3z;   // disparity stage: their 3D motion
  // Farneback: the reference is expanded once, frame t once for both flows.
  FarnebackSettings fb;
  FarnebackPyramid ref_pyr, cur_pyr;
  std::vector<cv::Mat> lk_left, lk_right;  // frame t's Lucas-Kanade pyramids (row-wise disparity)
  // The frame submitted last, when its motion was not returned yet (with two threads it is
  // complete once the helper is past that frame's disparity job).
  FrameMotion pending;
  bool has_pending = false;
  // Two threads (settings.threads == 2): hand-overs within a frame, then the helper (last: it is
  // stopped first, its jobs use the members above).
  detail::Event level0, coarse;  // frame t's level-0 / coarse-level expansion is ready
  std::atomic<int> level0_next{0}, level0_done{0};  // level 0's row bands claimed / expanded (by either thread)
  cv::Mat right_copy[2];  // the right pixels the helper's right window reads, by frame parity
  std::size_t frames_submitted = 0;
  double main_wait_s = 0;
  std::unique_ptr<detail::Helper> helper;

  // The flow window follows the tissue: the reference window shifted by the last median motion,
  // kept inside the image.
  cv::Point window_shift() const {
    const cv::Size size = rect.size();
    return {std::clamp(shift.x, -flow_rect.x, size.width - flow_rect.br().x),
            std::clamp(shift.y, -flow_rect.y, size.height - flow_rect.br().y)};
  }
};

MotionEstimator::MotionEstimator(const io::StereoCalibration& calib, const MotionEstimatorSettings& settings) {
  settings.validate();
  impl_ = std::make_unique<Impl>(calib, settings);
  impl_->fb.pyr_scale = settings.fb_pyr_scale;
  impl_->fb.levels = settings.fb_levels;
  impl_->fb.winsize = settings.fb_winsize;
  impl_->fb.poly_n = settings.fb_poly_n;
  impl_->fb.poly_sigma = settings.fb_poly_sigma;
  if (settings.threads >= 2) impl_->helper = std::make_unique<detail::Helper>(detail::may_spin());
}
MotionEstimator::~MotionEstimator() = default;
cv::Rect MotionEstimator::roi_raw() const { return impl_->roi_raw; }
cv::Rect MotionEstimator::roi_rectified() const { return impl_->roi_rect; }
bool MotionEstimator::roi_automatic() const { return impl_->automatic; }
const std::string& MotionEstimator::roi_reason() const { return impl_->reason; }
const stereo::StereoRectifier& MotionEstimator::rectifier() const { return impl_->rect; }
cv::Rect MotionEstimator::right_raw_read() const {
  const cv::Rect image(cv::Point(0, 0), impl_->rect.size());
  if (impl_->settings.sgbm_every_frame || impl_->right_window.empty()) return image;  // SGBM bands: not tracked
  return impl_->rect.raw_right_rect_read(impl_->right_window);
}
cv::Rect MotionEstimator::left_raw_next_read() const {
  const cv::Rect image(cv::Point(0, 0), impl_->rect.size());
  if (impl_->settings.sgbm_every_frame || !impl_->have_reference) return image;  // SGBM bands: not tracked
  return impl_->rect.raw_left_rect_read(impl_->flow_rect + impl_->window_shift());
}
const std::vector<cv::Point2f>& MotionEstimator::grid() const { return impl_->grid; }
const std::vector<Eigen::Vector3d>& MotionEstimator::reference_points() const { return impl_->ref_points; }

void MotionEstimator::set_reference(const cv::Mat& left, const cv::Mat& right) {
  Impl& m = *impl_;
  if (m.helper) m.helper->wait_all();  // a frame's disparity may still run
  m.has_pending = false;
  const auto& s = m.settings;
  const cv::Size size = m.rect.size();
  if (left.size() != size || right.size() != size)
    throw InvalidArgument("image", fmt::format("reference pair is {}x{} / {}x{}, the calibration says {}x{}", left.cols,
                                               left.rows, right.cols, right.rows, size.width, size.height));
  const cv::Rect image(cv::Point(0, 0), size);
  const cv::Rect valid = m.rect.valid_rect();
  if (s.roi.area() > 0) {
    if ((s.roi & image) != s.roi)
      throw InvalidArgument("roi", fmt::format("{},{},{},{} lies outside the {}x{} image", s.roi.x, s.roi.y, s.roi.width,
                                               s.roi.height, size.width, size.height));
    m.roi_raw = s.roi;
    m.roi_rect = m.rect.rectified_rect_of_raw(s.roi) & valid;
    if (m.roi_rect.width < 2 * s.grid_step_px || m.roi_rect.height < 2 * s.grid_step_px)
      throw InvalidArgument("roi", fmt::format("{},{},{},{} is too small or outside the rectified image", s.roi.x, s.roi.y,
                                               s.roi.width, s.roi.height));
    m.automatic = false;
  } else {
    // A well-textured central region: windows over the central 60% of the valid image, score =
    // texture (mean gradient) weighted down by distance from the centre.
    const int w = std::max(4 * s.grid_step_px, static_cast<int>(std::lround(s.auto_roi_fraction * size.width)));
    const int h = std::max(4 * s.grid_step_px, static_cast<int>(std::lround(s.auto_roi_fraction * size.height)));
    const cv::Point2d c(valid.x + valid.width / 2.0, valid.y + valid.height / 2.0);
    const cv::Rect search(static_cast<int>(c.x - 0.3 * valid.width), static_cast<int>(c.y - 0.3 * valid.height),
                          static_cast<int>(0.6 * valid.width), static_cast<int>(0.6 * valid.height));
    cv::Mat area;
    const cv::Rect got = m.rect.rectify_left(left, search | cv::Rect(cv::Point(int(c.x - w / 2.0), int(c.y - h / 2.0)), cv::Size(w, h)), area);
    double best = -1, best_tex = 0;
    int candidates = 0;
    cv::Rect best_r;
    const int sx = std::max(4, w / 4), sy = std::max(4, h / 4);
    for (int y = got.y; y + h <= got.y + got.height; y += sy)
      for (int x = got.x; x + w <= got.x + got.width; x += sx) {
        const cv::Rect r(x, y, w, h);
        const double tex = texture_score(area(r - got.tl()));
        const double dist = std::hypot((x + w / 2.0 - c.x) / valid.width, (y + h / 2.0 - c.y) / valid.height);
        const double score = tex * (1.0 - dist);
        ++candidates;
        if (score > best) { best = score; best_tex = tex; best_r = r; }
      }
    if (candidates == 0) {
      best_r = cv::Rect(int(c.x - w / 2.0), int(c.y - h / 2.0), w, h) & valid;
      best_tex = texture_score(area);
    }
    m.roi_rect = best_r;
    m.roi_raw = m.rect.raw_rect_of_rectified(best_r) & image;
    m.automatic = true;
    m.reason = fmt::format("the most textured of {} central {}x{} windows (texture {:.1f} grey levels/px, weighted towards the centre)",
                           candidates, w, h, best_tex);
  }
  m.flow_rect = cv::Rect(m.roi_rect.x - s.flow_margin_px, m.roi_rect.y - s.flow_margin_px,
                         m.roi_rect.width + 2 * s.flow_margin_px, m.roi_rect.height + 2 * s.flow_margin_px) & image;
  cv::Mat ref;
  m.rect.rectify_left(left, m.flow_rect, ref);
  const cv::Mat ref_raw_grey = to_grey(ref);
  m.ref_grey = highpass(ref_raw_grey, s.highpass_sigma_px).clone();
  const double tex = texture_score(ref_raw_grey(m.roi_rect - m.flow_rect.tl()));
  if (tex < s.min_texture)
    throw InvalidArgument("roi", fmt::format("region {},{},{},{} has no texture to track (score {:.2f} < min_texture {:.2f})",
                                             m.roi_raw.x, m.roi_raw.y, m.roi_raw.width, m.roi_raw.height, tex, s.min_texture));
  // Grid and reference 3D points.
  m.grid.clear();
  m.ref_points.clear();
  const int st = s.grid_step_px;
  for (int y = m.roi_rect.y + st / 2; y < m.roi_rect.y + m.roi_rect.height; y += st)
    for (int x = m.roi_rect.x + st / 2; x < m.roi_rect.x + m.roi_rect.width; x += st) m.grid.emplace_back(float(x), float(y));
  cv::Rect dregion;
  const cv::Mat disp = m.ref_disp.compute(left, right, m.roi_rect, &dregion);
  std::size_t valid_n = 0;
  float dmin = 1e9f, dmax = -1e9f;
  std::vector<float> dref;
  for (const auto& p : m.grid) dref.push_back(stereo::sample_disparity(disp, p.x - dregion.x, p.y - dregion.y));
  if (s.refine_disparity) {
    // Sub-pixel, on the same high-passed images as later frames (consistent P_0 and P_t): the
    // right window has the left window's size, shifted by the median SGBM disparity.
    std::vector<double> v;
    for (float d : dref)
      if (!std::isnan(d)) v.push_back(d);
    if (!v.empty()) {
      int dx = static_cast<int>(std::lround(median_of(v)));
      dx = std::clamp(dx, m.flow_rect.br().x - size.width, m.flow_rect.x);
      cv::Mat rc;
      const cv::Rect got = m.rect.rectify_right(right, m.flow_rect - cv::Point(dx, 0), rc);
      const cv::Mat rhp = highpass(to_grey(rc), s.highpass_sigma_px);
      stereo::refine_disparities(m.ref_grey, m.flow_rect.tl(), rhp, got.tl(), m.grid, dref, 11, 1, 3.0f, 8.0f);
    }
  }
  m.ref_d = dref;
  for (std::size_t i = 0; i < m.grid.size(); ++i) {
    const cv::Point2f& p = m.grid[i];
    const float d = dref[i];
    if (std::isnan(d) || d <= 0) {
      m.ref_points.emplace_back(Eigen::Vector3d::Constant(NAN));
      continue;
    }
    ++valid_n;
    dmin = std::min(dmin, d);
    dmax = std::max(dmax, d);
    m.ref_points.push_back(m.rect.point_cam(p.x, p.y, d));
  }
  const double ratio = m.grid.empty() ? 0.0 : double(valid_n) / double(m.grid.size());
  if (ratio < s.min_valid_ratio)
    throw InvalidArgument("roi", fmt::format("only {:.0f}% of the {} grid points in {},{},{},{} have a disparity (need {:.0f}%): "
                                             "no surface, or outside the disparity range {}..{}",
                                             100 * ratio, m.grid.size(), m.roi_raw.x, m.roi_raw.y, m.roi_raw.width,
                                             m.roi_raw.height, 100 * s.min_valid_ratio, s.disparity.min_disparity,
                                             s.disparity.min_disparity + s.disparity.num_disparities));
  // Later frames search only around the reference range (the tissue moves a few mm).
  const int lo = std::max(0, static_cast<int>(std::floor(dmin)) - s.disparity_margin_px);
  const int span = static_cast<int>(std::ceil(dmax)) + s.disparity_margin_px - lo;
  m.frame_disp.set_range(lo, std::max(16, (span + 15) / 16 * 16));
  m.dmax_ref = dmax;
  {
    std::vector<double> v;
    for (float d : m.ref_d)
      if (!std::isnan(d)) v.push_back(d);
    m.dmed_ref = static_cast<float>(median_of(v));
  }
  m.shift = m.prev_shift = cv::Point(0, 0);
  m.ref_pyr.build(m.ref_grey, m.fb);
  m.flow_f = cv::Mat::zeros(m.ref_grey.size(), CV_32FC2);
  m.flow_b = cv::Mat::zeros(m.ref_grey.size(), CV_32FC2);
  m.warm = false;
  m.right_window = cv::Rect();
  m.have_reference = true;
}


std::optional<FrameMotion> MotionEstimator::submit(const cv::Mat& left, const cv::Mat& right) {
  Impl& m = *impl_;
  if (!m.have_reference) throw InvariantError("MotionEstimator::submit before set_reference");
  const auto& s = m.settings;
  const cv::Size size = m.rect.size();
  if (left.size() != size || right.size() != size)
    throw InvalidArgument("image", fmt::format("frame is {}x{} / {}x{}, the calibration says {}x{}", left.cols, left.rows,
                                               right.cols, right.rows, size.width, size.height));
  FrameMotion out;
  out.grid_points = static_cast<int>(m.grid.size());
  const cv::Point sh = m.window_shift();
  const cv::Rect cur_rect = m.flow_rect + sh;
  bool warm = false;
  if (s.warm_start && m.warm) {
    const cv::Point d = sh - m.prev_shift;  // the window moved: the flows change by -d / +d
    if (d != cv::Point(0, 0)) {
      m.flow_f -= cv::Scalar(d.x, d.y);
      m.flow_b += cv::Scalar(d.x, d.y);
    }
    warm = true;
  }
  // The right window for the row-wise disparity: the left window's size, shifted by the median
  // reference disparity (LK needs equal sizes), rectified only there.
  int rdx = static_cast<int>(std::lround(m.dmed_ref));
  rdx = std::clamp(rdx, cur_rect.br().x - size.width, cur_rect.x);
  auto right_window = [&m, &s, cur_rect, rdx](const cv::Mat& right) {
    if (s.sgbm_every_frame) return;
    cv::Mat rc;
    m.right_got = m.rect.rectify_right(right, cur_rect - cv::Point(rdx, 0), rc);
    m.right_window = m.right_got;
    m.right_grey = highpass(to_grey(rc), s.highpass_sigma_px);
    stereo::build_lk_pyramid(m.right_grey, kLkWindow, kLkLevels, false, m.lk_right);
  };
  auto left_window = [&] {
    cv::Mat cur;
    m.rect.rectify_left(left, cur_rect, cur);
    m.cur_grey = highpass(to_grey(cur), s.highpass_sigma_px);
    m.cur_pyr.prepare(m.cur_grey, m.fb);
  };
  auto left_lk = [&m, &s](const cv::Mat& grey) {
    if (!s.sgbm_every_frame) stereo::build_lk_pyramid(grey, kLkWindow, kLkLevels, true, m.lk_left);
  };
  const int back_iterations = warm ? s.fb_backward_iterations : s.fb_iterations;
  std::optional<FrameMotion> previous;
  auto take_previous = [&] {
    if (m.has_pending) previous = m.pending;
    m.has_pending = false;
  };
  if (m.helper) {
    // Two threads. The helper's queue holds, in order: frame t-1's disparity (posted at the end
    // of the last call), the level-0 expansion and the backward flow, the right window, the
    // left Lucas-Kanade pyramid; this thread prepares the left window, expands the coarser
    // levels and runs the forward flow from them. Level 0 (3/4 of the expansion) is expanded in
    // row bands by both threads, each taking the next band left (so the one that is ahead does
    // more). The same arithmetic in the same order on either thread: the same result bit for bit.
    detail::Helper& h = *m.helper;
    struct Abort {  // on an exception: no job may wait for ever, none may outlive this call's data
      Impl& m;
      bool armed = true;
      ~Abort() {
        if (!armed) return;
        const auto e = std::make_exception_ptr(InvariantError("motion estimate aborted"));
        m.level0.fail(e);
        m.coarse.fail(e);
        m.helper->drain();
      }
    } abort{m};
    auto expand_level0 = [&m] {  // claims row bands of level 0 until none is left
      for (int b; (b = m.level0_next.fetch_add(1)) < kLevel0Bands;) {
        try {
          m.cur_pyr.expand_level(0, b, kLevel0Bands);
        } catch (...) {
          m.level0.fail(std::current_exception());
          throw;
        }
        if (m.level0_done.fetch_add(1) + 1 == kLevel0Bands) m.level0.set();
      }
    };
    m.level0.reset();
    m.coarse.reset();
    m.level0_next = 0;
    m.level0_done = 0;
    left_window();
    const std::uint64_t back = h.post([&m, expand_level0, back_iterations, warm] {
      expand_level0();
      detail::Helper& h = *m.helper;
      farneback_flow(m.cur_pyr, m.ref_pyr, m.flow_b, back_iterations, warm, [&](int k) {
        if (k == m.cur_pyr.levels() - 1 && k > 0) m.coarse.wait(h.spin(), h.event_wait_s());
        if (k == 0) m.level0.wait(h.spin(), h.event_wait_s());
      });
    });
    // The right window after the backward flow (only frame t's disparity needs it), from a copy
    // of the pixels it reads: the caller may reuse `right` once this call returns.
    if (!s.sgbm_every_frame) {
      const cv::Rect read = m.rect.raw_right_rect_read(cur_rect - cv::Point(rdx, 0));
      cv::Mat& copy = m.right_copy[m.frames_submitted % 2];  // the helper may still read last frame's
      copy.create(right.size(), right.type());
      right(read).copyTo(copy(read));
      h.post([right_window, copy] { right_window(copy); });
    }
    h.post([left_lk, grey = m.cur_grey] { left_lk(grey); });  // this thread replaces cur_grey next frame
    try {
      for (int k = m.cur_pyr.levels() - 1; k > 0; --k) m.cur_pyr.expand_level(k);
    } catch (...) {
      m.coarse.fail(std::current_exception());
      throw;
    }
    m.coarse.set();
    // The forward flow's displacement equations in row bands: the helper takes some when it is
    // done with its jobs (after the backward flow and the right window).
    farneback_flow(
        m.ref_pyr, m.cur_pyr, m.flow_f, s.fb_iterations, warm,
        [&](int k) {
          if (k > 0) return;
          expand_level0();
          m.level0.wait(h.spin(), m.main_wait_s);
        },
        [&h](int n, const std::function<void(int)>& body) { h.share(n, body); });
    h.wait(back);
    abort.armed = false;
    take_previous();  // frame t-1's disparity ran before the backward flow
  } else {
    take_previous();
    left_window();
    m.cur_pyr.expand(0, 1);
    farneback_flow(m.ref_pyr, m.cur_pyr, m.flow_f, s.fb_iterations, warm);
    farneback_flow(m.cur_pyr, m.ref_pyr, m.flow_b, back_iterations, warm);
    right_window(right);
    left_lk(m.cur_grey);
  }
  m.warm = true;
  m.prev_shift = sh;
  ++m.frames_submitted;
  // Forward-backward check (window coordinates), then full rectified coordinates.
  m.cand_pt.clear();
  m.cand_idx.clear();
  m.cand_d.clear();
  const float ox = static_cast<float>(m.flow_rect.x), oy = static_cast<float>(m.flow_rect.y);
  const float cx = static_cast<float>(cur_rect.x), cy = static_cast<float>(cur_rect.y);
  const float maxx = static_cast<float>(m.flow_rect.width - 2), maxy = static_cast<float>(m.flow_rect.height - 2);
  const float thr2 = static_cast<float>(s.fb_threshold_px * s.fb_threshold_px);
  m.dx.clear();
  m.dy.clear();
  for (std::size_t i = 0; i < m.grid.size(); ++i) {
    if (std::isnan(m.ref_points[i].x())) continue;
    const cv::Point2f q(m.grid[i].x - ox, m.grid[i].y - oy);
    const cv::Point2f pt = q + m.flow_f.at<cv::Point2f>(static_cast<int>(q.y), static_cast<int>(q.x));
    if (!(pt.x >= 0 && pt.y >= 0 && pt.x < maxx && pt.y < maxy)) continue;
    const cv::Point2f back = pt + bilinear_flow(m.flow_b, pt.x, pt.y) - q;
    if (back.dot(back) > thr2) continue;
    const cv::Point2f full(pt.x + cx, pt.y + cy);
    m.cand_pt.push_back(full);
    m.cand_idx.push_back(static_cast<int>(i));
    m.cand_d.push_back(m.ref_d[i]);
    m.dx.push_back(full.x - m.grid[i].x);
    m.dy.push_back(full.y - m.grid[i].y);
  }
  m.has_pending = true;
  if (static_cast<int>(m.cand_pt.size()) < s.min_consistent_points) {
    out.consistent_points = static_cast<int>(m.cand_pt.size());
    out.consistent_ratio = out.grid_points ? double(out.consistent_points) / out.grid_points : 0.0;
    m.pending = out;
    return previous;
  }
  m.shift = cv::Point(static_cast<int>(std::lround(median_of(m.dx))), static_cast<int>(std::lround(median_of(m.dy))));
  // Disparity at the consistent points only, then 3D and the median: with two threads on the
  // helper, while this thread goes on to frame t + 1 (it needs only the shift above).
  auto disparity_and_3d = [&m, &s, cur_rect, out]() mutable {
    if (!s.sgbm_every_frame) {
      // Lucas-Kanade along the row, seeded with the reference disparity, in the right window above.
      stereo::refine_disparities(m.lk_left, cur_rect.tl(), m.lk_right, m.right_got.tl(), m.cand_pt, m.cand_d, kLkWindow,
                                 kLkLevels, 0.5f, static_cast<float>(s.disparity_margin_px), 0, m.cand_pt.size());
    }
    m.d3x.clear();
    m.d3y.clear();
    m.d3z.clear();
    for (std::size_t k = 0; k < m.cand_pt.size(); ++k) {
      const cv::Point2f& p = m.cand_pt[k];
      const float d = m.cand_d[k];
      if (std::isnan(d) || d <= 0) continue;
      const Eigen::Vector3d delta = m.rect.point_cam(p.x, p.y, d) - m.ref_points[m.cand_idx[k]];
      m.d3x.push_back(delta.x());
      m.d3y.push_back(delta.y());
      m.d3z.push_back(delta.z());
    }
    out.consistent_points = static_cast<int>(m.d3x.size());
    out.consistent_ratio = out.grid_points ? double(out.consistent_points) / out.grid_points : 0.0;
    if (out.consistent_points >= s.min_consistent_points) {
      out.d_mm = Eigen::Vector3d(median_of(m.d3x), median_of(m.d3y), median_of(m.d3z));
      out.valid = out.d_mm.allFinite();
    }
    m.pending = out;
  };
  if (s.sgbm_every_frame) {
    // SGBM over the points' band of this frame's images (used only here): on this thread.
    float x0 = 1e9f, y0 = 1e9f, x1 = -1e9f, y1 = -1e9f;
    for (const auto& p : m.cand_pt) {
      x0 = std::min(x0, p.x); y0 = std::min(y0, p.y); x1 = std::max(x1, p.x); y1 = std::max(y1, p.y);
    }
    const cv::Rect need(static_cast<int>(std::floor(x0)) - 1, static_cast<int>(std::floor(y0)) - 1,
                        static_cast<int>(std::ceil(x1 - x0)) + 3, static_cast<int>(std::ceil(y1 - y0)) + 3);
    cv::Rect dregion;
    const cv::Mat disp = m.frame_disp.compute(left, right, need, &dregion);
    for (std::size_t k = 0; k < m.cand_pt.size(); ++k)
      m.cand_d[k] = stereo::sample_disparity(disp, m.cand_pt[k].x - dregion.x, m.cand_pt[k].y - dregion.y);
    if (s.refine_disparity) m.frame_disp.refine(m.cand_pt, m.cand_d);
    disparity_and_3d();
  } else if (m.helper) {
    m.helper->post(std::move(disparity_and_3d));
  } else {
    disparity_and_3d();
  }
  return previous;
}

std::optional<FrameMotion> MotionEstimator::finish() {
  Impl& m = *impl_;
  if (m.helper) m.helper->wait_all();
  if (!m.has_pending) return std::nullopt;
  m.has_pending = false;
  return m.pending;
}

FrameMotion MotionEstimator::estimate(const cv::Mat& left, const cv::Mat& right) {
  if (impl_->has_pending) throw InvariantError("MotionEstimator::estimate with a submitted frame not finished");
  submit(left, right);
  return *finish();
}

ThreadTimes MotionEstimator::thread_times() const {
  ThreadTimes t;
  if (!impl_->helper) return t;
  t.main_wait_s = impl_->main_wait_s + impl_->helper->waited_s();
  t.helper_idle_s = impl_->helper->idle_s();
  t.helper_wait_s = impl_->helper->event_wait_s();
  t.helper_cpu_s = impl_->helper->cpu_s();
  return t;
}

RecordingMotion estimate_motion(io::Recording& rec, const MotionEstimatorSettings& settings, const ProgressFn& progress,
                                std::size_t max_frames, bool overlap_decode) {
  const std::size_t n = max_frames > 0 ? std::min(max_frames, rec.frame_count()) : rec.frame_count();
  if (n < 2) throw InvalidArgument("recording", fmt::format("{}: {} frames; motion estimation needs at least 2", rec.source(), n));
  // Two cores: the estimator's helper thread, decode on the prefetch thread; OpenCV's own pool
  // is set to one thread meanwhile (its parallel_for_ on the small ROI images cost more than it
  // gave, and it would compete with ours).
  MotionEstimatorSettings s = settings;
  if (s.threads == 0) s.threads = thread_budget(2);
  struct OpenCvThreads {
    int saved = cv::getNumThreads();
    OpenCvThreads() { cv::setNumThreads(1); }
    ~OpenCvThreads() { cv::setNumThreads(saved); }
  } one_opencv_thread;
  MotionEstimator est(rec.calibration(), s);
  cv::Mat left, right;
  rec.read(0, left, right);
  est.set_reference(left, right);
  RecordingMotion out;
  out.roi = est.roi_raw();
  out.roi_automatic = est.roi_automatic();
  out.roi_reason = est.roi_reason();
  out.trace.fps = rec.fps();
  out.trace.source = rec.source();
  // Frames 1.. are decoded on a second thread while the estimator works (decode was half the
  // time of fit-motion); overlap_decode = false reads them in this thread (the baseline).
  std::unique_ptr<io::FramePrefetcher> prefetch;
  if (overlap_decode && n > 1) prefetch = std::make_unique<io::FramePrefetcher>(rec, 1, n);
  out.frames.reserve(n);
  auto record = [&](const FrameMotion& fm) {
    const std::size_t i = out.frames.size();
    out.frames.push_back(fm);
    if (fm.valid) {
      out.trace.t_s.push_back(static_cast<double>(i) / rec.fps());
      out.trace.d_mm.push_back(fm.d_mm);
      out.trace.consistent_points.push_back(fm.consistent_points);
      out.trace.consistent_ratio.push_back(fm.consistent_ratio);
    } else {
      ++out.invalid_frames;
      if (out.invalid_frames <= 5)
        out.trace.warnings.push_back(fmt::format("frame {}: only {} consistent points of {}; frame skipped", i,
                                                 fm.consistent_points, fm.grid_points));
    }
    report(progress, i + 1, n);
  };
  const auto t0 = std::chrono::steady_clock::now();
  const double cpu0 = detail::thread_cpu_s();
  for (std::size_t i = 0; i < n; ++i) {
    if (i > 0) {
      if (prefetch) {
        std::size_t got = 0;
        if (!prefetch->next(got, left, right) || got != i)
          throw InvariantError(fmt::format("{}: frame {} missing from the decoder queue", rec.source(), i));
      } else {
        rec.read(i, left, right);
      }
    }
    if (const auto fm = est.submit(left, right)) record(*fm);  // frame i - 1's motion
  }
  if (const auto fm = est.finish()) record(*fm);
  out.estimate_wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  out.estimate_main_cpu_s = detail::thread_cpu_s() - cpu0;
  out.threads = est.thread_times();
  if (const char* env = std::getenv("MCSCAN_MOTION_WAITS"); env && std::string_view(env) == "1") {
    const ThreadTimes& t = out.threads;
    fmt::print(stderr,
               "motion threads: {} frames in {:.3f} s wall; main {:.3f} s CPU, blocked {:.3f} s; helper {:.3f} s CPU, "
               "idle {:.3f} s, blocked in jobs {:.3f} s\n",
               n, out.estimate_wall_s, out.estimate_main_cpu_s, t.main_wait_s, t.helper_cpu_s, t.helper_idle_s,
               t.helper_wait_s);
  }
  if (out.invalid_frames > 5)
    out.trace.warnings.push_back(fmt::format("{} frames skipped in all (too few consistent points)", out.invalid_frames));
  if (out.invalid_frames * 2 > n)
    throw InvalidArgument("recording", fmt::format("{}: tracking failed in {} of {} frames (too few consistent points in ROI "
                                                   "{},{},{},{}); choose another --roi",
                                                   rec.source(), out.invalid_frames, n, out.roi.x, out.roi.y, out.roi.width,
                                                   out.roi.height));
  return out;
}

}  // namespace mcscan::motion
