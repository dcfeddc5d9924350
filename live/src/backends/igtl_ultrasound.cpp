// The OpenIGTLink ultrasound back-end: a client of PlusServer receiving IMAGE messages of one
// device (default Image_Reference), 8-bit, with their timestamps, on a thread. Other message types
// and devices (TRANSFORM, STATUS, other channels) are skipped. No reconnect once streaming: a
// closed or silent connection ends the stream with a stop reason.
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "igtl_wire.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/session_clock.h"

namespace mcscan::live {
namespace {

class IgtlUltrasound : public UltrasoundSource {
 public:
  explicit IgtlUltrasound(const IgtlOptions& o) : o_(o), where_(o.host + ":" + std::to_string(o.port)) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(o.connect_timeout_s);
    std::string why;
    while ((fd_ = igtl_wire::connect_to(o.host, o.port, why)) < 0) {
      if (std::chrono::steady_clock::now() > until)
        throw HardwareError("OpenIGTLink: cannot connect to " + where_ + " within " + std::to_string(o.connect_timeout_s) +
                            " s: " + why + " (is PlusServer running with an OpenIGTLink server on that port?)");
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    spdlog::info("igtl: connected to {} (device {})", where_, o.device);
    reader_ = std::thread([this] { read_loop(); });
  }

  ~IgtlUltrasound() override {
    quit_ = true;
    if (reader_.joinable()) reader_.join();
    if (fd_ >= 0) close(fd_);
  }

  bool grab(UltrasoundFrame& f) override {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [&] { return !frames_.empty() || !stop_.empty(); });
    if (frames_.empty()) return false;
    igtl_wire::ImageFrame fr = std::move(frames_.front());
    frames_.pop_front();
    f.index = index_++;
    f.t_s = to_session_s(fr.timestamp_s);
    f.image = fr.image;
    return true;
  }

  // Waits until a frame at or after t_s (less half a frame period) has arrived -- at most three
  // periods, in case the scanner's clock is off -- then takes the one nearest t_s and drops the
  // older ones: the queue never delays the pairing of an image with its camera frame and pose.
  bool grab_near(double t_s, UltrasoundFrame& f) override {
    std::unique_lock<std::mutex> lock(mu_);
    const double target_utc = t_s + session_epoch_s();
    auto late_enough = [&] { return !frames_.empty() && frames_.back().timestamp_s >= target_utc - 0.5 * period_s_; };
    cv_.wait_for(lock, std::chrono::duration<double>(std::min(o_.timeout_s, 3.0 * period_s_)),
                 [&] { return late_enough() || !stop_.empty(); });
    if (frames_.empty()) cv_.wait(lock, [&] { return !frames_.empty() || !stop_.empty(); });
    if (frames_.empty() || !stop_.empty()) return false;  // a lost connection ends the stream now
    std::size_t best = 0;
    for (std::size_t i = 1; i < frames_.size(); ++i)
      if (std::abs(frames_[i].timestamp_s - target_utc) < std::abs(frames_[best].timestamp_s - target_utc)) best = i;
    // Older images go; the chosen one stays (a copy is handed out): erasing it too would ratchet
    // every later pairing one image period late once one camera frame came late.
    igtl_wire::ImageFrame fr = frames_[best];
    frames_.erase(frames_.begin(), frames_.begin() + static_cast<std::ptrdiff_t>(best));
    f.index = index_++;
    f.t_s = to_session_s(fr.timestamp_s);
    f.image = fr.image;
    return true;
  }

  std::string stop_reason() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return stop_;
  }

 private:
  void fail(const std::string& why) {
    std::lock_guard<std::mutex> lock(mu_);
    if (stop_.empty()) stop_ = "OpenIGTLink " + where_ + ": " + why;
    cv_.notify_all();
  }

  // One message; returns "" or why the stream ends.
  std::string read_one() {
    auto header = igtl::MessageHeader::New();
    header->InitPack();
    // Poll in short slices so that the destructor can stop the thread.
    double silent_s = 0;
    int r;
    while ((r = igtl_wire::read_exact(fd_, header->GetPackPointer(), header->GetPackSize(), 0.1)) == -1) {
      if (quit_) return "closed by the client";
      silent_s += 0.1;
      if (silent_s >= o_.timeout_s) return "no message for " + std::to_string(o_.timeout_s) + " s (server silent)";
    }
    if (r == 0) return "connection closed by the server";
    if (r < 0) return "receive error";
    header->Unpack();
    const std::size_t body = header->GetBodySizeToRead();
    const std::string type = header->GetDeviceType();
    const std::string device = header->GetDeviceName();
    if (type != "IMAGE" || device != o_.device) {
      std::vector<char> skip(body);
      if (body > 0 && igtl_wire::read_exact(fd_, skip.data(), body, o_.timeout_s) != 1) return "connection lost in a message";
      return "";
    }
    auto img = igtl::ImageMessage::New();
    img->SetMessageHeader(header);
    img->AllocatePack();
    if (igtl_wire::read_exact(fd_, img->GetPackBodyPointer(), img->GetPackBodySize(), o_.timeout_s) != 1)
      return "connection lost in an IMAGE message";
    if (!(img->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) return "IMAGE message failed its CRC or could not be unpacked";
    if (img->GetScalarType() != igtl::ImageMessage::TYPE_UINT8)
      return "IMAGE scalar type " + std::to_string(img->GetScalarType()) + ", expected 8-bit unsigned (B-mode)";
    int nx, ny, nz;
    img->GetDimensions(nx, ny, nz);
    const int nc = img->GetNumComponents();
    if (nz != 1 || nx <= 0 || ny <= 0 || (nc != 1 && nc != 3 && nc != 4))
      return "IMAGE of " + std::to_string(nx) + "x" + std::to_string(ny) + "x" + std::to_string(nz) + " with " +
             std::to_string(nc) + " components (expected a 2D frame, 1, 3 or 4 components)";
    const cv::Mat view(ny, nx, CV_8UC(nc), img->GetScalarPointer());
    igtl_wire::ImageFrame fr;
    fr.device = device;
    auto ts = igtl::TimeStamp::New();
    img->GetTimeStamp(ts);
    fr.timestamp_s = ts->GetTimeStamp();
    if (nc == 1) fr.image = view.clone();
    else cv::cvtColor(view, fr.image, nc == 3 ? cv::COLOR_RGB2GRAY : cv::COLOR_RGBA2GRAY);
    std::lock_guard<std::mutex> lock(mu_);
    if (last_stamp_s_ > 0) {
      const double dt = fr.timestamp_s - last_stamp_s_;
      if (dt > 1e-3 && dt < 1.0) period_s_ = 0.8 * period_s_ + 0.2 * dt;  // the scanner's frame period
    }
    last_stamp_s_ = fr.timestamp_s;
    frames_.push_back(std::move(fr));
    if (frames_.size() > 8) frames_.pop_front();  // the session is slower than the scanner: keep the newest
    cv_.notify_all();
    return "";
  }

  void read_loop() {
    while (!quit_) {
      const std::string why = read_one();
      if (!why.empty()) {
        if (!quit_) spdlog::error("igtl: {}: {}", where_, why);
        fail(why);
        return;
      }
    }
  }

  IgtlOptions o_;
  std::string where_;
  int fd_ = -1;
  std::atomic<bool> quit_{false};
  std::thread reader_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<igtl_wire::ImageFrame> frames_;
  std::size_t index_ = 0;
  double period_s_ = 0.04, last_stamp_s_ = 0;  // under mu_
  std::string stop_;
};

}  // namespace

std::unique_ptr<UltrasoundSource> make_igtl_ultrasound_impl(const IgtlOptions& o) {
  return std::make_unique<IgtlUltrasound>(o);
}

}  // namespace mcscan::live
