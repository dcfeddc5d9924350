#pragma once
// A textured plane in front of an ideal stereo camera (no distortion, parallel eyes), rendered by
// exact inverse mapping: left pixel -> ray -> plane point -> texture. The texture is a real photo
// (the Middlebury aloe image of opencv-doc). Used by the motion tests and bench/bench_motion.cpp.
#include <Eigen/Core>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "../support/ideal_stereo.h"
#include "mcscan/io/calibration.h"

namespace mcscan::test {

struct PlaneScene {
  cv::Size size{720, 576};
  double f = 780, baseline = 5, depth = 80;  // px, mm, mm
  double tilt = 0.15;                        // plane slope dZ/dY (so depth varies over the image)
  double texture_mm_per_px = 0.06;           // texture resolution on the plane
  cv::Mat texture;                           // grey, CV_32F

  explicit PlaneScene(const std::string& texture_path = "/usr/share/doc/opencv-doc/examples/data/aloeL.jpg") {
    cv::Mat t = cv::imread(texture_path, cv::IMREAD_GRAYSCALE);
    if (t.empty()) throw std::runtime_error("cannot read texture " + texture_path);
    t.convertTo(texture, CV_32F);
  }
  io::StereoCalibration calibration() const { return ideal_calibration(size, f, baseline); }
  /// Renders the plane translated by `shift` (camera frame, mm); eye 0 left, 1 right (at +B in x).
  void render(const Eigen::Vector3d& shift, cv::Mat& left, cv::Mat& right) const {
    render_eye(shift, 0.0, left);
    render_eye(shift, baseline, right);
  }
  /// Plane point seen at a left pixel in the reference (for the ground truth).
  void render_eye(const Eigen::Vector3d& s, double eye_x, cv::Mat& out) const {
    cv::Mat mx(size, CV_32F), my(size, CV_32F);
    const double cx = size.width / 2.0, cy = size.height / 2.0;
    for (int v = 0; v < size.height; ++v)
      for (int u = 0; u < size.width; ++u) {
        // Ray from eye centre (eye_x, 0, 0) with direction ((u-cx)/f, (v-cy)/f, 1) hits the plane
        // Z = depth + s.z + tilt * (Y - s.y).
        const double a = (u - cx) / f, b = (v - cy) / f;
        const double Z = (depth + s.z() - tilt * s.y()) / (1.0 - tilt * b);
        const double X = eye_x + a * Z, Y = b * Z;
        mx.at<float>(v, u) = static_cast<float>((X - s.x()) / texture_mm_per_px + texture.cols / 2.0);
        my.at<float>(v, u) = static_cast<float>((Y - s.y()) / texture_mm_per_px + texture.rows / 2.0);
      }
    cv::Mat f32;
    cv::remap(texture, f32, mx, my, cv::INTER_CUBIC, cv::BORDER_REFLECT);
    f32.convertTo(out, CV_8U);
  }
};

}  // namespace mcscan::test
