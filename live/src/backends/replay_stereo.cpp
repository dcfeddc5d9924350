// The replay back-end: a recording delivered at its own frame rate in wall-clock time.
#include <chrono>
#include <thread>

#include "mcscan/io/recording.h"
#include "mcscan/rosbag/bag.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/session_clock.h"

namespace mcscan::live {
namespace {

class ReplayStereo : public StereoSource {
 public:
  ReplayStereo(const std::string& spec, const rosbag::StereoTopics& topics) : rec_(rosbag::open_stereo_input(spec, topics)) {}
  const io::StereoCalibration& calibration() const override { return rec_->calibration(); }
  double fps() const override { return rec_->fps(); }

  bool grab(StereoFrame& f, bool need_right) override {
    if (next_ >= rec_->frame_count()) {
      stop_ = "end of the recording " + rec_->source() + " (" + std::to_string(rec_->frame_count()) + " frames)";
      return false;
    }
    cv::Mat right;
    rec_->read(next_, f.left, right);
    if (next_ == 0) start_s_ = session_now_s();
    // Frame i is due at start + i / fps; a reader that falls behind gets it at once.
    const double due_s = start_s_ + static_cast<double>(next_) / rec_->fps();
    const double wait_s = due_s - session_now_s();
    if (wait_s > 0) std::this_thread::sleep_for(std::chrono::duration<double>(wait_s));
    f.index = next_++;
    f.t_s = due_s;
    f.arrival_s = session_now_s();
    if (need_right) f.right = right;
    else f.right.release();
    return true;
  }

  std::string stop_reason() const override { return stop_; }

 private:
  std::unique_ptr<io::Recording> rec_;
  std::size_t next_ = 0;
  double start_s_ = 0;
  std::string stop_;
};

}  // namespace

std::unique_ptr<StereoSource> make_replay_stereo(const std::string& recording, const rosbag::StereoTopics& bag_topics) {
  return std::make_unique<ReplayStereo>(recording, bag_topics);
}

}  // namespace mcscan::live
