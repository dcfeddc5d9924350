#include "mcscan/io/recording_writer.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <opencv2/videoio.hpp>  // constants only
#include <thread>

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"
#include "mcscan/core/version.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/media.h"

namespace fs = std::filesystem;

namespace mcscan::io {

StreamFormat parse_stream_format(const std::string& name) {
  if (name == "video") return StreamFormat::Video;
  if (name == "png") return StreamFormat::Png;
  if (name == "mjpeg") return StreamFormat::Mjpeg;
  throw InvalidArgument("format", "unknown stream format '" + name + "' (valid: video, png, mjpeg)");
}

std::string to_string(StreamFormat format) {
  return format == StreamFormat::Video ? "video" : format == StreamFormat::Png ? "png" : "mjpeg";
}

void RecordingWriterOptions::validate() const {
  if (dir.empty()) throw InvalidArgument("dir", "must not be empty");
  if (!std::isfinite(fps) || fps <= 0 || fps > 1000) throw InvalidArgument("fps", "must be in (0, 1000]");
  if (manifest_every == 0) throw InvalidArgument("manifest_every", "must be >= 1");
  if (scene && !scene.IsMap() && !scene.IsNull()) throw InvalidArgument("scene", "must be a YAML map");
}

namespace {

// One stream (left or right) encoded by its own thread from a short queue.
class StreamWorker {
 public:
  StreamWorker(std::string name, std::string path, StreamFormat format, double fps, cv::Size size, bool grey)
      : name_(std::move(name)), path_(std::move(path)), format_(format) {
    if (format_ == StreamFormat::Mjpeg) {
      // Lossy, where exact pixels are not needed: FFmpeg's Motion-JPEG at OpenCV's default bit
      // rate (fps x width x height bits/s), intra-only like the lossless ones (seeks stay exact).
      writer_.open(path_, cv::CAP_FFMPEG, VideoWriter::fourcc('M', 'J', 'P', 'G'), fps, size, !grey);
      if (!writer_.is_open())
        throw FileError(path_, "cannot open a Motion-JPEG video writer (OpenCV built without FFmpeg?); use --format png");
    } else if (format_ == StreamFormat::Video) {
      // Lossless intra-only codecs in AVI: bit-exact round trip and byte-identical files for
      // identical frames (checked in tests/io). Matroska is not byte-reproducible (random UIDs).
      // Chosen for decode speed (decode is part of fit-motion's pipeline) as well as losslessness;
      // measured by bench_pipeline (docs/performance.md). Colour: HuffYUV in RGB24 (FFV1 decodes
      // 2.8x slower). Grey: uncompressed 8-bit (Y800): decodes 7x faster than FFV1 and 9x faster
      // than colour HuffYUV, encodes 45x faster than FFV1; 405 KB a 720x576 frame (HuffYUV colour
      // 691 KB, FFV1 grey 157 KB; PNG grey 177 KB but 3.5x slower to decode).
      const int fourcc = grey ? VideoWriter::fourcc('Y', '8', '0', '0') : VideoWriter::fourcc('H', 'F', 'Y', 'U');
      writer_.open(path_, cv::CAP_FFMPEG, fourcc, fps, size, !grey);
      if (!writer_.is_open())
        throw FileError(path_, std::string("cannot open a ") + (grey ? "raw grey (Y800)" : "HuffYUV") +
                                   " video writer (OpenCV built without FFmpeg?); use --format png");
    } else {
      std::error_code ec;
      fs::create_directories(path_, ec);
      if (ec) throw FileError(path_, "cannot create image folder: " + ec.message());
    }
    // Encoding overlaps the caller on a second core; with a one-thread budget (evaluate
    // --threads-per-job 1, taskset -c N) the caller encodes each frame itself (the same bytes).
    if (thread_budget(2) > 1) thread_ = std::thread([this] { run(); });
  }
  ~StreamWorker() { close(); }

  void push(const cv::Mat& frame) {
    if (!thread_.joinable()) {
      if (error_.empty()) encode(frame);
      if (!error_.empty()) throw FileError(path_, error_);
      return;
    }
    std::unique_lock<std::mutex> lock(mutex_);
    cv_.wait(lock, [this] { return queue_.size() < kCapacity || !error_.empty(); });
    if (!error_.empty()) throw FileError(path_, error_);
    queue_.push_back(frame.clone());
    cv_.notify_all();
  }
  // Waits until everything queued is on disk; throws if the worker failed.
  void flush() {
    std::unique_lock<std::mutex> lock(mutex_);
    cv_.wait(lock, [this] { return (queue_.empty() && !busy_) || !error_.empty(); });
    if (!error_.empty()) throw FileError(path_, error_);
  }
  void close() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (closed_) return;
      closed_ = true;
      cv_.notify_all();
    }
    if (thread_.joinable()) thread_.join();
    if (writer_.is_open()) writer_.release();
  }
  std::size_t written() const { return written_.load(); }
  std::string error() {
    std::lock_guard<std::mutex> lock(mutex_);
    return error_;
  }

 private:
  static constexpr std::size_t kCapacity = 4;

  void run() {
    for (;;) {
      cv::Mat frame;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        cv_.wait(lock, [this] { return !queue_.empty() || closed_; });
        if (queue_.empty()) return;  // closed and drained
        frame = std::move(queue_.front());
        queue_.pop_front();
        busy_ = true;
      }
      encode(frame);
      std::lock_guard<std::mutex> lock(mutex_);
      if (!error_.empty()) return;
    }
  }

  // Writes one frame; a failure goes to error_ (the frame is not counted).
  void encode(const cv::Mat& frame) {
    std::string err;
    try {
      if (format_ != StreamFormat::Png) {
        writer_.write(frame);
      } else {
        // Encoded in memory, written to a temporary name and renamed: a killed run never leaves a
        // half-written PNG under a frame's name, and a full disk is an error here.
        char name[32];
        std::snprintf(name, sizeof name, "%06zu.png", written_.load());
        write_image_atomic((fs::path(path_) / name).string(), frame, /*sync=*/false);
      }
    } catch (const cv::Exception& e) {
      err = e.what();
    } catch (const Error& e) {
      err = e.what();
    }
    std::lock_guard<std::mutex> lock(mutex_);
    busy_ = false;
    if (!err.empty()) error_ = err;
    else ++written_;
    cv_.notify_all();
  }

  std::string name_, path_;
  StreamFormat format_;
  VideoWriter writer_;
  std::thread thread_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<cv::Mat> queue_;
  bool busy_ = false, closed_ = false;
  std::string error_;
  std::atomic<std::size_t> written_{0};
};

}  // namespace

struct RecordingWriter::Impl {
  RecordingWriterOptions options;
  StereoCalibration calib;
  std::string left_name, right_name;
  std::unique_ptr<StreamWorker> left, right;
  std::size_t queued = 0;
  bool finished = false;

  void write_manifest(std::size_t frame_count, bool complete) const {
    YAML::Emitter out;
    out << YAML::BeginMap;
    out << YAML::Key << "format" << YAML::Value << "mcscan-recording";
    out << YAML::Key << "version" << YAML::Value << 1;
    out << YAML::Key << "complete" << YAML::Value << complete;
    out << YAML::Key << "fps" << YAML::Value << options.fps;
    out << YAML::Key << "frame_count" << YAML::Value << frame_count;
    out << YAML::Key << "image_width" << YAML::Value << calib.image_size.width;
    out << YAML::Key << "image_height" << YAML::Value << calib.image_size.height;
    out << YAML::Key << "color" << YAML::Value << (options.grey ? "grey" : "bgr");
    out << YAML::Key << "calibration" << YAML::Value << "calibration.yaml";
    out << YAML::Key << "left" << YAML::Value << left_name;
    out << YAML::Key << "right" << YAML::Value << right_name;
    if (!options.ground_truth.empty()) out << YAML::Key << "ground_truth" << YAML::Value << options.ground_truth;
    out << YAML::Key << "source" << YAML::Value << (options.source.empty() ? std::string("mcscan ") + kVersion : options.source);
    if (options.scene && options.scene.IsMap()) out << YAML::Key << "scene" << YAML::Value << options.scene;
    out << YAML::EndMap;
    write_text_atomic((fs::path(options.dir) / "recording.yaml").string(), std::string(out.c_str()) + "\n",
                      /*sync=*/complete);
  }
  std::size_t on_disk() const { return std::min(left->written(), right->written()); }
};

namespace {

// OpenCV's VideoWriter reports no write errors (a full disk loses frames silently): read the
// finished file back (its index and its last frame) before the manifest may say complete.
void verify_video(const std::string& path, std::size_t frames) {
  VideoReader cap;
  if (!cap.open(path, cv::CAP_FFMPEG)) throw FileError(path, "cannot read the finished video back (disk full?)");
  const double n = cap.get(cv::CAP_PROP_FRAME_COUNT);
  if (!(n >= 0) || static_cast<std::size_t>(n) != frames)
    throw FileError(path, "the finished video has " + std::to_string(static_cast<long long>(n)) + " of " +
                              std::to_string(frames) + " frames (disk full?)");
  cv::Mat last;
  if (frames > 0 && (!cap.set(cv::CAP_PROP_POS_FRAMES, static_cast<double>(frames - 1)) || !cap.read(last) || last.empty()))
    throw FileError(path, "the last frame (" + std::to_string(frames - 1) + ") of the finished video cannot be decoded (disk full?)");
}

}  // namespace

RecordingWriter::RecordingWriter(const RecordingWriterOptions& options, const StereoCalibration& calibration)
    : impl_(std::make_unique<Impl>()) {
  options.validate();
  calibration.validate();
  impl_->options = options;
  impl_->calib = calibration;
  std::error_code ec;
  fs::create_directories(options.dir, ec);
  if (ec) throw FileError(options.dir, "cannot create folder: " + ec.message());
  const bool video = options.format != StreamFormat::Png;
  impl_->left_name = video ? "left.avi" : "left/%06d.png";
  impl_->right_name = video ? "right.avi" : "right/%06d.png";
  write_stereo_calibration((fs::path(options.dir) / "calibration.yaml").string(), calibration);
  impl_->write_manifest(0, false);
  const fs::path d(options.dir);
  impl_->left = std::make_unique<StreamWorker>("left", (d / (video ? "left.avi" : "left")).string(), options.format,
                                               options.fps, calibration.image_size, options.grey);
  impl_->right = std::make_unique<StreamWorker>("right", (d / (video ? "right.avi" : "right")).string(),
                                                options.format, options.fps, calibration.image_size, options.grey);
}

RecordingWriter::~RecordingWriter() {
  if (!impl_ || impl_->finished) return;
  try {
    impl_->left->close();
    impl_->right->close();
    impl_->write_manifest(impl_->on_disk(), false);
  } catch (...) {
    // destructor: the manifest keeps its last state
  }
}

void RecordingWriter::write(const cv::Mat& left, const cv::Mat& right) {
  if (impl_->finished) throw InvariantError("RecordingWriter::write after finish()");
  const int type = impl_->options.grey ? CV_8UC1 : CV_8UC3;
  for (const cv::Mat* m : {&left, &right}) {
    if (m->size() != impl_->calib.image_size || m->type() != type)
      throw InvalidArgument(m == &left ? "left" : "right",
                            "frame must be " + std::to_string(impl_->calib.image_size.width) + "x" +
                                std::to_string(impl_->calib.image_size.height) + (impl_->options.grey ? " grey" : " BGR") +
                                " 8-bit");
  }
  impl_->left->push(left);
  impl_->right->push(right);
  ++impl_->queued;
  if (impl_->queued % impl_->options.manifest_every == 0) impl_->write_manifest(impl_->on_disk(), false);
}

void RecordingWriter::finish() {
  if (impl_->finished) return;
  impl_->left->flush();
  impl_->right->flush();
  impl_->left->close();
  impl_->right->close();
  if (impl_->on_disk() != impl_->queued)
    throw FileError(impl_->options.dir, "only " + std::to_string(impl_->on_disk()) + " of " +
                                            std::to_string(impl_->queued) + " frames were written");
  if (impl_->options.format != StreamFormat::Png) {
    const fs::path d(impl_->options.dir);
    verify_video((d / "left.avi").string(), impl_->queued);
    verify_video((d / "right.avi").string(), impl_->queued);
  }
  impl_->write_manifest(impl_->queued, true);
  impl_->finished = true;
}

std::size_t RecordingWriter::frames_queued() const { return impl_->queued; }
const std::string& RecordingWriter::dir() const { return impl_->options.dir; }

}  // namespace mcscan::io
