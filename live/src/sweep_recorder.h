#pragma once
// The sweeps' recorder: pairs each recorded camera frame with its B-mode image and appends both to
// the stabilise or scan sequence. With a streaming scanner it runs on its own thread, so the
// real-time cycle never waits for an image (it arrives a frame or more after the camera's); the
// simulator's image is taken at once, in order, on the caller's thread.
#include <condition_variable>
#include <cstddef>
#include <deque>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "mcscan/live/backends.h"
#include "mcscan/live/phases.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::live {

struct RecordedFrame {
  bool scan = false;  // scan sweep, else stabilisation
  double t_s = 0;     // the camera frame's time (session clock)
  ultrasound::SequenceFrame sf;
  SweepFrame sw;
};

class SweepRecorder {
 public:
  /// `t0_s` the session's start (the images' times are written session-relative); at most
  /// `max_queued` frames wait for their image before recording stops ("the scanner fell behind").
  SweepRecorder(UltrasoundSource& us, double t0_s, ultrasound::SequenceWriter& stabilise, ultrasound::SequenceWriter& scan,
                bool threaded, std::size_t max_queued = 50);
  ~SweepRecorder();
  SweepRecorder(const SweepRecorder&) = delete;
  SweepRecorder& operator=(const SweepRecorder&) = delete;

  /// Queues (threaded) or writes a frame; "" or why recording has stopped.
  std::string add(RecordedFrame f);
  /// Writes what is queued (a lost stream drops the rest) and stops the thread; the sweeps' frames.
  void finish(std::vector<SweepFrame>& stabilise, std::vector<SweepFrame>& scan);

 private:
  std::string write(RecordedFrame& f);
  void run();

  UltrasoundSource& us_;
  double t0_s_;
  ultrasound::SequenceWriter &stab_writer_, &scan_writer_;
  std::size_t max_queued_;
  std::vector<SweepFrame> stab_, scan_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<RecordedFrame> queue_;
  std::string error_;
  bool done_ = false;
  std::thread worker_;
};

}  // namespace mcscan::live
