#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan/reconstruction/slices.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"
#include "synthetic.h"

namespace mcscan::reconstruction {
namespace {

namespace us = ultrasound;

/// A tracked sweep over an ellipsoid of semi-axes (a, b, c) posed by cam_from_e: image planes
/// z_e = const, each rotated in-plane a little; contours are the exact cross-sections in pixels.
struct SyntheticSweep {
  us::Sequence seq;
  Contours contours;
  ProbeGeometry probe;
  Eigen::Isometry3d cam_from_e;
  double a = 9, b = 6, c = 7, z0 = -6.5, z1 = 6.5;
};

SyntheticSweep make_sweep(int count) {
  SyntheticSweep s;
  s.cam_from_e = geometry::make_isometry({0.3, -0.5, 0.2}, {15, -8, 95});
  s.probe.marker_from_transducer = geometry::make_isometry({0.1, 0.2, -0.3}, {5, 30, -12});
  const auto transducer_from_plane = geometry::make_isometry({M_PI / 2, 0, 0}, {-19, 0, 2});
  s.probe.transducer_from_us_image = geometry::TransducerFromUsImage(transducer_from_plane, 0.2, 0.25);
  s.seq.width = 200;
  s.seq.height = 160;
  s.contours.width = 200;
  s.contours.height = 160;
  for (int k = 0; k < count; ++k) {
    const double z = s.z0 + (s.z1 - s.z0) * k / (count - 1);
    // The image plane k in the ellipsoid frame: origin at (-20, -18, z), rotated in-plane by th.
    const double th = 0.02 * k;
    const Eigen::Isometry3d e_from_plane = geometry::make_isometry({0, 0, th}, {-20 * std::cos(th) + 18 * std::sin(th), -20 * std::sin(th) - 18 * std::cos(th), z});
    const Eigen::Isometry3d cam_from_marker =
        s.cam_from_e * e_from_plane *
        (s.probe.marker_from_transducer * s.probe.transducer_from_us_image.transducer_from_us_plane()).inverse();
    us::SequenceFrame f;
    f.timestamp_s = 0.1 * k;
    f.transforms["MarkerToCamera"] = {geometry::matrix_from_isometry(cam_from_marker), true};
    s.seq.frames.push_back(f);
    FrameContour fc;
    fc.frame = std::size_t(k);
    fc.found = true;
    const double r = std::sqrt(1 - z * z / (s.c * s.c));
    for (int i = 0; i < 180; ++i) {
      const double t = 2 * M_PI * i / 180;
      const Eigen::Vector3d p_plane = e_from_plane.inverse() * Eigen::Vector3d(s.a * r * std::cos(t), s.b * r * std::sin(t), z);
      EXPECT_NEAR(p_plane.z(), 0.0, 1e-9);
      fc.points_px.emplace_back(p_plane.x() / 0.2, p_plane.y() / 0.25);
    }
    s.contours.frames.push_back(fc);
  }
  return s;
}

TEST(Slices, ChainOfTransformsRecoversTheEllipsoid) {
  const SyntheticSweep s = make_sweep(27);
  const SweepSlices sweep = contours_to_camera(s.contours, s.seq, s.seq, s.probe);
  ASSERT_EQ(sweep.slices.size(), 27u);
  EXPECT_TRUE(sweep.warnings.empty());
  // Each boundary point lies on the ellipsoid.
  for (const auto& c : sweep.slices)
    for (const auto& p_cam : c) {
      const Eigen::Vector3d p = s.cam_from_e.inverse() * p_cam;
      EXPECT_NEAR(p.x() * p.x() / 81 + p.y() * p.y() / 36 + p.z() * p.z() / 49, 1.0, 1e-6);
    }
  const double exact = test::ellipsoid_volume_between(s.a, s.b, s.c, s.z0, s.z1);
  for (MeshMethod method : {MeshMethod::loft, MeshMethod::wrap}) {
    SCOPED_TRACE(method == MeshMethod::loft ? "loft" : "wrap");
    const MeshReport r = reconstruct_mesh(sweep, method);
    std::printf("synthetic sweep %s: volume error %.2f%%, centroid error %.3f mm, diameter error %.3f mm\n",
                method == MeshMethod::loft ? "loft" : "wrap", 100 * (r.properties.volume_mm3 - exact) / exact,
                (r.properties.centroid - s.cam_from_e.translation()).norm(),
                r.properties.equivalent_diameter_mm - std::cbrt(6 * exact / M_PI));
    EXPECT_TRUE(r.properties.closed);
    EXPECT_FALSE(r.properties.self_intersecting);
    EXPECT_NEAR(r.spacing.median_mm, 0.5, 1e-6);
    EXPECT_NEAR(r.properties.volume_mm3, exact, (method == MeshMethod::loft ? 0.01 : 0.06) * exact);
    EXPECT_LT((r.properties.centroid - s.cam_from_e.translation()).norm(), method == MeshMethod::loft ? 0.02 : 0.15);
    const auto j = nlohmann::json::parse(to_json(r, sweep));
    EXPECT_EQ(j["closed"].get<bool>(), r.properties.closed);
    EXPECT_EQ(j["slices"].get<int>(), 27);
  }
}

TEST(Slices, FramesWithoutValidPoseAreSkippedWithWarnings) {
  SyntheticSweep s = make_sweep(15);
  s.seq.frames[3].transforms["MarkerToCamera"].valid = false;  // status INVALID
  s.seq.frames[7].transforms.clear();                           // no transform at all
  s.contours.frames[10].found = false;                          // not segmented
  s.contours.frames[10].points_px.clear();
  const SweepSlices sweep = contours_to_camera(s.contours, s.seq, s.seq, s.probe);
  EXPECT_EQ(sweep.slices.size(), 12u);
  ASSERT_EQ(sweep.warnings.size(), 2u);
  EXPECT_NE(sweep.warnings[0].find("frame 3: MarkerToCamera is INVALID"), std::string::npos);
  EXPECT_NE(sweep.warnings[1].find("frame 7: MarkerToCamera is missing"), std::string::npos);
  EXPECT_TRUE(reconstruct_mesh(sweep, MeshMethod::loft).properties.closed);
  // A wrong transform name: a clear error listing what there is.
  PoseOptions opt;
  opt.pose_transform = "ProbeToTracker";
  try {
    contours_to_camera(s.contours, s.seq, s.seq, s.probe, opt);
    FAIL() << "expected InvalidArgument";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "pose_transform");
    EXPECT_NE(std::string(e.what()).find("MarkerToCamera"), std::string::npos) << e.what();
  }
  // A probe held still: every slice the same: no volume, a clear error.
  SyntheticSweep still = make_sweep(5);
  for (auto& f : still.seq.frames) f.transforms = still.seq.frames[2].transforms;
  for (auto& c : still.contours.frames) c.points_px = still.contours.frames[2].points_px;
  const SweepSlices flat = contours_to_camera(still.contours, still.seq, still.seq, still.probe);
  for (MeshMethod method : {MeshMethod::loft, MeshMethod::wrap}) {
    try {
      reconstruct_mesh(flat, method);
      ADD_FAILURE() << "expected InvalidArgument";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("did not sweep"), std::string::npos) << e.what();
    }
  }
  // Slices only 0.05 mm apart: a mesh, but a warning that it is a thin slab.
  SyntheticSweep thin = make_sweep(5);
  for (std::size_t k = 0; k < thin.seq.frames.size(); ++k) {
    auto& m = thin.seq.frames[k].transforms["MarkerToCamera"].matrix;
    m = thin.seq.frames[2].transforms["MarkerToCamera"].matrix;
    m.block<3, 1>(0, 3) += 0.05 * double(k) * thin.cam_from_e.rotation().col(2);
    thin.contours.frames[k].points_px = thin.contours.frames[2].points_px;
  }
  const MeshReport slab = reconstruct_mesh(contours_to_camera(thin.contours, thin.seq, thin.seq, thin.probe), MeshMethod::loft);
  bool warned = false;
  for (const auto& w : slab.warnings) warned = warned || w.find("thin slab") != std::string::npos;
  EXPECT_TRUE(warned);
  s.contours.frames[2].frame = 99;
  EXPECT_THROW(contours_to_camera(s.contours, s.seq, s.seq, s.probe), InvalidArgument);
}

// Issue 15: one MarkerToCamera pose 100 mm off in a sweep gave `mesh` exit 0 with a negative
// volume and the centroid at 185 m; the jump (1000 mm/s at 10 Hz, beyond max_speed_mm_s) is now
// dropped and counted, and the mesh is the ellipsoid's.
TEST(Slices, APoseOutlierIsDroppedAndCounted) {
  SyntheticSweep s = make_sweep(15);
  const double clean = reconstruct_mesh(contours_to_camera(s.contours, s.seq, s.seq, s.probe), MeshMethod::loft).properties.volume_mm3;
  s.seq.frames[6].transforms["MarkerToCamera"].matrix(0, 3) += 100.0;
  const SweepSlices sweep = contours_to_camera(s.contours, s.seq, s.seq, s.probe);
  EXPECT_EQ(sweep.pose_outliers, 1u);
  EXPECT_EQ(sweep.slices.size(), 14u);
  bool warned = false;
  for (const auto& w : sweep.warnings) warned = warned || w.find("frame 6: the probe pose jumps") != std::string::npos;
  EXPECT_TRUE(warned);
  const MeshReport m = reconstruct_mesh(sweep, MeshMethod::loft);
  EXPECT_GT(m.properties.volume_mm3, 0.9 * clean);
  EXPECT_LT(m.properties.volume_mm3, 1.1 * clean);
  // With the check off the outlier stays in (the old behaviour): the slices span 100 mm.
  PoseOptions off;
  off.max_speed_mm_s = 0;
  EXPECT_EQ(contours_to_camera(s.contours, s.seq, s.seq, s.probe, off).slices.size(), 15u);
}

TEST(Slices, TrackedReferenceCompensatesMotion) {
  // The tissue (and the ellipsoid in it) moves by a breathing-like offset; the probe follows it.
  // With the tissue's tracked pose as the reference, the slices are brought back to frame 0.
  SyntheticSweep s = make_sweep(21);
  const Eigen::Isometry3d cam_from_ref0 = geometry::make_isometry({0.1, 0.0, 0.2}, {3, 4, 60});
  for (std::size_t k = 0; k < s.seq.frames.size(); ++k) {
    const Eigen::Isometry3d motion = geometry::make_translation(Eigen::Vector3d(0, 0, -4.0 * std::pow(std::sin(0.3 * k), 2)));
    auto& f = s.seq.frames[k];
    const Eigen::Isometry3d cam_from_marker = geometry::isometry_from_matrix(f.transforms["MarkerToCamera"].matrix);
    f.transforms["MarkerToCamera"].matrix = geometry::matrix_from_isometry(motion * cam_from_marker);
    f.transforms["SurfaceToCamera"] = {geometry::matrix_from_isometry(motion * cam_from_ref0), true};
  }
  const double exact = test::ellipsoid_volume_between(s.a, s.b, s.c, s.z0, s.z1);
  const SweepSlices moving = contours_to_camera(s.contours, s.seq, s.seq, s.probe);
  PoseOptions opt;
  opt.reference_transform = "SurfaceToCamera";
  const SweepSlices fixed = contours_to_camera(s.contours, s.seq, s.seq, s.probe, opt);
  const MeshProperties p = analyse(loft(fixed.slices));
  EXPECT_NEAR(p.volume_mm3, exact, 0.01 * exact);
  EXPECT_LT((p.centroid - s.cam_from_e.translation()).norm(), 0.02);
  // Without it the slices are scattered by the motion: the shape is wrong.
  const MeshProperties q = analyse(loft(moving.slices));
  EXPECT_GT((q.centroid - s.cam_from_e.translation()).norm(), 0.5);
  // A reference missing on a frame: that frame is skipped with a warning.
  s.seq.frames[4].transforms.erase("SurfaceToCamera");
  const SweepSlices skipped = contours_to_camera(s.contours, s.seq, s.seq, s.probe, opt);
  EXPECT_EQ(skipped.slices.size(), 20u);
  ASSERT_EQ(skipped.warnings.size(), 1u);
  EXPECT_NE(skipped.warnings[0].find("frame 4 SurfaceToCamera"), std::string::npos) << skipped.warnings[0];
}

TEST(Slices, ProbeYaml) {
  test::TempDir dir;
  std::ofstream((dir / "p.yaml").string()) << "marker_from_transducer: [1,0,0,5, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n"
                                              "spacing_mm: [0.3, 0.3]\n";
  const ProbeGeometry g = read_probe_yaml((dir / "p.yaml").string());
  EXPECT_EQ(g.marker_from_transducer.translation(), Eigen::Vector3d(5, 0, 0));
  EXPECT_DOUBLE_EQ(g.transducer_from_us_image.spacing_u_mm(), 0.3);
  std::ofstream((dir / "q.yaml").string()) << "transducer_from_us_image: [[0.2,0,0,1],[0,0.2,0,2],[0,0,0.2,3],[0,0,0,1]]\n";
  EXPECT_NEAR(read_probe_yaml((dir / "q.yaml").string()).transducer_from_us_image.spacing_v_mm(), 0.2, 1e-12);
  for (const std::string bad : {"spacing_mm: [0.3]\n", "spacing_mm: [-1, 0.3]\n", "marker_from_transducer: [1,2,3]\nspacing_mm: [1,1]\n",
                                "marker_from_transducer: [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\nspacing_mm: [1,1]\n",
                                "foo: 1\n", "[1, 2\n"}) {
    std::ofstream((dir / "bad.yaml").string()) << bad;
    EXPECT_THROW(read_probe_yaml((dir / "bad.yaml").string()), FileError) << bad;
  }
  EXPECT_THROW(read_probe_yaml((dir / "none.yaml").string()), FileError);
  // The ultrasound module's probe description.
  const ProbeGeometry lin = read_probe_yaml((test::source_dir() / "datasets/probes/linear_intraop.yaml").string());
  EXPECT_NEAR(lin.transducer_from_us_image.spacing_u_mm(), 38.0 / 640, 1e-9);
  EXPECT_NEAR(lin.transducer_from_us_image.spacing_v_mm(), 40.0 / 480, 1e-9);
  EXPECT_NEAR(lin.marker_from_transducer.translation().z(), -12.0, 1e-9);
}

TEST(Slices, ProstateGlandMeshFromRealTrackedTrus) {
  const auto video = us::read_sequence(test::shared("data/plus/Prostate10_video.igs.mhd").string());
  const auto tracker = us::read_sequence(test::shared("data/plus/Prostate10_tracker.igs.mha").string());
  std::vector<cv::Mat> images;
  for (const auto& f : video.frames) images.push_back(f.image);
  AutoSegmentOptions seg_opt;
  seg_opt.seed_px = Eigen::Vector2d(420, 240);
  AutoSegmenter seg(seg_opt);
  const Contours contours = segment_frames(images, seg);
  ProbeGeometry probe;  // no ImageToProbe calibration ships with the sample: the image at the tool origin
  probe.transducer_from_us_image = geometry::TransducerFromUsImage(Eigen::Isometry3d::Identity(), 0.3, 0.3);
  PoseOptions opt;
  opt.pose_transform = "ToolToTracker";
  opt.match = PoseOptions::Match::timestamp;
  const SweepSlices sweep = contours_to_camera(contours, video, tracker, probe, opt);
  // Frame 2 of the video has no fields (no timestamp): skipped, the other 9 are posed.
  EXPECT_EQ(sweep.slices.size(), 9u);
  ASSERT_EQ(sweep.warnings.size(), 1u);
  EXPECT_NE(sweep.warnings[0].find("frame 2"), std::string::npos);
  for (MeshMethod method : {MeshMethod::loft, MeshMethod::wrap}) {
    SCOPED_TRACE(method == MeshMethod::loft ? "loft" : "wrap");
    const MeshReport r = reconstruct_mesh(sweep, method);
    std::printf("Prostate10 %s: closed %d, self-intersecting %d, volume %.0f mm^3, diameter %.2f mm, extents %.1f x %.1f x %.1f mm\n",
                method == MeshMethod::loft ? "loft" : "wrap", r.properties.closed, r.properties.self_intersecting,
                r.properties.volume_mm3, r.properties.equivalent_diameter_mm, r.properties.extents_mm[0],
                r.properties.extents_mm[1], r.properties.extents_mm[2]);
    EXPECT_TRUE(r.properties.closed);
    EXPECT_FALSE(r.properties.self_intersecting);
    // The segmented section is about 290 x 140 px (87 x 42 mm at 0.3 mm); the sweep is a few
    // degrees of rotation, 10-20 mm across.
    EXPECT_GT(r.properties.extents_mm[0], 70.0);
    EXPECT_LT(r.properties.extents_mm[0], 100.0);
    EXPECT_GT(r.properties.extents_mm[2], 8.0);
    EXPECT_LT(r.properties.extents_mm[2], 25.0);
    // Volume: close to the slab estimate sum(mean section area x step along the slice normal).
    double slab = 0.0;
    for (std::size_t k = 0; k + 1 < sweep.slices.size(); ++k) {
      auto area_vector = [](const Contour3d& c) {
        Eigen::Vector3d n = Eigen::Vector3d::Zero();
        for (std::size_t i = 0; i < c.size(); ++i) n += 0.5 * c[i].cross(c[(i + 1) % c.size()]);
        return n;
      };
      auto area = [&](const Contour3d& c) { return area_vector(c).norm(); };
      auto centre = [](const Contour3d& c) {
        Eigen::Vector3d m = Eigen::Vector3d::Zero();
        for (const auto& p : c) m += p;
        return Eigen::Vector3d(m / double(c.size()));
      };
      slab += 0.5 * (area(sweep.slices[k]) + area(sweep.slices[k + 1])) *
              std::abs((centre(sweep.slices[k + 1]) - centre(sweep.slices[k])).dot(area_vector(sweep.slices[k]).normalized()));
    }
    EXPECT_NEAR(r.properties.volume_mm3, slab, 0.35 * slab);
  }
}

}  // namespace
}  // namespace mcscan::reconstruction
