// Marker tracking at the endoscope's 720x576 as the session runs it (MarkerTracker::track on BGR
// frames, frame to frame), in images per WALL second, with the machine load printed. Target
// (issue 16): >= 200 Hz on one core on real photos. Pin to one core for the one-core figure:
//
//   taskset -c 1 build/bin/bench_tracking [--repeats R] [--visp DIR]
//
// Inputs (nothing depends on the working directory):
//  - real: the ViSP grid photos (Debian visp-images-data, ViSP-images/calibration/grid36-0*.pgm,
//    640x480, 6x6 dots, datasets/markers/visp_grid36.yaml; intrinsics calibrated from the photos
//    with tracking::calibrate_from_dot_grids), each placed centred on a 720x576
//    canvas (40 px left/right, 48 px top/bottom of the photo's median grey; no rescaling) and
//    moved on a breathing-like path (sub-pixel translation up to 12 x 9 px, bilinear): 25 frames
//    a photo;
//  - rendered: 6x6 grids (tracking::draw_marker) over dark tissue speckles at 720x576, 0-70 deg
//    off axis, 25 frames moving on the same kind of path.
// Modes, interleaved within each repeat (medians over the repeats):
//  - ours: one MarkerTracker over the sequence (each dot refined around its previous centre, else
//    a window search, else the whole image: the session's mode);
//  - full: the same tracker with use_roi = false (a whole-image search every frame);
//  - stock OpenCV (the baseline; every 5th frame, it keeps no state): cv::findCirclesGrid on the
//    whole grey image with its default SimpleBlobDetector, then cv::solvePnP (IPPE): what the
//    tracker did before it had its own blob search.
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "mcscan/io/media.h"
#include "wall_bench.h"
#include "mcscan/tracking/marker.h"

namespace fs = std::filesystem;
using namespace mcscan;

namespace {

using bench::cpu_s;
using bench::cpus;
using bench::load;
using bench::median;
using bench::now_s;

constexpr int kFrames = 25;  // one breathing cycle a sequence
constexpr std::size_t kStockEvery = 5;  // the stock baseline (up to ~1 s a speckled frame) on every 5th frame
cv::Point2d path_px(int k) {
  const double s = std::sin(2.0 * M_PI * k / kFrames);
  return {12.0 * s, 9.0 * std::sin(2.0 * M_PI * k / kFrames + 0.7)};
}

// A 640x480 photo centred on a 720x576 canvas of its median grey, moved by path_px(k), BGR.
std::vector<cv::Mat> photo_sequence(const cv::Mat& photo) {
  std::vector<uchar> v(photo.begin<uchar>(), photo.end<uchar>());
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  const double fill = v[v.size() / 2];
  std::vector<cv::Mat> out;
  for (int k = 0; k < kFrames; ++k) {
    const cv::Point2d d = path_px(k);
    const cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, (720 - photo.cols) / 2 + d.x, 0, 1, (576 - photo.rows) / 2 + d.y);
    cv::Mat grey, bgr;
    cv::warpAffine(photo, grey, m, cv::Size(720, 576), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(fill));
    cv::cvtColor(grey, bgr, cv::COLOR_GRAY2BGR);
    out.push_back(bgr);
  }
  return out;
}

// A 6x6 grid seen `deg` off its normal over 600 dark speckles, moving on path_px, BGR 720x576.
std::vector<cv::Mat> rendered_sequence(const tracking::MarkerPattern& p, const tracking::CameraIntrinsics& intr, int deg,
                                       unsigned seed) {
  cv::RNG rng(seed);
  cv::Mat tissue(576, 720, CV_8UC1, cv::Scalar(120));
  for (int s = 0; s < 600; ++s)
    cv::circle(tissue, {rng.uniform(0, 720), rng.uniform(0, 576)}, rng.uniform(2, 7), cv::Scalar(rng.uniform(20, 90)), -1,
               cv::LINE_AA);
  std::vector<cv::Mat> out;
  const double a = deg * M_PI / 180.0, c = 2.5 * p.spacing_mm;  // grid centre: marker x = c, y = -c
  for (int k = 0; k < kFrames; ++k) {
    geometry::Isometry3d cam_from_marker = geometry::Isometry3d::Identity();
    cam_from_marker.linear() = Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix() *
                               Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();
    const cv::Point2d d = path_px(k);  // about 1 px a mm at 700 mm
    cam_from_marker.translation() = Eigen::Vector3d(-c * std::cos(a) + d.x, -c + d.y, 700.0);
    cv::Mat im = tissue.clone(), bgr;
    tracking::draw_marker(im, p, intr, cam_from_marker);
    cv::cvtColor(im, bgr, cv::COLOR_GRAY2BGR);
    out.push_back(bgr);
  }
  return out;
}

struct Rate {
  double hz_wall = 0, hz_cpu = 0;
  int found = 0, n = 0;
};

// Our tracker over the sequence (use_roi: the session's frame-to-frame mode).
Rate run_ours(const std::vector<cv::Mat>& seq, const tracking::TrackerOptions& o, const tracking::CameraIntrinsics& intr,
              bool use_roi) {
  tracking::TrackerOptions oo = o;
  oo.use_roi = use_roi;
  tracking::MarkerTracker t(oo, intr);
  Rate r;
  const double w0 = now_s(), c0 = cpu_s();
  for (const auto& im : seq) r.found += t.track(im).found ? 1 : 0;
  r.n = static_cast<int>(seq.size());
  r.hz_wall = r.n / (now_s() - w0);
  r.hz_cpu = r.n / std::max(1e-9, cpu_s() - c0);
  return r;
}

// Stock OpenCV: findCirclesGrid (default SimpleBlobDetector) on the whole grey image + solvePnP.
Rate run_stock(const std::vector<cv::Mat>& seq, const tracking::TrackerOptions& o, const tracking::CameraIntrinsics& intr) {
  const auto obj = o.pattern.object_points();
  const int flags = o.pattern.kind == tracking::GridKind::Symmetric ? cv::CALIB_CB_SYMMETRIC_GRID : cv::CALIB_CB_ASYMMETRIC_GRID;
  Rate r;
  const double w0 = now_s(), c0 = cpu_s();
  cv::Mat grey, rvec, tvec;
  std::vector<cv::Point2f> centres;
  for (std::size_t i = 0; i < seq.size(); i += kStockEvery) {  // stateless: every 5th frame is enough
    const cv::Mat& im = seq[i];
    ++r.n;
    cv::cvtColor(im, grey, cv::COLOR_BGR2GRAY);
    if (cv::findCirclesGrid(grey, o.pattern.pattern_size(), centres, flags) &&
        cv::solvePnP(obj, centres, intr.K, intr.D, rvec, tvec, false, cv::SOLVEPNP_IPPE))
      ++r.found;
  }
  r.hz_wall = r.n / (now_s() - w0);
  r.hz_cpu = r.n / std::max(1e-9, cpu_s() - c0);
  return r;
}

struct Row {
  std::string name;
  std::vector<std::vector<cv::Mat>> sequences;
  tracking::CameraIntrinsics intr;
  std::vector<double> wall[3], cpu[3];
  int found[3] = {0, 0, 0}, n[3] = {0, 0, 0};
};

void measure(Row& row, const tracking::TrackerOptions& o) {
  for (int m = 0; m < 3; ++m) {
    int found = 0, n = 0;
    double wall_s = 0, cpu_total = 0;
    for (const auto& seq : row.sequences) {
      const Rate r = m == 0 ? run_ours(seq, o, row.intr, true) : m == 1 ? run_ours(seq, o, row.intr, false)
                                                                        : run_stock(seq, o, row.intr);
      found += r.found;
      n += r.n;
      wall_s += r.n / r.hz_wall;
      cpu_total += r.n / r.hz_cpu;
    }
    row.wall[m].push_back(n / wall_s);
    row.cpu[m].push_back(n / cpu_total);
    row.found[m] = found;
    row.n[m] = n;
  }
}

}  // namespace

int main(int argc, char** argv) {
  int repeats = 5;
  fs::path visp = "/usr/share/visp-images-data/ViSP-images/calibration";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if ((a == "--repeats" || a == "--visp") && i + 1 < argc) {
      if (a == "--repeats") repeats = std::max(1, std::atoi(argv[++i]));
      else visp = argv[++i];
    } else {
      std::fprintf(stderr, "usage: bench_tracking [--repeats R] [--visp DIR]   (pin with taskset -c 1 for one core)\n");
      return 1;
    }
  }
  std::setvbuf(stdout, nullptr, _IOLBF, 0);
  std::printf("bench_tracking: %ld CPU(s) available, %d OpenCV thread(s); load average at start %s\n", cpus(),
              cv::getNumThreads(), load().c_str());
  tracking::TrackerOptions o;  // default pattern: the ViSP 6x6 grid (datasets/markers/visp_grid36.yaml)
  std::vector<Row> rows;
  try {
    Row real;
    real.name = "real ViSP grid36 photos";
    std::vector<cv::Mat> photos;
    for (int i = 1; i <= 9; ++i) {
      const fs::path p = visp / ("grid36-0" + std::to_string(i) + ".pgm");
      if (!fs::exists(p)) continue;
      const cv::Mat m = io::load_image(p.string(), cv::IMREAD_GRAYSCALE);
      if (m.empty() || m.cols > 720 || m.rows > 576 || (!photos.empty() && m.size() != photos[0].size())) {
        std::fprintf(stderr, "bench_tracking: %s: not a grey image of at most 720x576 like the others\n", p.c_str());
        return 1;
      }
      photos.push_back(m);
    }
    if (photos.size() < 3) {
      std::printf("ViSP photos not found in %s (Debian package visp-images-data): real rows skipped\n", visp.c_str());
    } else {
      // The photos' camera from the photos themselves (the pose check needs their distortion),
      // its principal point moved with the photo onto the 720x576 canvas.
      const tracking::GridCalibration cal = tracking::calibrate_from_dot_grids(photos, o);
      real.intr = cal.intrinsics;
      real.intr.K.at<double>(0, 2) += (720 - photos[0].cols) / 2;
      real.intr.K.at<double>(1, 2) += (576 - photos[0].rows) / 2;
      std::printf("ViSP photos: %zu, %dx%d, intrinsics calibrated from them (RMS %.2f px, fx %.0f px)\n", photos.size(),
                  photos[0].cols, photos[0].rows, cal.rms_px, real.intr.K.at<double>(0, 0));
      for (const auto& m : photos) real.sequences.push_back(photo_sequence(m));
      rows.push_back(std::move(real));
    }
    tracking::CameraIntrinsics intr;
    intr.K = (cv::Mat_<double>(3, 3) << 800, 0, 360, 0, 800, 288, 0, 0, 1);
    for (int deg : {0, 30, 45, 55, 60, 70}) {
      Row r;
      r.name = "rendered 6x6, " + std::to_string(deg) + " deg";
      r.intr = intr;
      for (unsigned s = 0; s < 2; ++s) r.sequences.push_back(rendered_sequence(o.pattern, intr, deg, 7 + 31 * s + deg));
      rows.push_back(std::move(r));
    }
    for (int k = 0; k < repeats; ++k)  // interleaved: every row and mode once per repeat
      for (auto& r : rows) measure(r, o);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_tracking: %s\n", e.what());
    return 1;
  }
  std::printf("\n720x576 BGR frames, %d a sequence; images per wall second (per CPU second), median of %d; found / frames\n",
              kFrames, repeats);
  std::printf("%-26s | %-26s | %-26s | %-26s | %s\n", "input", "ours (frame to frame)", "full-image search",
              "stock OpenCV (baseline)", "ours / stock, ours / full");
  for (const auto& r : rows) {
    char cell[3][64];
    for (int m = 0; m < 3; ++m)
      std::snprintf(cell[m], sizeof cell[m], "%6.0f (%5.0f) Hz %4d/%-4d", median(r.wall[m]), median(r.cpu[m]), r.found[m],
                    r.n[m]);
    std::printf("%-26s | %-26s | %-26s | %-26s | %.1fx, %.1fx\n", r.name.c_str(), cell[0], cell[1], cell[2],
                median(r.wall[0]) / median(r.wall[2]), median(r.wall[0]) / median(r.wall[1]));
  }
  std::printf("\nload average at end %s\n", load().c_str());
  return 0;
}
