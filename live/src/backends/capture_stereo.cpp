// The capture back-end: OpenCV VideoCapture on two devices, one side-by-side device, or a
// GStreamer pipeline. Frame time from the driver (CAP_PROP_POS_MSEC, V4L2's buffer timestamp)
// mapped onto the session clock at the first frame; the wall clock at grab when the driver has none.
#include <opencv2/videoio.hpp>  // constants only; devices via mcscan/io/media.h

#include "mcscan/io/media.h"
#include "mcscan/live/hardware_backends.h"
#include "mcscan/live/session_clock.h"

namespace mcscan::live {
namespace {

io::VideoReader open_device(const std::string& spec, double fps) {
  io::VideoReader cap;
  const bool index = !spec.empty() && spec.find_first_not_of("0123456789") == std::string::npos;
  if (index) cap.open(std::stoi(spec), cv::CAP_ANY);
  else cap.open(spec, cv::CAP_ANY);
  if (!cap.is_open()) throw HardwareError("capture: cannot open '" + spec + "' (device index, /dev/videoN or a video file)");
  if (index) cap.set(cv::CAP_PROP_FPS, fps);
  return cap;
}

class CaptureStereo : public StereoSource {
 public:
  explicit CaptureStereo(const CaptureOptions& o) : o_(o) {
    calib_ = io::read_stereo_calibration(o.calibration_file);
    if (!o.gstreamer.empty()) {
      left_.open(o.gstreamer, cv::CAP_GSTREAMER);
      if (!left_.is_open()) throw HardwareError("capture: cannot open the GStreamer pipeline '" + o.gstreamer + "'");
    } else {
      left_ = open_device(o.left, o.fps);
      if (!o.right.empty()) right_ = open_device(o.right, o.fps);
    }
  }
  const io::StereoCalibration& calibration() const override { return calib_; }
  double fps() const override { return o_.fps; }

  bool grab(StereoFrame& f, bool need_right) override {
    // grab() both first (close in time), then decode.
    const bool ok_l = left_.grab();
    const bool ok_r = !right_.is_open() || right_.grab();
    const double arrival_s = session_now_s();
    if (!ok_l || !ok_r) {
      stop_ = std::string("capture: ") + (!ok_l ? "left" : "right") + " stream ended or the device stopped";
      return false;
    }
    cv::Mat l, r;
    left_.retrieve(l);
    if (right_.is_open()) right_.retrieve(r);
    if (!right_.is_open() && o_.side_by_side) {  // left half | right half
      const int w = l.cols / 2;
      r = l(cv::Rect(w, 0, w, l.rows)).clone();
      l = l(cv::Rect(0, 0, w, l.rows)).clone();
    }
    if (l.size() != calib_.image_size) {
      stop_ = "capture: frame " + std::to_string(l.cols) + "x" + std::to_string(l.rows) + " does not match the calibration's " +
              std::to_string(calib_.image_size.width) + "x" + std::to_string(calib_.image_size.height);
      return false;
    }
    const double driver_ms = left_.get(cv::CAP_PROP_POS_MSEC);
    double t = arrival_s;
    if (driver_ms > 0) {
      if (!have_offset_) {
        offset_s_ = arrival_s - driver_ms / 1000.0;
        have_offset_ = true;
      }
      t = offset_s_ + driver_ms / 1000.0;
    }
    f.index = index_++;
    f.t_s = t;
    f.arrival_s = arrival_s;
    f.left = l;
    if (need_right) f.right = r;
    else f.right.release();
    return true;
  }

  std::string stop_reason() const override { return stop_; }

 private:
  CaptureOptions o_;
  io::StereoCalibration calib_;
  io::VideoReader left_, right_;
  std::size_t index_ = 0;
  double offset_s_ = 0;
  bool have_offset_ = false;
  std::string stop_;
};

}  // namespace

std::unique_ptr<StereoSource> make_capture_stereo(const CaptureOptions& o) {
  o.validate();
  return std::make_unique<CaptureStereo>(o);
}

}  // namespace mcscan::live
