// NCC stabilisation measure (paper §3, Fig. 4).
#include "mcscan/ultrasound/ncc.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"

namespace mcscan::ultrasound {
namespace {

cv::Mat to_grey64(const cv::Mat& m) {
  cv::Mat g = m;
  if (m.channels() == 3) cv::cvtColor(m, g, cv::COLOR_BGR2GRAY);
  else if (m.channels() == 4) cv::cvtColor(m, g, cv::COLOR_BGRA2GRAY);
  else if (m.channels() != 1) throw InvalidArgument("image", "expected 1, 3 or 4 channels");
  cv::Mat d;
  g.convertTo(d, CV_64F);
  return d;
}

struct Stats {
  double n = 0, mean = 0, ss = 0;  // ss: sum of squared deviations
};

Stats stats(const cv::Mat& a, const cv::Mat& mask) {
  Stats s;
  double sum = 0, sum2 = 0;
  for (int r = 0; r < a.rows; ++r) {
    const double* pa = a.ptr<double>(r);
    const uchar* pm = mask.empty() ? nullptr : mask.ptr<uchar>(r);
    for (int c = 0; c < a.cols; ++c) {
      if (pm && !pm[c]) continue;
      sum += pa[c];
      sum2 += pa[c] * pa[c];
      s.n += 1;
    }
  }
  if (s.n > 0) {
    s.mean = sum / s.n;
    s.ss = std::max(0.0, sum2 - sum * s.mean);
  }
  return s;
}

bool is_constant(const Stats& s) { return s.ss <= 1e-9 * s.n * std::max(1.0, s.mean * s.mean); }

double ncc_prepared(const cv::Mat& a, const Stats& sa, const cv::Mat& b, const Stats& sb, const cv::Mat& mask) {
  const bool ca = is_constant(sa), cb = is_constant(sb);
  if (ca && cb) return std::numeric_limits<double>::quiet_NaN();  // 0 / 0: undefined, equal or not
  if (ca || cb) return 0.0;
  double cross = 0;
  for (int r = 0; r < a.rows; ++r) {
    const double* pa = a.ptr<double>(r);
    const double* pb = b.ptr<double>(r);
    const uchar* pm = mask.empty() ? nullptr : mask.ptr<uchar>(r);
    for (int c = 0; c < a.cols; ++c)
      if (!pm || pm[c]) cross += (pa[c] - sa.mean) * (pb[c] - sb.mean);
  }
  return std::clamp(cross / std::sqrt(sa.ss * sb.ss), -1.0, 1.0);
}

void check_pair(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask) {
  if (a.empty() || b.empty()) throw InvalidArgument("image", "empty image");
  if (a.size() != b.size()) throw InvalidArgument("image", "images differ in size");
  if (!mask.empty() && (mask.size() != a.size() || mask.type() != CV_8UC1))
    throw InvalidArgument("mask", "must be CV_8UC1 of the image size");
  if (!mask.empty() && cv::countNonZero(mask) == 0) throw InvalidArgument("mask", "selects no pixel");
}

// Eq. (1) is at exhale when pi t / tau - phi = pi/2 + k pi. (Computed here rather than with
// motion::BreathingModel::exhale_frames: the ultrasound module does not link mcscan::motion.)
std::vector<double> exhale_times_frames(const motion::BreathingModel& m, double t0, double t1) {
  std::vector<double> out;
  const double k0 = std::ceil((M_PI * t0 / m.tau_frames - m.phi_rad - M_PI / 2) / M_PI);
  for (double k = k0;; k += 1) {
    const double t = m.tau_frames * (m.phi_rad + M_PI / 2 + k * M_PI) / M_PI;
    if (t > t1 || out.size() > 100000) break;
    if (t >= t0) out.push_back(t);
  }
  return out;
}

void check_model(const motion::BreathingModel& m, const std::string& what) {
  if (!std::isfinite(m.z0_mm) || !std::isfinite(m.b_mm) || !std::isfinite(m.phi_rad))
    throw InvalidArgument(what, "non-finite parameter");
  if (!(m.tau_frames > 0 && std::isfinite(m.tau_frames))) throw InvalidArgument(what + ".tau_frames", "must be > 0");
  if (!(m.fps > 0 && std::isfinite(m.fps))) throw InvalidArgument(what + ".fps", "must be > 0");
  if (m.n < 1 || m.n > 20) throw InvalidArgument(what + ".n", "must be in [1, 20]");
}

}  // namespace

double ncc_raw(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask) {
  check_pair(a, b, mask);
  const cv::Mat ga = to_grey64(a), gb = to_grey64(b);
  return ncc_prepared(ga, stats(ga, mask), gb, stats(gb, mask), mask);
}

double ncc(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask) {
  const double r = ncc_raw(a, b, mask);
  return std::isnan(r) ? r : std::max(0.0, r);
}

ReferenceSpec parse_reference(const std::string& text) {
  ReferenceSpec r;
  if (text == "first") {
    r.kind = ReferenceSpec::Kind::First;
  } else if (text == "exhale") {
    r.kind = ReferenceSpec::Kind::Exhale;
  } else {
    long long v = -1;
    std::size_t used = 0;
    try {
      v = std::stoll(text, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != text.size() || v < 0 || text.empty())
      throw InvalidArgument("reference", "expected a frame index, 'first' or 'exhale', got '" + text + "'");
    r.kind = ReferenceSpec::Kind::Index;
    r.index = static_cast<std::size_t>(v);
  }
  return r;
}

std::string to_string(const ReferenceSpec& r) {
  switch (r.kind) {
    case ReferenceSpec::Kind::First: return "first";
    case ReferenceSpec::Kind::Exhale: return "exhale";
    default: return std::to_string(r.index);
  }
}

std::string format_breathing_model(const motion::BreathingModel& m) {
  std::ostringstream s;
  s.precision(17);
  s << m.z0_mm << " " << m.b_mm << " " << m.tau_frames << " " << m.phi_rad << " " << m.n << " " << m.fps;
  return s.str();
}

motion::BreathingModel parse_breathing_model(const std::string& text, const std::string& what) {
  std::istringstream in(text);
  motion::BreathingModel m;
  if (!(in >> m.z0_mm >> m.b_mm >> m.tau_frames >> m.phi_rad >> m.n >> m.fps))
    throw InvalidArgument(what, "expected 'z0_mm b_mm tau_frames phi_rad n fps', got '" + text + "'");
  std::string extra;
  if (in >> extra) throw InvalidArgument(what, "unexpected '" + extra + "' after 6 values");
  check_model(m, what);
  return m;
}

std::optional<std::size_t> exhale_frame(const Sequence& seq, const std::optional<motion::BreathingModel>& model_in,
                                        std::string* why) {
  auto say = [&](const std::string& s) {
    if (why) *why = s;
  };
  if (seq.frames.empty()) {
    say("the sequence has no frames");
    return std::nullopt;
  }
  std::optional<motion::BreathingModel> model = model_in;
  if (!model) {
    if (auto it = seq.header.find("BreathingModel"); it != seq.header.end()) model = parse_breathing_model(it->second);
  }
  // Ground truth: the first frame with the largest TissueOffset (nullopt if any frame lacks it).
  auto from_ground_truth = [&]() -> std::optional<std::size_t> {
    std::optional<std::size_t> best;
    double best_v = -std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < seq.frames.size(); ++i) {
      const auto it = seq.frames[i].fields.find("TissueOffset");
      if (it == seq.frames[i].fields.end()) return std::nullopt;
      char* end = nullptr;
      const double v = std::strtod(it->second.c_str(), &end);
      if (end == it->second.c_str() || !std::isfinite(v))
        throw InvalidArgument("Seq_Frame" + std::to_string(i) + "_TissueOffset", "not a number: '" + it->second + "'");
      if (v > best_v + 1e-9) best_v = v, best = i;
    }
    return best;
  };
  if (model) {
    double t0 = std::numeric_limits<double>::infinity(), t1 = -t0;
    for (const auto& f : seq.frames)
      if (std::isfinite(f.timestamp_s)) t0 = std::min(t0, f.timestamp_s), t1 = std::max(t1, f.timestamp_s);
    if (std::isfinite(t0)) {
      const double f0 = t0 * model->fps, f1 = t1 * model->fps;
      const auto inside = exhale_times_frames(*model, f0, f1);
      double target = 0;
      if (!inside.empty()) {
        target = inside.front();
      } else {
        // No exhale inside the recording: the data's own ground truth knows better, else the
        // model's exhale nearest to the recording.
        if (auto gt = from_ground_truth()) {
          say("ground truth TissueOffset");
          return gt;
        }
        const auto around = exhale_times_frames(*model, f0 - model->tau_frames, f1 + model->tau_frames);
        double best_d = std::numeric_limits<double>::infinity();
        for (double e : around) {
          const double d = e < f0 ? f0 - e : e - f1;
          if (d < best_d) best_d = d, target = e;
        }
      }
      std::size_t best = 0;
      double best_d = std::numeric_limits<double>::infinity();
      for (std::size_t i = 0; i < seq.frames.size(); ++i) {
        if (!std::isfinite(seq.frames[i].timestamp_s)) continue;
        const double d = std::abs(seq.frames[i].timestamp_s * model->fps - target);
        if (d < best_d) best_d = d, best = i;
      }
      say("model");
      return best;
    }
  }
  const std::optional<std::size_t> best = from_ground_truth();
  if (best) {
    say("ground truth TissueOffset");
    return best;
  }
  say("the sequence has no breathing model (header BreathingModel) and no per-frame ground truth (TissueOffset)");
  return std::nullopt;
}

void NccOptions::validate(int width, int height) const {
  if (roi) {
    const cv::Rect img(0, 0, width, height);
    if (roi->width <= 0 || roi->height <= 0 || (*roi & img) != *roi)
      throw InvalidArgument("roi", "(" + std::to_string(roi->x) + "," + std::to_string(roi->y) + "," +
                                       std::to_string(roi->width) + "," + std::to_string(roi->height) +
                                       ") is not inside the " + std::to_string(width) + "x" +
                                       std::to_string(height) + " image");
  }
  if (!mask.empty()) {
    if (mask.type() != CV_8UC1) throw InvalidArgument("mask", "must be an 8-bit single-channel image");
    if (mask.cols != width || mask.rows != height)
      throw InvalidArgument("mask", std::to_string(mask.cols) + "x" + std::to_string(mask.rows) +
                                        " does not match the " + std::to_string(width) + "x" +
                                        std::to_string(height) + " images");
  }
  if (model) check_model(*model, "model");
}

NccSummary summarize(const std::vector<double>& values) {
  std::vector<double> v;
  for (double x : values)
    if (std::isfinite(x)) v.push_back(x);
  NccSummary s;
  s.frames = v.size();
  if (v.empty()) return s;
  double sum = 0;
  for (double x : v) sum += x;
  s.mean = sum / v.size();
  double ss = 0;
  for (double x : v) ss += (x - s.mean) * (x - s.mean);
  s.std = std::sqrt(ss / v.size());
  std::sort(v.begin(), v.end());
  s.min = v.front();
  const double pos = 0.05 * (v.size() - 1);
  const std::size_t lo = static_cast<std::size_t>(std::floor(pos));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  s.p05 = v[lo] + (pos - lo) * (v[hi] - v[lo]);
  return s;
}

namespace {

// The reference frame of `seq` (whose frames need their fields only, not their images).
void choose_reference(const Sequence& seq, const NccOptions& opt, NccResult& res) {
  if (seq.frames.empty()) throw InvalidArgument("sequence", "has no frames");
  opt.validate(seq.width, seq.height);
  switch (opt.reference.kind) {
    case ReferenceSpec::Kind::First:
      res.reference_frame = 0, res.reference_source = "first";
      break;
    case ReferenceSpec::Kind::Index:
      if (opt.reference.index >= seq.frames.size())
        throw InvalidArgument("reference", "frame " + std::to_string(opt.reference.index) + " out of range (" +
                                               std::to_string(seq.frames.size()) + " frames)");
      res.reference_frame = opt.reference.index, res.reference_source = "index";
      break;
    case ReferenceSpec::Kind::Exhale: {
      std::string why;
      const auto e = exhale_frame(seq, opt.model, &why);
      if (!e) throw InvalidArgument("reference", "exhale: " + why + "; give --reference N or first");
      res.reference_frame = *e, res.reference_source = why;
      break;
    }
  }
}

// Scores frames one at a time against the reference, over the region (roi crop, mask within it).
class Scorer {
 public:
  Scorer(const Sequence& seq, const NccOptions& opt, const cv::Mat& reference_image)
      : rect_(opt.roi ? *opt.roi : cv::Rect(0, 0, seq.width, seq.height)) {
    if (!opt.mask.empty()) mask_ = opt.mask(rect_);
    if (!mask_.empty() && cv::countNonZero(mask_) == 0) throw InvalidArgument("mask", "selects no pixel inside the roi");
    ref_ = to_grey64(reference_image(rect_));
    sref_ = stats(ref_, mask_);
  }
  void score(const SequenceFrame& f, const cv::Mat& image, NccResult& res) const {
    res.timestamp_s.push_back(f.timestamp_s);
    if (f.image_status != "OK" || image.empty()) {
      res.ncc.push_back(std::numeric_limits<double>::quiet_NaN());
      res.ncc_raw.push_back(std::numeric_limits<double>::quiet_NaN());
      return;
    }
    const cv::Mat g = to_grey64(image(rect_));
    const Stats s = stats(g, mask_);
    if (is_constant(s)) ++res.constant_frames;
    const double r = ncc_prepared(ref_, sref_, g, s, mask_);
    if (std::isnan(r)) ++res.undefined_frames;
    if (r < 0) ++res.clamped_frames;
    res.ncc_raw.push_back(r);
    res.ncc.push_back(std::isnan(r) ? r : std::max(0.0, r));
  }

 private:
  cv::Rect rect_;
  cv::Mat mask_, ref_;
  Stats sref_;
};

}  // namespace

NccResult compute_ncc(const Sequence& seq, const NccOptions& opt) {
  NccResult res;
  choose_reference(seq, opt, res);
  const Scorer scorer(seq, opt, seq.frames[res.reference_frame].image);
  for (const SequenceFrame& f : seq.frames) scorer.score(f, f.image, res);
  res.summary = summarize(res.ncc);  // undefined (NaN) frames are left out
  return res;
}

NccResult compute_ncc(SequenceReader& reader, const NccOptions& opt) {
  const Sequence& seq = reader.layout();
  NccResult res;
  choose_reference(seq, opt, res);
  const Scorer scorer(seq, opt, reader.read(res.reference_frame));
  reader.rewind();
  cv::Mat image;
  for (const SequenceFrame& f : seq.frames) {
    if (!reader.next(image)) throw InvariantError("sequence reader: fewer frames than its header lists");
    scorer.score(f, image, res);
  }
  reader.finish();
  res.summary = summarize(res.ncc);
  return res;
}

NccResult compute_ncc(const std::string& path, const NccOptions& opt) {
  SequenceReader reader(path);
  return compute_ncc(reader, opt);
}

}  // namespace mcscan::ultrasound
