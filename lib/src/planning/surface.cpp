// Dense surface from stereo (surface.h). PCL stays in the planning module's translation units.
#include "mcscan/planning/surface.h"

#include <pcl/features/normal_3d.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>

#include <cmath>
#include <cstring>
#include <fstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/planning/lift.h"

namespace mcscan::planning {

void SurfaceOptions::validate() const {
  if (step_px < 1 || step_px > 64) throw InvalidArgument("step_px", "must be in [1, 64]");
  if (!(normal_radius_mm > 0 && normal_radius_mm < 100)) throw InvalidArgument("normal_radius_mm", "must be in (0, 100) mm");
  if (min_neighbours < 3) throw InvalidArgument("min_neighbours", "must be >= 3");
}

SurfaceCloud dense_surface(const io::StereoCalibration& calib, const cv::Mat& left, const cv::Mat& right,
                           const cv::Rect& roi, const SurfaceOptions& options) {
  options.validate();
  if (left.empty() || right.empty()) throw InvalidArgument("image", "empty stereo image");
  if (left.size() != right.size()) throw InvalidArgument("image", "left and right differ in size");
  if (left.size() != calib.image_size)
    throw InvalidArgument("image", "the images are " + std::to_string(left.cols) + "x" + std::to_string(left.rows) +
                                       " but the calibration is for " + std::to_string(calib.image_size.width) + "x" +
                                       std::to_string(calib.image_size.height));
  const cv::Mat pts = points_in_cam(calib, left, right, roi);
  SurfaceCloud c = surface_from_points(pts, left, options);
  c.region_pixels = static_cast<std::size_t>((roi & cv::Rect(0, 0, left.cols, left.rows)).area());
  return c;
}

SurfaceCloud surface_from_points(const cv::Mat& pts, const cv::Mat& left, const SurfaceOptions& options) {
  options.validate();
  if (pts.type() != CV_64FC3) throw InvalidArgument("points_in_cam", "expected CV_64FC3");
  SurfaceCloud out;
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  std::vector<cv::Point> px;
  for (int v = 0; v < pts.rows; v += options.step_px)
    for (int u = 0; u < pts.cols; u += options.step_px) {
      const cv::Vec3d p = pts.at<cv::Vec3d>(v, u);
      if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) continue;
      cloud->push_back(pcl::PointXYZ(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2])));
      px.emplace_back(u, v);
    }
  out.with_depth = cloud->size();
  out.region_pixels = static_cast<std::size_t>(pts.total());
  if (cloud->empty()) return out;
  // Normals: PCA of the neighbours within the radius (PCL), toward the camera at the origin.
  pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setInputCloud(cloud);
  pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
  ne.setSearchMethod(tree);
  ne.setRadiusSearch(options.normal_radius_mm);
  ne.setViewPoint(0.f, 0.f, 0.f);
  pcl::PointCloud<pcl::Normal> normals;
  ne.compute(normals);
  std::vector<int> idx;
  std::vector<float> d2;
  for (std::size_t i = 0; i < cloud->size(); ++i) {
    const pcl::Normal& n = normals[i];
    Eigen::Vector3f nv(n.normal_x, n.normal_y, n.normal_z);
    if (!nv.allFinite() || nv.norm() < 0.5f) continue;
    if (tree->radiusSearch(static_cast<int>(i), options.normal_radius_mm, idx, d2, options.min_neighbours) <
        options.min_neighbours)
      continue;
    const pcl::PointXYZ& p = (*cloud)[i];
    const Eigen::Vector3f pv(p.x, p.y, p.z);
    nv.normalize();
    if (nv.dot(-pv) < 0) nv = -nv;
    out.points_in_cam.push_back(pv);
    out.normals_in_cam.push_back(nv);
    out.pixels.push_back(px[i]);
    cv::Vec3b bgr(128, 128, 128);
    if (!left.empty() && px[i].x < left.cols && px[i].y < left.rows) {
      if (left.type() == CV_8UC3) bgr = left.at<cv::Vec3b>(px[i]);
      else if (left.type() == CV_8UC1) bgr = cv::Vec3b::all(left.at<std::uint8_t>(px[i]));
    }
    out.colours_bgr.push_back(bgr);
  }
  return out;
}

void write_ply(const std::string& path, const SurfaceCloud& c) {
  const std::string tmp = io::temporary_path_for(path);
  {
    std::ofstream f(tmp, std::ios::binary);
    if (!f) throw FileError(path, "cannot open for writing");
    f << "ply\nformat binary_little_endian 1.0\ncomment mcscan surface: camera frame C, millimetres\n"
      << "element vertex " << c.size() << "\n"
      << "property float x\nproperty float y\nproperty float z\n"
      << "property float nx\nproperty float ny\nproperty float nz\n"
      << "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
    static_assert(sizeof(float) == 4);
    for (std::size_t i = 0; i < c.size(); ++i) {
      char rec[27];
      const float v[6] = {c.points_in_cam[i].x(), c.points_in_cam[i].y(), c.points_in_cam[i].z(),
                          c.normals_in_cam[i].x(), c.normals_in_cam[i].y(), c.normals_in_cam[i].z()};
      std::memcpy(rec, v, 24);  // x86 / ARM: little endian
      rec[24] = static_cast<char>(c.colours_bgr[i][2]);
      rec[25] = static_cast<char>(c.colours_bgr[i][1]);
      rec[26] = static_cast<char>(c.colours_bgr[i][0]);
      f.write(rec, sizeof rec);
    }
    f.flush();
    if (!f) throw FileError(path, "write failed");
  }
  io::commit_temporary(tmp, path);
}

}  // namespace mcscan::planning
