// The measured tissue displacement that carries the goal (tissue_feedback "measured", issue 13).
#include "mcscan/live/measured_tissue.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "mcscan/core/error.h"

namespace mcscan::live {

void MeasuredTissueOptions::validate() const {
  if (frames < 1 || frames > 25) throw InvalidArgument("tissue_feedback_frames", "must be in [1, 25] frames (got " + std::to_string(frames) + ")");
  if (!(gate_mm > 0)) throw InvalidArgument("tissue_feedback_gate_mm", "must be > 0 mm");
  if (relock_after < 1) throw InvalidArgument("relock_after", "must be >= 1");
  if (!(max_age_frames >= 0)) throw InvalidArgument("max_age_frames", "must be >= 0");
  if (!(fade_frames > 0)) throw InvalidArgument("fade_frames", "must be > 0");
  if (!(max_residual_mm > 0)) throw InvalidArgument("max_residual_mm", "must be > 0 mm");
}

MeasuredTissue::MeasuredTissue(const MeasuredTissueOptions& options) : o_(options) { o_.validate(); }

std::pair<double, double> MeasuredTissue::line_at(const std::deque<std::pair<double, double>>& pts, double t, const Model& model) {
  const double n = static_cast<double>(pts.size());
  double tm = 0, rm = 0;
  for (const auto& [ti, zi] : pts) tm += ti / n, rm += (zi - model(ti)) / n;
  double stt = 0, str = 0;
  for (const auto& [ti, zi] : pts) stt += (ti - tm) * (ti - tm), str += (ti - tm) * (zi - model(ti) - rm);
  const double slope = stt > 1e-9 ? str / stt : 0.0;
  return {rm + slope * (t - tm), slope};
}

bool MeasuredTissue::add(double t, double z, const Model& model) {
  const double m = model(t);
  if (!std::isfinite(t) || !std::isfinite(z) || !std::isfinite(m)) throw InvalidArgument("measured tissue", "t, z and the model must be finite");
  const double r = z - m;
  if (std::abs(r) > o_.max_residual_mm) {  // farther from the model than a breath departs from it
    ++rejected_;
    return false;
  }
  // A stale line (no accepted frame for a while) restarts; a fresh one gates the new residual.
  if (!history_.empty() && t - history_.back().first > o_.max_age_frames + o_.fade_frames) history_.clear();
  if (!history_.empty() && std::abs(r - line_at(history_, t, model).first) > o_.gate_mm) {
    ++rejected_;
    disagreeing_.emplace_back(t, z);
    if (static_cast<int>(disagreeing_.size()) < o_.relock_after) return false;
    // They disagree with the line but agree with each other: the line was wrong (or the tissue
    // left it); it restarts from them.
    double lo = 1e300, hi = -1e300;
    for (const auto& [ti, zi] : disagreeing_) lo = std::min(lo, zi - model(ti)), hi = std::max(hi, zi - model(ti));
    if (hi - lo > 2.0 * o_.gate_mm) {
      disagreeing_.pop_front();
      return false;
    }
    history_.assign(disagreeing_.begin(), disagreeing_.end());
    disagreeing_.clear();
  } else {
    disagreeing_.clear();
    history_.emplace_back(t, z);
  }
  ++accepted_;
  while (static_cast<int>(history_.size()) > o_.frames) history_.pop_front();
  return true;
}

std::pair<double, double> MeasuredTissue::residual(double t, const Model& model) const {
  if (history_.empty()) return {0.0, 0.0};
  const double age = t - history_.back().first;
  if (age <= o_.max_age_frames) return line_at(history_, t, model);
  // Past max_age the line's value fades to 0: the model carries the goal again, without a jump.
  const double v = line_at(history_, history_.back().first + o_.max_age_frames, model).first *
                   std::exp(-(age - o_.max_age_frames) / o_.fade_frames);
  return {v, -v / o_.fade_frames};
}

}  // namespace mcscan::live
