// mcscan surface: the dense tissue surface of a stereo pair (the planner's stereo), as a PLY point
// cloud with normals in the camera frame (mm).
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>  // flags only; files via mcscan/io/image.h

#include "../bag_options.h"
#include "../command.h"
#include "mcscan/core/progress.h"
#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/recording.h"
#include "mcscan/planning/surface.h"
#include "mcscan/io/image.h"

namespace mcscan::cli {

void setup_surface(CLI::App& app, RunFn& run) {
  struct Opts {
    std::vector<std::string> inputs;
    std::string calibration, out;
    std::vector<int> roi;
    std::size_t frame = 0;
    int step = 1;
    double normal_radius = 2.0;
    BagStereoOptions bag;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("INPUT", o->inputs, "A stereo recording folder, a ROS bag (--left/--right topics), or the LEFT and RIGHT images")->required()->expected(1, 2);
  app.add_option("--calibration", o->calibration,
                 "Stereo calibration (OpenCV YAML: M1 D1 M2 D2 R T); required for an image pair, default: the recording's");
  app.add_option("--roi", o->roi, "Region x,y,w,h of the left image (px; default: the whole image)")->delimiter(',')->expected(4);
  app.add_option("--frame", o->frame, "Frame of the recording (default 0)");
  app.add_option("--step", o->step, "Keep every step-th pixel in x and y")->check(CLI::Range(1, 64))->capture_default_str();
  app.add_option("--normal-radius", o->normal_radius, "Neighbourhood radius of the normals (mm)")->capture_default_str();
  app.add_option("--out", o->out, "PLY point cloud to write (x y z nx ny nz red green blue; C, mm)")->required();
  add_bag_stereo_options(app, o->bag);
  run = [o]() {
    cv::Mat left, right;
    io::StereoCalibration calib;
    if (o->inputs.size() == 1) {
      rosbag::StereoTopics topics = o->bag.resolved();
      if (!o->calibration.empty()) topics.calibration_files = {o->calibration};  // instead of camera_info
      auto rec = rosbag::open_stereo_input(o->inputs[0], topics);
      if (o->frame >= rec->frame_count())
        throw InvalidArgument("--frame", std::to_string(o->frame) + " is beyond the recording's " +
                                             std::to_string(rec->frame_count()) + " frames");
      rec->read(o->frame, left, right);
      calib = o->calibration.empty() ? rec->calibration() : io::read_stereo_calibration(o->calibration, left.size());
    } else {
      if (o->calibration.empty()) throw InvalidArgument("--calibration", "is required with a LEFT RIGHT image pair");
      if (o->frame != 0) throw InvalidArgument("--frame", "is for a recording, not an image pair");
      left = io::read_image(o->inputs[0], cv::IMREAD_UNCHANGED);  // FileError naming the file
      right = io::read_image(o->inputs[1], cv::IMREAD_UNCHANGED);
      calib = io::read_stereo_calibration(o->calibration, left.size());
    }
    cv::Rect roi(0, 0, left.cols, left.rows);
    if (!o->roi.empty()) {
      roi = cv::Rect(o->roi[0], o->roi[1], o->roi[2], o->roi[3]);
      if (roi.width <= 0 || roi.height <= 0) throw InvalidArgument("--roi", "width and height must be > 0");
      if ((roi & cv::Rect(0, 0, left.cols, left.rows)) != roi)
        throw InvalidArgument("--roi", "region is not inside the " + std::to_string(left.cols) + "x" +
                                           std::to_string(left.rows) + " image");
    }
    planning::SurfaceOptions so;
    so.step_px = o->step;
    so.normal_radius_mm = o->normal_radius;
    planning::SurfaceCloud cloud;
    {
      ProgressBar bar("1/2 stereo depth and normals");
      cloud = planning::dense_surface(calib, left, right, roi, so);
    }
    {
      ProgressBar bar("2/2 writing " + o->out);
      planning::write_ply(o->out, cloud);
    }
    const double sampled = static_cast<double>(roi.area()) / (o->step * o->step);
    std::vector<float> z;
    for (const auto& p : cloud.points_in_cam) z.push_back(p.z());
    double z_med = 0;
    if (!z.empty()) {
      std::nth_element(z.begin(), z.begin() + static_cast<long>(z.size() / 2), z.end());
      z_med = z[z.size() / 2];
    }
    std::printf("surface: %zu points with normals (%.1f %% of %.0f sampled pixels had depth), median depth %.1f mm -> %s\n",
                cloud.size(), 100.0 * static_cast<double>(cloud.with_depth) / std::max(1.0, sampled), sampled, z_med,
                o->out.c_str());
    if (cloud.size() == 0) {
      spdlog::error("no surface point: stereo found no depth in the region");
      return 1;
    }
    return 0;
  };
}

}  // namespace mcscan::cli
