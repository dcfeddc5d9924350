// The learn phase (live/src/phase_learn.cpp) on the simulator: it asks the camera for only the
// right-image pixels the motion estimator reads (StereoSource::set_right_region) and, with the
// estimate in line, for only the left pixels it reads (set_left_read_hint); the learned motion is
// the one learned from whole images.
#include <opencv2/imgproc.hpp>
#include <cstdlib>
#include <optional>
#include <string>

#include "mcscan/live/phases.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;

namespace {

// Passes frames through and records the right-region hints; `forward` false keeps them from
// the simulator (whole right images, the reference run).
class HintRecorder : public StereoSource {
 public:
  HintRecorder(StereoSource& s, bool forward) : s_(s), forward_(forward) {}
  const io::StereoCalibration& calibration() const override { return s_.calibration(); }
  double fps() const override { return s_.fps(); }
  bool real_time() const override { return s_.real_time(); }
  bool grab(StereoFrame& frame, bool need_right) override {
    if (!s_.grab(frame, need_right)) return false;
    if (!s_.left_has(cv::Rect(cv::Point(0, 0), frame.left.size()))) ++left_partial_frames;
    if (forward_ && !hint_.empty() && !frame.right.empty()) {
      // Black outside the hint (the renderer's region is the hint grown to 16 px).
      cv::Mat grey;
      cv::cvtColor(frame.right, grey, cv::COLOR_BGR2GRAY);
      cv::Mat outside(grey.size(), CV_8U, cv::Scalar(255));
      cv::Rect grown(hint_.x / 16 * 16, hint_.y / 16 * 16, 0, 0);
      grown.width = std::min(grey.cols, (hint_.br().x + 15) / 16 * 16) - grown.x;
      grown.height = std::min(grey.rows, (hint_.br().y + 15) / 16 * 16) - grown.y;
      outside(grown).setTo(0);
      lit_outside += cv::countNonZero(grey & outside);
      ++hinted_frames;
    }
    return true;
  }
  void set_right_region(const cv::Rect& raw) override {
    hints.push_back(raw);
    hint_ = raw;
    if (forward_) s_.set_right_region(raw);
  }
  void set_left_read_hint(const std::optional<std::vector<cv::Rect>>& rects) override {
    left_hints.push_back(rects);
    if (forward_) s_.set_left_read_hint(rects);
  }
  bool left_has(const cv::Rect& rect) const override { return s_.left_has(rect); }
  void complete_left(StereoFrame& frame) override {
    ++left_completions;
    s_.complete_left(frame);
  }
  std::vector<cv::Rect> hints;
  std::vector<std::optional<std::vector<cv::Rect>>> left_hints;
  int hinted_frames = 0;
  int lit_outside = 0;
  int left_completions = 0;
  int left_partial_frames = 0;

 private:
  StereoSource& s_;
  bool forward_;
  cv::Rect hint_;
};

LearnResult learn(const std::filesystem::path& out, bool forward, HintRecorder** recorder, SessionMetrics& m,
                  std::unique_ptr<HintRecorder>& keep, SimSetup& sim) {
  SessionConfig c = test::short_session_config(out);
  sim = make_sim_setup(c);
  keep = std::make_unique<HintRecorder>(*sim.camera, forward);
  *recorder = keep.get();
  Backends b = sim.backends(/*with_truth=*/false);
  b.camera = keep.get();
  SessionContext ctx{c, sim.inputs, b, out, m};
  ctx.fps = sim.camera->fps();
  return learn_motion(ctx);
}

// The phase learned twice on the same simulator: with the hints withheld (whole images) and
// forwarded; both must complete.
struct TwoLearns {
  test::TempDir a_dir, b_dir;
  SessionMetrics ma, mb;
  HintRecorder *ra = nullptr, *rb = nullptr;
  std::unique_ptr<HintRecorder> ka, kb;
  SimSetup sa, sb;
  LearnResult whole, part;
  TwoLearns() {
    whole = learn(a_dir.path(), /*forward=*/false, &ra, ma, ka, sa);
    part = learn(b_dir.path(), /*forward=*/true, &rb, mb, kb, sb);
  }
  bool ok() const { return !whole.stop && !part.stop; }
  // The same frames, the same motion (bit for bit): the estimator read only delivered pixels.
  void expect_same_motion() const {
    EXPECT_EQ(part.frames, whole.frames);
    EXPECT_EQ(part.fit.fit.model.tau_frames, whole.fit.fit.model.tau_frames);
    EXPECT_EQ(part.fit.fit.model.b_mm, whole.fit.fit.model.b_mm);
    EXPECT_EQ(part.fit.fit.model.z0_mm, whole.fit.fit.model.z0_mm);
    EXPECT_EQ(part.fit.pca.direction_cam, whole.fit.pca.direction_cam);
    EXPECT_EQ(part.peak_mm, whole.peak_mm);
    EXPECT_EQ(cv::norm(part.ref_right, whole.ref_right, cv::NORM_INF), 0.0);  // the plan's pair: whole
  }
};

}  // namespace

TEST(LearnPhase, RendersOnlyTheRightPixelsTheEstimatorReadsAndLearnsTheSameMotion) {
  const TwoLearns two;
  ASSERT_TRUE(two.ok());
  const LearnResult& whole = two.whole;
  const HintRecorder* rb = two.rb;
  // The hint was given (a region much smaller than the image), kept while the tissue moved, and
  // cleared at the end of the phase.
  ASSERT_GE(rb->hints.size(), 2u);
  const cv::Rect first = rb->hints.front();
  EXPECT_GT(first.area(), 0);
  EXPECT_LT(first.area(), 720 * 576 / 3);
  EXPECT_LE(rb->hints.size(), 6u) << "the hint should move rarely";
  EXPECT_TRUE(rb->hints.back().empty());
  EXPECT_GT(rb->hinted_frames, static_cast<int>(whole.frames) / 2);
  EXPECT_EQ(rb->lit_outside, 0) << "the simulator rendered right pixels outside the region";
  two.expect_same_motion();
  EXPECT_TRUE(two.mb.warnings.empty() || two.mb.warnings.size() == two.ma.warnings.size());
}

namespace {
// MCSCAN_THREADS for the scope (thread_budget reads it).
struct ThreadsEnv {
  explicit ThreadsEnv(const char* v) {
    if (const char* had = std::getenv("MCSCAN_THREADS")) saved = had;
    setenv("MCSCAN_THREADS", v, 1);
  }
  ~ThreadsEnv() {
    if (saved) setenv("MCSCAN_THREADS", saved->c_str(), 1);
    else unsetenv("MCSCAN_THREADS");
  }
  std::optional<std::string> saved;
};
}  // namespace

// One thread (taskset -c N): each frame is estimated before the next is rendered, so the left
// image is shaded only in the flow window the next estimate reads; the peak frame is completed.
// The same motion, the same peak and reference images to the byte as with whole images.
TEST(LearnPhase, OneThreadShadesOnlyTheLeftPixelsTheEstimatorReadsAndLearnsTheSameMotion) {
  ThreadsEnv one("1");
  const TwoLearns two;
  ASSERT_TRUE(two.ok());
  const LearnResult &whole = two.whole, &part = two.part;
  const HintRecorder *ra = two.ra, *rb = two.rb;
  EXPECT_EQ(ra->left_partial_frames, 0);
  // Every frame after the reference hinted (one rect, a small part of the image), the hint
  // cleared at the end; most frames shaded in part, a few completed (new peaks).
  ASSERT_GE(rb->left_hints.size(), whole.frames);
  for (std::size_t i = 0; i + 1 < rb->left_hints.size(); ++i) {
    ASSERT_TRUE(rb->left_hints[i].has_value()) << i;
    ASSERT_EQ(rb->left_hints[i]->size(), 1u) << i;
    EXPECT_LT(rb->left_hints[i]->front().area(), 720 * 576 / 3) << i;
  }
  EXPECT_FALSE(rb->left_hints.back().has_value());
  EXPECT_GT(rb->left_partial_frames, static_cast<int>(whole.frames) / 2);
  EXPECT_GT(rb->left_completions, 0);
  EXPECT_LT(rb->left_completions, static_cast<int>(whole.frames) / 2);
  two.expect_same_motion();
  EXPECT_EQ(part.roi, whole.roi);
  ASSERT_FALSE(part.peak_left.empty());
  EXPECT_EQ(cv::norm(part.peak_left, whole.peak_left, cv::NORM_INF), 0.0) << "the online region's check reads it whole";
  EXPECT_EQ(cv::norm(part.ref_left, whole.ref_left, cv::NORM_INF), 0.0);
  EXPECT_EQ(two.mb.warnings, two.ma.warnings);
}
