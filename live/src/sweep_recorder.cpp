#include "sweep_recorder.h"

#include <cstdio>
#include <exception>

namespace mcscan::live {

SweepRecorder::SweepRecorder(UltrasoundSource& us, double t0_s, ultrasound::SequenceWriter& stabilise, ultrasound::SequenceWriter& scan,
                             bool threaded, std::size_t max_queued)
    : us_(us), t0_s_(t0_s), stab_writer_(stabilise), scan_writer_(scan), max_queued_(max_queued) {
  if (threaded) worker_ = std::thread([this] { run(); });
}

SweepRecorder::~SweepRecorder() {
  std::vector<SweepFrame> a, b;
  finish(a, b);
}

std::string SweepRecorder::add(RecordedFrame f) {
  if (!worker_.joinable()) {
    if (error_.empty()) error_ = write(f);
    return error_;
  }
  std::lock_guard<std::mutex> lock(mu_);
  if (!error_.empty()) return error_;
  if (queue_.size() >= max_queued_) {
    error_ = "ultrasound: no image for the camera frames of the last " + std::to_string(queue_.size()) +
             " cycles (the scanner fell behind or stopped sending)";
    return error_;
  }
  queue_.push_back(std::move(f));
  cv_.notify_one();
  return "";
}

void SweepRecorder::finish(std::vector<SweepFrame>& stabilise, std::vector<SweepFrame>& scan) {
  if (worker_.joinable()) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      done_ = true;
    }
    cv_.notify_one();
    worker_.join();
  }
  stabilise = std::move(stab_);
  scan = std::move(scan_);
  stab_.clear();
  scan_.clear();
}

void SweepRecorder::run() {
  std::unique_lock<std::mutex> lock(mu_);
  for (;;) {
    cv_.wait(lock, [&] { return done_ || !queue_.empty(); });
    if (queue_.empty()) return;  // done, all written
    RecordedFrame f = std::move(queue_.front());
    queue_.pop_front();
    lock.unlock();
    const std::string why = write(f);
    lock.lock();
    if (!why.empty() && error_.empty()) error_ = why;
    if (!error_.empty()) queue_.clear();  // no stream: the rest have no image
  }
}

std::string SweepRecorder::write(RecordedFrame& f) {
  UltrasoundFrame uf;
  if (!us_.grab_near(f.t_s, uf)) {
    const std::string why = us_.stop_reason();
    return "ultrasound: " + (why.empty() ? std::string("the stream ended") : why);
  }
  f.sf.image = uf.image;
  // The image's own time (session-relative, s) beside the camera frame's Timestamp: their gap is
  // the pairing error a hardware stream adds.
  char t[32];
  std::snprintf(t, sizeof t, "%.6f", uf.t_s - t0_s_);
  f.sf.fields["UltrasoundTimestamp"] = t;
  try {
    (f.scan ? scan_writer_ : stab_writer_).append(f.sf);
  } catch (const std::exception& e) {
    return std::string("recording the ") + (f.scan ? "scan" : "stabilisation") + " sweep: " + e.what();
  }
  (f.scan ? scan_ : stab_).push_back(std::move(f.sw));
  return "";
}

}  // namespace mcscan::live
