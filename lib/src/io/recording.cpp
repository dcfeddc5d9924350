#include "mcscan/io/recording.h"

#include <spdlog/spdlog.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <optional>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>  // constants only
#include <vector>

#include "mcscan/core/error.h"
#include "mcscan/io/image.h"
#include "mcscan/io/media.h"
#include "mcscan/io/raw_avi.h"
#include "mcscan/io/yaml_fields.h"

namespace fs = std::filesystem;

namespace mcscan::io {

namespace {

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

bool is_image_file(const fs::path& p) {
  static const char* exts[] = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm"};
  const std::string e = lower(p.extension().string());
  return std::any_of(std::begin(exts), std::end(exts), [&](const char* x) { return e == x; });
}

// Makes an 8-bit 1- or 3-channel image; `what` names the file for messages.
void check_8bit(cv::Mat& m, const std::string& what) {
  if (m.depth() != CV_8U) throw FileError(what, "only 8-bit images are supported (got depth " + std::to_string(m.depth()) + ")");
  if (m.channels() == 4) cv::cvtColor(m, m, cv::COLOR_BGRA2BGR);
  if (m.channels() != 1 && m.channels() != 3) throw FileError(what, "unsupported channel count " + std::to_string(m.channels()));
}

// A sequence of frames from a video file or a list of image files.
class FrameSource {
 public:
  virtual ~FrameSource() = default;
  virtual std::size_t count() const = 0;
  // Decodes frame i into `out`, reusing its buffer when the size matches.
  virtual void read(std::size_t i, cv::Mat& out) = 0;
  virtual const std::string& name() const = 0;
  virtual double fps() const { return 0.0; }
  /// For a stream that may have been cut short: counts only the frames that decode (a prefix, at
  /// most `up_to`).
  virtual void count_decodable(std::size_t up_to) = 0;
  /// The frames are stored grey and read() writes them straight into `out` (no conversion, so
  /// the recording hands the caller's buffer to read() instead of copying).
  virtual bool grey_native() const { return false; }
};

// A raw grey AVI (the recording writer's grey streams) read without the codec module.
class RawAviSource : public FrameSource {
 public:
  explicit RawAviSource(std::unique_ptr<RawGreyAvi> avi) : avi_(std::move(avi)), count_(avi_->count()) {}
  std::size_t count() const override { return count_; }
  double fps() const override { return avi_->fps(); }
  const std::string& name() const override { return avi_->path(); }
  void count_decodable(std::size_t up_to) override { count_ = std::min(count_, up_to); }  // opened only when whole
  bool grey_native() const override { return true; }
  void read(std::size_t i, cv::Mat& out) override {
    if (i >= count_) throw FileError(name(), "frame " + std::to_string(i) + " out of range (" + std::to_string(count_) + " frames)");
    avi_->read(i, out);
  }

 private:
  std::unique_ptr<RawGreyAvi> avi_;
  std::size_t count_;
};

class VideoSource : public FrameSource {
 public:
  explicit VideoSource(std::string path) : path_(std::move(path)) {
    if (!fs::exists(path_)) throw FileError(path_, "video file not found");
    cap_.open(path_, cv::CAP_FFMPEG);
    if (!cap_.is_open()) cap_.open(path_, cv::CAP_ANY);
    if (!cap_.is_open()) throw FileError(path_, "cannot open as a video");
    fps_ = cap_.get(cv::CAP_PROP_FPS);
    const double n = cap_.get(cv::CAP_PROP_FRAME_COUNT);
    if (n >= 1 && n < 1e9) {
      count_ = static_cast<std::size_t>(n);
      indexed_ = true;
    } else {  // no index (e.g. an aborted recording): count by decoding
      cv::Mat f;
      while (cap_.read(f)) ++count_;
      cap_.release();
      cap_.open(path_, cv::CAP_FFMPEG);
    }
  }
  std::size_t count() const override { return count_; }
  double fps() const override { return fps_; }
  const std::string& name() const override { return path_; }
  void count_decodable(std::size_t up_to) override {
    cap_.release();
    cap_.open(path_, cv::CAP_FFMPEG);
    if (!cap_.is_open()) throw FileError(path_, "cannot open as a video");
    cv::Mat f;
    count_ = 0;
    while (count_ < up_to && cap_.grab() && cap_.retrieve(f) && !f.empty()) ++count_;
    indexed_ = false;  // an incomplete file: its index (if any) is not to be trusted for seeking
    cap_.release();
    cap_.open(path_, cv::CAP_FFMPEG);
    next_ = 0;
  }
  void read(std::size_t i, cv::Mat& out) override {
    if (i >= count_) throw FileError(path_, "frame " + std::to_string(i) + " out of range (" + std::to_string(count_) + " frames)");
    if (i != next_) {
      if (indexed_) {
        cap_.set(cv::CAP_PROP_POS_FRAMES, static_cast<double>(i));
        next_ = i;
      } else {  // no index (a killed writer's file): seeking fails; reopen and decode up to frame i
        if (i < next_) {
          cap_.release();
          cap_.open(path_, cv::CAP_FFMPEG);
          next_ = 0;
        }
        for (; next_ < i; ++next_)
          if (!cap_.grab()) throw FileError(path_, "cannot decode frame " + std::to_string(next_));
      }
    }
    if (!cap_.read(out) || out.empty()) throw FileError(path_, "cannot decode frame " + std::to_string(i));
    ++next_;
    check_8bit(out, path_);
  }

 private:
  std::string path_;
  VideoReader cap_;
  std::size_t count_ = 0, next_ = 0;
  bool indexed_ = false;  // the container has a frame index: seeking works
  double fps_ = 0.0;
};

class ImageListSource : public FrameSource {
 public:
  ImageListSource(std::string name, std::vector<std::string> files) : name_(std::move(name)), files_(std::move(files)) {}
  std::size_t count() const override { return files_.size(); }
  const std::string& name() const override { return name_; }
  void count_decodable(std::size_t up_to) override {  // frames are written whole (temporary + rename)
    if (files_.size() > up_to) files_.resize(up_to);
    while (!files_.empty() && load_image(files_.back(), cv::IMREAD_UNCHANGED).empty()) files_.pop_back();
  }
  void read(std::size_t i, cv::Mat& out) override {
    if (i >= files_.size()) throw FileError(name_, "frame " + std::to_string(i) + " out of range");
    out = read_image(files_[i], cv::IMREAD_UNCHANGED);  // FileError naming the file when it cannot be read
    check_8bit(out, files_[i]);
  }

 private:
  std::string name_;
  std::vector<std::string> files_;
};

}  // namespace

std::optional<FramePattern> parse_frame_pattern(const std::string& spec) {
  FramePattern fp;
  bool found = false;
  std::string* out = &fp.prefix;
  for (std::size_t i = 0; i < spec.size(); ++i) {
    if (spec[i] != '%') {
      *out += spec[i];
      continue;
    }
    if (i + 1 < spec.size() && spec[i + 1] == '%') {  // "%%": a literal '%'
      *out += '%';
      ++i;
      continue;
    }
    // "%d", "%6d", "%06d" (also i/u): the frame number; anything else is an ordinary character.
    std::size_t j = i + 1;
    const bool zero = j < spec.size() && spec[j] == '0';
    if (zero) ++j;
    int width = 0;
    while (j < spec.size() && std::isdigit(static_cast<unsigned char>(spec[j])) && width < 100) width = width * 10 + (spec[j++] - '0');
    if (j < spec.size() && (spec[j] == 'd' || spec[j] == 'i' || spec[j] == 'u') && width <= 32) {
      if (found) throw InvalidArgument("pattern", "'" + spec + "' has more than one frame-number conversion (%d)");
      found = true;
      fp.width = width;
      fp.zero_pad = zero;
      out = &fp.suffix;
      i = j;
      continue;
    }
    *out += '%';
  }
  if (!found) return std::nullopt;
  return fp;
}

std::string FramePattern::file(std::size_t i) const {
  std::string n = std::to_string(i);
  if (n.size() < static_cast<std::size_t>(width)) n.insert(0, static_cast<std::size_t>(width) - n.size(), zero_pad ? '0' : ' ');
  return prefix + n + suffix;
}

namespace {

// `spec` relative to `base`: a video file, an image folder, or a frame pattern ("left/%06d.png",
// parsed by parse_frame_pattern; `base` and any other '%' are taken literally).
std::unique_ptr<FrameSource> open_source(const fs::path& base, const std::string& spec, const std::string& manifest,
                                         const std::string& key) {
  if (spec.empty()) throw FileError(manifest, "key '" + key + "' is empty");
  std::optional<FramePattern> pattern;
  try {
    pattern = parse_frame_pattern(spec);
  } catch (const InvalidArgument& e) {
    throw FileError(manifest, "key '" + key + "': " + e.what());
  }
  auto resolve = [&](const std::string& s) { return fs::path(s).is_absolute() ? fs::path(s) : base / s; };
  if (pattern) {
    std::vector<std::string> files;
    // Frames are numbered from 0 (or from 1 when there is no frame 0) without gaps.
    const std::size_t start = fs::exists(resolve(pattern->file(0))) ? 0 : 1;
    for (std::size_t i = start;; ++i) {
      const fs::path f = resolve(pattern->file(i));
      if (!fs::exists(f)) break;
      files.push_back(f.string());
    }
    const std::string shown = resolve(spec).string();
    if (files.empty())
      throw FileError(manifest, "key '" + key + "': no images match the pattern '" + shown + "' (looked for " +
                                    resolve(pattern->file(0)).string() + " and " + resolve(pattern->file(1)).string() + ")");
    return std::make_unique<ImageListSource>(shown, std::move(files));
  }
  const fs::path p = resolve(spec);
  if (!fs::exists(p)) throw FileError(manifest, "key '" + key + "': '" + p.string() + "' not found");
  if (fs::is_directory(p)) {
    std::vector<std::string> files;
    for (const auto& e : fs::directory_iterator(p))
      if (e.is_regular_file() && is_image_file(e.path())) files.push_back(e.path().string());
    std::sort(files.begin(), files.end());
    if (files.empty()) throw FileError(manifest, "key '" + key + "': folder '" + p.string() + "' has no images");
    return std::make_unique<ImageListSource>(p.string(), std::move(files));
  }
  if (is_image_file(p)) throw FileError(manifest, "key '" + key + "': '" + p.string() + "' is one image, not a stream (give a folder or a %d pattern)");
  // Raw grey AVIs are read directly (MCSCAN_RAW_AVI=0: through the codec module like any video).
  const char* raw = std::getenv("MCSCAN_RAW_AVI");
  if (!(raw && std::string(raw) == "0"))
    if (auto avi = RawGreyAvi::open(p.string())) return std::make_unique<RawAviSource>(std::move(avi));
  return std::make_unique<VideoSource>(p.string());
}

class FolderRecording : public Recording {
 public:
  std::size_t frame_count() const override { return frames_; }
  double fps() const override { return fps_; }
  const StereoCalibration& calibration() const override { return calib_; }
  const std::string& source() const override { return source_; }
  std::optional<std::string> ground_truth_path() const override { return ground_truth_; }

  void read(std::size_t i, cv::Mat& left, cv::Mat& right) override {
    if (i >= frames_)
      throw FileError(source_, "frame " + std::to_string(i) + " out of range (" + std::to_string(frames_) + " frames)");
    // Decoded into reused buffers; converted to grey (when stored as grey or asked for) into the
    // caller's buffers, which are reused too when their size matches.
    const bool grey = grey_ || want_grey_;
    if (side_by_side_) {
      left_->read(i, both_);
      if (both_.cols != 2 * calib_.image_size.width || both_.rows != calib_.image_size.height)
        throw FileError(left_->name(), "frame " + std::to_string(i) + " has size " + std::to_string(both_.cols) + "x" +
                                           std::to_string(both_.rows) + ", expected the first frame's size");
      deliver(both_.colRange(0, both_.cols / 2), left, grey);
      deliver(both_.colRange(both_.cols / 2, both_.cols), right, grey);
    } else if (left_->grey_native() && right_->grey_native()) {  // straight into the caller's buffers
      left_->read(i, left);
      right_->read(i, right);
      check_size(left, left_->name(), i);
      check_size(right, right_->name(), i);
    } else {
      left_->read(i, raw_left_);
      right_->read(i, raw_right_);
      check_size(raw_left_, left_->name(), i);
      check_size(raw_right_, right_->name(), i);
      deliver(raw_left_, left, grey);
      deliver(raw_right_, right, grey);
    }
  }
  void set_grey(bool grey) override { want_grey_ = grey; }

  void open(const fs::path& manifest_path);

 private:
  void check_size(const cv::Mat& m, const std::string& name, std::size_t i) const {
    if (m.size() != calib_.image_size)
      throw FileError(name, "frame " + std::to_string(i) + " is " + std::to_string(m.cols) + "x" + std::to_string(m.rows) +
                                " but the calibration (image_width/image_height) says " +
                                std::to_string(calib_.image_size.width) + "x" + std::to_string(calib_.image_size.height));
  }

  static void deliver(const cv::Mat& raw, cv::Mat& out, bool grey) {
    if (grey && raw.channels() == 3) cv::cvtColor(raw, out, cv::COLOR_BGR2GRAY);
    else raw.copyTo(out);
  }

  std::string source_;
  StereoCalibration calib_;
  cv::Mat raw_left_, raw_right_, both_;  // decoder buffers (reused)
  bool want_grey_ = false;
  std::unique_ptr<FrameSource> left_, right_;
  bool side_by_side_ = false, grey_ = false;
  std::size_t frames_ = 0;
  double fps_ = 0.0;
  std::optional<std::string> ground_truth_;
};

void FolderRecording::open(const fs::path& manifest_path) {
  const std::string manifest = manifest_path.string();
  source_ = manifest_path.parent_path().string();
  const fs::path base = manifest_path.parent_path();
  YAML::Node root;
  try {
    root = YAML::LoadFile(manifest);
  } catch (const YAML::Exception& e) {
    throw FileError(manifest, std::string("cannot parse YAML: ") + e.what());
  }
  if (!root.IsMap()) throw FileError(manifest, "must be a YAML map (keys calibration, left/right or side_by_side)");
  const YamlFields fields(manifest);
  auto get_string = [&](const char* key) {
    std::string v;
    fields.get(root, key, v);
    return v;
  };

  bool complete = true;
  fields.get(root, "complete", complete);
  std::optional<std::size_t> declared_count;
  if (std::size_t n = 0; fields.get(root, "frame_count", n)) declared_count = n;
  if (!complete && declared_count && *declared_count == 0)  // killed before its first frame
    throw FileError(manifest, "recording has no frames (complete: false, frame_count: 0: the run stopped before its first frame)");

  // Streams.
  const bool has_lr = root["left"] || root["right"];
  if (root["side_by_side"] && has_lr) throw FileError(manifest, "give either 'left' and 'right' or 'side_by_side', not both");
  if (root["side_by_side"]) {
    side_by_side_ = true;
    left_ = open_source(base, get_string("side_by_side"), manifest, "side_by_side");
  } else {
    if (!root["left"]) throw FileError(manifest, "missing key 'left' (or 'side_by_side')");
    if (!root["right"]) throw FileError(manifest, "missing key 'right'");
    left_ = open_source(base, get_string("left"), manifest, "left");
    right_ = open_source(base, get_string("right"), manifest, "right");
  }
  if (root["color"]) {
    const std::string c = lower(get_string("color"));
    if (c != "bgr" && c != "grey" && c != "gray") throw FileError(manifest, "key 'color' must be bgr or grey (got '" + c + "')");
    grey_ = c != "bgr";
  }

  // Frame counts: equal streams; the manifest's frame_count must agree. A recording that was cut
  // short (complete: false, e.g. a killed run) is read up to the frames every stream has whole:
  // its videos are counted by decoding (a killed writer leaves no index and maybe a partial frame).
  if (!complete) {
    const std::size_t up_to = declared_count.value_or(std::numeric_limits<std::size_t>::max());
    left_->count_decodable(up_to);
    if (right_) right_->count_decodable(up_to);
  }
  std::size_t available = left_->count();
  if (right_ && right_->count() != left_->count()) {
    if (complete)
      throw FileError(manifest, "left has " + std::to_string(left_->count()) + " frames (" + left_->name() +
                                    ") but right has " + std::to_string(right_->count()) + " (" + right_->name() + ")");
    available = std::min(left_->count(), right_->count());
  }
  frames_ = available;
  if (declared_count) {
    const std::size_t n = *declared_count;
    if (complete && n != available)
      throw FileError(manifest, "key 'frame_count' says " + std::to_string(n) + " frames but the streams have " +
                                    std::to_string(available));
    // Incomplete: the frames the manifest counts that every stream has whole (the writer counts
    // only frames already handed to the streams, the streams may hold more).
    if (!complete) frames_ = std::min(n, available);
  }
  if (!complete)
    spdlog::warn("{}: recording is incomplete (complete: false); reading its first {} frames", manifest, frames_);
  if (frames_ == 0) throw FileError(manifest, "recording has no frames");

  // fps: manifest, else the video's.
  if (!fields.get(root, "fps", fps_)) fps_ = left_->fps();
  if (!(fps_ > 0 && fps_ <= 1000))
    throw FileError(manifest, "missing or bad key 'fps' (needed for image streams; got " + std::to_string(fps_) + ")");

  // First frames give the image size; the calibration must agree.
  cv::Mat l0, r0;
  left_->read(0, l0);
  cv::Size size = l0.size();
  if (side_by_side_) {
    if (l0.cols % 2 != 0) throw FileError(left_->name(), "side-by-side frame width " + std::to_string(l0.cols) + " is odd");
    size = cv::Size(l0.cols / 2, l0.rows);
  } else {
    right_->read(0, r0);
    if (r0.size() != l0.size())
      throw FileError(manifest, "left frames are " + std::to_string(l0.cols) + "x" + std::to_string(l0.rows) + " (" +
                                    left_->name() + ") but right frames are " + std::to_string(r0.cols) + "x" +
                                    std::to_string(r0.rows) + " (" + right_->name() + ")");
  }
  if (root["image_width"] && root["image_height"]) {
    cv::Size declared;
    fields.get(root, "image_width", declared.width);
    fields.get(root, "image_height", declared.height);
    if (declared != size)
      throw FileError(manifest, "keys 'image_width'/'image_height' say " + std::to_string(declared.width) + "x" +
                                    std::to_string(declared.height) + " but frames are " + std::to_string(size.width) +
                                    "x" + std::to_string(size.height));
  }

  if (!root["calibration"]) throw FileError(manifest, "missing key 'calibration'");
  std::vector<std::string> calib_files;
  const YAML::Node cn = root["calibration"];
  auto resolve = [&](const std::string& s) { return (fs::path(s).is_absolute() ? fs::path(s) : base / s).string(); };
  if (cn.IsSequence()) {
    for (const auto& n : cn) {
      if (!n.IsScalar()) throw FileError(manifest, "key 'calibration' must be a file name or a list of file names");
      calib_files.push_back(resolve(n.as<std::string>()));
    }
  } else {
    calib_files.push_back(resolve(get_string("calibration")));
  }
  for (const auto& f : calib_files)
    if (!fs::exists(f)) throw FileError(manifest, "key 'calibration': '" + f + "' not found");
  calib_ = read_stereo_calibration(calib_files, size);
  if (calib_.image_size != size) {
    std::string all;
    for (const auto& f : calib_files) all += (all.empty() ? "" : " + ") + f;
    throw FileError(all, "calibration image size (image_width/image_height) " + std::to_string(calib_.image_size.width) +
                             "x" + std::to_string(calib_.image_size.height) + " does not match the frames (" +
                             std::to_string(size.width) + "x" + std::to_string(size.height) + ", " + left_->name() + ")");
  }

  if (root["ground_truth"]) {
    const std::string gt = resolve(get_string("ground_truth"));
    if (!fs::exists(gt)) throw FileError(manifest, "key 'ground_truth': '" + gt + "' not found");
    ground_truth_ = gt;
  }
}

}  // namespace

std::unique_ptr<Recording> open_recording(const std::string& path) {
  fs::path p(path);
  try {
    if (!fs::exists(p)) throw FileError(path, "recording not found");
    if (fs::is_directory(p)) {
      const fs::path m = p / "recording.yaml";
      if (!fs::exists(m))
        throw FileError(path, "folder has no recording.yaml (write one with calibration and left/right or side_by_side "
                              "keys, see docs/formats.md)");
      p = m;
    }
    auto rec = std::make_unique<FolderRecording>();
    rec->open(p);
    return rec;
  } catch (const fs::filesystem_error& e) {  // a name the file system refuses, e.g. too long (fuzz_recording)
    throw FileError(p.string(), std::string("a file it names cannot be looked up: ") + e.what());
  }
}

}  // namespace mcscan::io
