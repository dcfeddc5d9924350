// mcscan track: detect the circular-dot marker in images and estimate cam_from_marker (§2.2).
//   mcscan track /usr/share/visp-images-data/ViSP-images/calibration/grid36-0*.pgm
//       --pattern datasets/markers/visp_grid36.yaml --out poses.csv --overlay overlays/
#include <spdlog/spdlog.h>

#include <Eigen/Core>

#include <chrono>
#include <filesystem>
#include <memory>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/media.h
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "../command.h"
#include "mcscan/core/progress.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/image.h"
#include "mcscan/tracking/marker.h"

namespace mcscan::cli {

namespace {

struct TrackArgs {
  std::vector<std::string> images;
  std::string pattern;
  std::string calibration;
  std::string out;
  std::string overlay;
  bool no_roi = false;
};

void draw_overlay(const std::string& path, const cv::Mat& image, const tracking::MarkerDetection& d,
                  const tracking::MarkerPattern& p, const tracking::CameraIntrinsics& intr) {
  cv::Mat bgr;
  if (image.channels() == 1) cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  else bgr = image.clone();
  if (d.found) {
    cv::drawChessboardCorners(bgr, p.pattern_size(), d.image_points, true);
    cv::Mat r, rvec, tvec;
    const Eigen::Matrix3d re = d.cam_from_marker.linear();
    cv::eigen2cv(re, r);
    cv::Rodrigues(r, rvec);
    tvec = (cv::Mat_<double>(3, 1) << d.cam_from_marker.translation().x(), d.cam_from_marker.translation().y(),
            d.cam_from_marker.translation().z());
    cv::drawFrameAxes(bgr, intr.K, intr.D, rvec, tvec, static_cast<float>(2.0 * p.spacing_mm), 2);
  }
  const std::string text = d.found ? cv::format("found, RMS %.3f px", d.reprojection_rms_px) : d.message;
  cv::putText(bgr, text, {10, 24}, cv::FONT_HERSHEY_SIMPLEX, 0.6, d.found ? cv::Scalar(0, 200, 0) : cv::Scalar(0, 0, 255), 2);
  io::write_image_atomic(path, bgr, /*sync=*/false);
}

int run_track(const TrackArgs& a) {
  std::vector<std::string> inputs = a.images;
  inputs.push_back(a.pattern), inputs.push_back(a.calibration);
  guard_outputs(inputs, {{"--out", a.out}});
  if (!a.overlay.empty() && std::filesystem::exists(a.overlay) && !std::filesystem::is_directory(a.overlay))
    throw InvalidArgument("--overlay", "'" + a.overlay + "' exists and is not a folder (give a folder for the overlay PNGs)");
  tracking::TrackerOptions opts;
  opts.pattern = tracking::read_marker_pattern(a.pattern);
  opts.use_roi = !a.no_roi;
  std::vector<cv::Mat> images;
  {
    ProgressBar bar("1/3 reading " + std::to_string(a.images.size()) + " images");
    for (const auto& path : a.images) {
      cv::Mat im = io::read_image(path, cv::IMREAD_UNCHANGED);
      if (im.depth() != CV_8U) throw FileError(path, "must be an 8-bit image");
      images.push_back(im);
      bar.update(images.size(), a.images.size());
    }
  }

  tracking::CameraIntrinsics intr;
  if (!a.calibration.empty()) {
    const io::StereoCalibration calib = io::read_stereo_calibration(a.calibration, images.front().size());
    // Intrinsics hold for the image size they were calibrated at: another size gives wrong poses.
    for (std::size_t k = 0; k < images.size(); ++k)
      if (images[k].size() != calib.image_size)
        throw FileError(a.calibration, "calibration image size (image_width/image_height) " +
                                           std::to_string(calib.image_size.width) + "x" +
                                           std::to_string(calib.image_size.height) + " differs from " + a.images[k] +
                                           " (" + std::to_string(images[k].cols) + "x" + std::to_string(images[k].rows) +
                                           "): recalibrate at this size or resize the images");
    intr.K = calib.M1;
    intr.D = calib.D1.reshape(1, 1);
    spdlog::info("left-camera intrinsics from {}", a.calibration);
  } else {
    ProgressBar bar("2/3 calibrating from the dot grids");
    const tracking::GridCalibration cal = tracking::calibrate_from_dot_grids(images, opts);
    bar.finish();
    intr = cal.intrinsics;
    std::printf("calibrated from %zu of %zu images: RMS %.3f px, fx %.2f fy %.2f cx %.2f cy %.2f\n", cal.used.size(),
                images.size(), cal.rms_px, intr.K.at<double>(0, 0), intr.K.at<double>(1, 1), intr.K.at<double>(0, 2),
                intr.K.at<double>(1, 2));
  }

  tracking::MarkerTracker tracker(opts, intr);
  std::unique_ptr<io::AtomicOutput> csv_file;
  if (!a.out.empty()) csv_file = std::make_unique<io::AtomicOutput>(a.out);
  std::ostream* csv_stream = csv_file ? &csv_file->out() : nullptr;
  if (csv_stream) {
    std::ostream& csv = *csv_stream;
    csv << "image,found,rms_px,max_px,tx_mm,ty_mm,tz_mm,cam_from_marker_row_major,message\n";
  }
  if (!a.overlay.empty()) std::filesystem::create_directories(a.overlay);
  int found = 0;
  double rms_sum = 0.0, ms_sum = 0.0;
  ProgressBar bar("3/3 tracking");
  for (size_t k = 0; k < images.size(); ++k) {
    bar.update(k, images.size());
    const auto t0 = std::chrono::steady_clock::now();
    const tracking::MarkerDetection d = tracker.track(images[k]);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    ms_sum += ms;
    const auto& t = d.cam_from_marker.translation();
    if (d.found) {
      ++found;
      rms_sum += d.reprojection_rms_px;
      std::printf("%s: found, RMS %.3f px, t = (%.1f, %.1f, %.1f) mm, %.2f ms\n", a.images[k].c_str(),
                  d.reprojection_rms_px, t.x(), t.y(), t.z(), ms);
    } else {
      std::printf("%s: %s (%.2f ms)\n", a.images[k].c_str(), d.message.c_str(), ms);
    }
    if (csv_stream) {
      std::ostream& csv = *csv_stream;
      csv << '"' << a.images[k] << "\"," << (d.found ? 1 : 0) << ',' << d.reprojection_rms_px << ','
          << d.reprojection_max_px << ',' << t.x() << ',' << t.y() << ',' << t.z() << ",\""
          << (d.found ? geometry::format_matrix_row_major(d.cam_from_marker.matrix()) : std::string()) << "\",\""
          << d.message << "\"\n";
    }
    if (!a.overlay.empty()) {
      const auto name = std::filesystem::path(a.images[k]).stem().string() + "_track.png";
      draw_overlay((std::filesystem::path(a.overlay) / name).string(), images[k], d, opts.pattern, intr);
    }
  }
  bar.update(images.size(), images.size());
  std::printf("marker found in %d of %zu images; mean RMS %.3f px; %.2f ms per image\n", found, images.size(),
              found ? rms_sum / found : 0.0, ms_sum / static_cast<double>(images.size()));
  if (csv_file) {
    csv_file->commit();
    std::printf("poses written to %s\n", a.out.c_str());
  }
  return found > 0 ? 0 : 3;
}

}  // namespace

void setup_track(CLI::App& app, RunFn& run) {
  auto a = std::make_shared<TrackArgs>();
  app.add_option("images", a->images, "Images (8-bit grey or colour), tracked in order")->required()->check(CLI::ExistingFile);
  app.add_option("--pattern", a->pattern, "Marker YAML (rows, cols, kind, spacing_mm, dot_diameter_mm), e.g. datasets/markers/visp_grid36.yaml")
      ->required()
      ->transform(DataFile());
  app.add_option("--calibration", a->calibration,
                 "Stereo calibration (OpenCV YAML/XML, M1 D1 used); default: calibrate from the images' dot grids")
      ->check(CLI::ExistingFile);
  app.add_option("--out", a->out, "CSV of per-image results (cam_from_marker row-major, mm)");
  app.add_option("--overlay", a->overlay, "Folder for overlay PNGs (dots, axes, RMS)");
  app.add_flag("--no-roi", a->no_roi, "Search the whole image every frame (no ROI around the previous detection)");
  app.footer("Exit code 0: the marker was found; 3: found in no image; 2: bad command line; 1: the job failed.");
  run = [a] { return run_track(*a); };
}

}  // namespace mcscan::cli
