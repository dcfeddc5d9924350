// Dense surface from stereo (mcscan surface): points against the Middlebury ground truth of a real
// pair, normals on an exact plane, the PLY file.
#include <algorithm>
#include <cmath>
#include <fstream>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/planning/surface.h"
#include "mcscan/stereo/rectifier.h"
#include "ideal_stereo.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::planning;

namespace {

const std::string kData = "/usr/share/doc/opencv-doc/examples/data/";

// The Middlebury aloe pair is rectified: the ideal calibration.
using test::ideal_calibration;

double quantile(std::vector<double> v, double q) {
  const auto k = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

}  // namespace

TEST(Surface, RealAloePairAgainstMiddleburyGroundTruth) {
  const cv::Mat L = cv::imread(kData + "aloeL.jpg"), R = cv::imread(kData + "aloeR.jpg");
  const cv::Mat GT = cv::imread(kData + "aloeGT.png", cv::IMREAD_GRAYSCALE);  // disparity px, 0 unknown
  ASSERT_FALSE(L.empty());
  ASSERT_EQ(GT.size(), L.size());
  const double f = 800, baseline = 10;
  const io::StereoCalibration calib = ideal_calibration(L.size(), f, baseline);
  const stereo::StereoRectifier rect(calib);
  const cv::Rect roi(80, 40, L.cols - 160, L.rows - 80);  // the aloe and its pot, margins off
  SurfaceOptions so;
  so.step_px = 2;
  so.normal_radius_mm = 1.5;
  const SurfaceCloud cloud = dense_surface(calib, L, R, roi, so);
  ASSERT_GT(cloud.size(), 1000u);
  std::vector<double> err_px, rel_depth;
  std::size_t with_gt = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const cv::Point q = cloud.pixels[i];
    const uchar g = GT.at<uchar>(q);
    if (g == 0) continue;
    ++with_gt;
    // Back to a disparity on the rectified pair: d = f B / z.
    const Eigen::Vector3d p = cloud.points_in_cam[i].cast<double>();
    const double d = rect.focal_px() * rect.baseline_mm() / p.z();
    err_px.push_back(std::abs(d - g));
    rel_depth.push_back(std::abs(d - g) / g);  // |dz| / z = |dd| / d
    // A unit normal toward the camera.
    EXPECT_NEAR(cloud.normals_in_cam[i].norm(), 1.0, 1e-4);
    EXPECT_LT(cloud.normals_in_cam[i].dot(cloud.points_in_cam[i]), 0.0f);
  }
  const std::size_t sampled = static_cast<std::size_t>((roi.width + 1) / 2) * ((roi.height + 1) / 2);
  const double bad1 = std::count_if(err_px.begin(), err_px.end(), [](double e) { return e > 1.0; }) / double(err_px.size());
  const double bad2 = std::count_if(err_px.begin(), err_px.end(), [](double e) { return e > 2.0; }) / double(err_px.size());
  std::cout << "aloe surface: " << cloud.size() << " points of " << sampled << " sampled pixels (" << with_gt
            << " with ground truth); disparity error median " << quantile(err_px, 0.5) << " px, p90 "
            << quantile(err_px, 0.9) << " px, > 1 px " << 100 * bad1 << " %, > 2 px " << 100 * bad2
            << " %; relative depth error median " << 100 * quantile(rel_depth, 0.5) << " %\n";
  EXPECT_GT(cloud.size(), sampled / 2);
  EXPECT_LT(quantile(err_px, 0.5), 0.5);
  EXPECT_LT(bad1, 0.15);
  EXPECT_LT(bad2, 0.08);
}

TEST(Surface, NormalsOfAPlaneFaceTheCamera) {
  // A plane z = 60 + 0.3 x - 0.2 y (mm) seen by a 320x240 pinhole camera (f = 400 px).
  cv::Mat pts(240, 320, CV_64FC3, cv::Scalar::all(std::nan("")));
  for (int v = 0; v < pts.rows; ++v)
    for (int u = 0; u < pts.cols; ++u) {
      const double rx = (u - 160) / 400.0, ry = (v - 120) / 400.0;
      const double z = 60.0 / (1.0 - 0.3 * rx + 0.2 * ry);
      if (u > 20) pts.at<cv::Vec3d>(v, u) = cv::Vec3d(rx * z, ry * z, z);
    }
  SurfaceOptions so;
  so.step_px = 3;
  const SurfaceCloud c = surface_from_points(pts, cv::Mat(), so);
  ASSERT_GT(c.size(), 5000u);
  const Eigen::Vector3f want = Eigen::Vector3f(0.3f, -0.2f, -1.0f).normalized();
  for (std::size_t i = 0; i < c.size(); i += 17) EXPECT_GT(c.normals_in_cam[i].dot(want), 0.9999f) << i;
  for (const auto& p : c.pixels) EXPECT_GT(p.x, 20);  // no point where there is no depth
  EXPECT_THROW(surface_from_points(cv::Mat(4, 4, CV_32FC3), cv::Mat(), so), InvalidArgument);
  so.step_px = 0;
  EXPECT_THROW(surface_from_points(pts, cv::Mat(), so), InvalidArgument);
}

TEST(Surface, PlyHasTheDocumentedLayout) {
  SurfaceCloud c;
  c.points_in_cam = {{1, 2, 3}, {4, 5, 6}};
  c.normals_in_cam = {{0, 0, -1}, {0, 1, 0}};
  c.colours_bgr.emplace_back(10, 20, 30);  // not an initializer list: GCC 12 warns in cv::Matx's copy
  c.colours_bgr.emplace_back(1, 2, 3);
  c.pixels = {{0, 0}, {1, 1}};
  test::TempDir dir;
  const std::string path = (dir / "cloud.ply").string();
  write_ply(path, c);
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  const std::string s = ss.str();
  const std::size_t end = s.find("end_header\n");
  ASSERT_NE(end, std::string::npos);
  EXPECT_NE(s.find("format binary_little_endian 1.0"), std::string::npos);
  EXPECT_NE(s.find("element vertex 2\n"), std::string::npos);
  ASSERT_EQ(s.size(), end + 11 + 2 * 27);
  float v[6];
  std::memcpy(v, s.data() + end + 11 + 27, sizeof v);
  EXPECT_EQ(v[0], 4.0f);
  EXPECT_EQ(v[4], 1.0f);
  EXPECT_EQ(static_cast<unsigned char>(s[end + 11 + 27 + 24]), 3u);  // red = BGR[2]
  EXPECT_THROW(write_ply((dir / "missing/x.ply").string(), c), FileError);
}
