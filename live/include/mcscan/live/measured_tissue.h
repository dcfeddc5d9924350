#pragma once
// tissue_feedback "measured" (issue 13): the online-update region's displacement z along the
// learned direction carries the goal, the model m(t) only bridging the measurement's age and the
// lookahead: z(t) ~ m(t) + r(t), r a line through the residuals r_i = z_i - m(t_i) of the last
// frames. A measurement that disagrees with that line (a highlight or blur spoiling the region's
// tracking) is rejected; without a fresh measurement the residual fades to 0, i.e. the model
// carries the goal again.
#include <cstddef>
#include <deque>
#include <functional>
#include <optional>
#include <utility>

namespace mcscan::live {

struct MeasuredTissueOptions {
  int frames = 3;              // the residual line through the last this many accepted frames (1: a constant)
  double gate_mm = 0.3;        // a residual farther than this from the line's prediction is rejected
  int relock_after = 3;        // ... unless this many in a row disagree: the line restarts from them
  double max_age_frames = 3;   // the line is carried this long after the last accepted frame,
  double fade_frames = 12;     // then fades to the model (residual 0) with this time constant
  double max_residual_mm = 2.5;  // a measurement this far from the model is rejected (the session: 0.8 b)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

class MeasuredTissue {
 public:
  explicit MeasuredTissue(const MeasuredTissueOptions& options = {});
  /// The model's z at a time (frames): the residuals are taken against the model of the moment
  /// (an online update that changes it does not make the goal jump).
  using Model = std::function<double(double)>;
  /// The region's measured z (mm) at t (frames): true when accepted.
  bool add(double t_frames, double z_mm, const Model& model);
  /// The residual r(t) and its slope r' (mm per frame) to add to the model at t; {0, 0} when
  /// nothing was measured yet.
  std::pair<double, double> residual(double t_frames, const Model& model) const;
  std::size_t accepted() const { return accepted_; }
  std::size_t rejected() const { return rejected_; }

 private:
  // value, slope at t of the line through the residuals of `pts` against the model
  static std::pair<double, double> line_at(const std::deque<std::pair<double, double>>& pts, double t, const Model& model);
  MeasuredTissueOptions o_;
  std::deque<std::pair<double, double>> history_;      // accepted (t, z)
  std::deque<std::pair<double, double>> disagreeing_;  // the rejected in a row (t, z)
  std::size_t accepted_ = 0, rejected_ = 0;
};

}  // namespace mcscan::live
