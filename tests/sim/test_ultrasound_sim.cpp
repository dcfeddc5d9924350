// B-mode simulator: tissue-fixed speckle, PSF, contact, attenuation, inclusions.
#include <map>
#include <opencv2/imgcodecs.hpp>

#include "mcscan/core/error.h"
#include "mcscan/sim/scene.h"
#include "mcscan/sim/ultrasound_sim.h"
#include "mcscan/ultrasound/ncc.h"
#include "mcscan_test.h"

namespace sim = mcscan::sim;
namespace us = mcscan::ultrasound;

namespace {

sim::Phantom flat_phantom() {
  sim::Phantom p;
  p.height_mm = [](double, double) { return 0.0; };
  return p;
}

// Probe face at the origin of S, pressed 1 mm into a flat surface z_S = 0, beam along -z_S.
Eigen::Isometry3d down_pose(double x = 0, double y = 0) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();  // z_D = -z_S
  t.translation() = Eigen::Vector3d(x, y, -1.0);
  return t;
}

double mean_in(const cv::Mat& img, const cv::Mat& mask) { return cv::mean(img, mask)[0]; }

void dump(const std::string& name, const cv::Mat& img) {
  if (const char* d = std::getenv("MCSCAN_US_DUMP")) cv::imwrite(std::string(d) + "/" + name + ".png", img);
}

}  // namespace

TEST(UltrasoundSim, DeterministicSpeckleAndFrameNoise) {
  const sim::UltrasoundSimulator s(flat_phantom(), {});
  const cv::Mat a = s.render(down_pose(), 0), b = s.render(down_pose(), 0), c = s.render(down_pose(), 1);
  ASSERT_EQ(a.size(), cv::Size(640, 480));
  ASSERT_EQ(a.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(a, c, cv::NORM_L1), 0.0);   // electronic noise differs per frame
  EXPECT_GT(us::ncc(a, c), 0.95);                // but the speckle is the tissue's
  // Another scatterer seed is another tissue: unrelated speckle.
  sim::UltrasoundSimOptions o;
  o.seed = 2;
  const cv::Mat d = sim::UltrasoundSimulator(flat_phantom(), o).render(down_pose(), 0);
  EXPECT_LT(us::ncc(a, d), 0.35);  // only the common depth profile correlates
  // Fully developed speckle: grey mean mid-range, clear variation.
  cv::Scalar mean, sd;
  cv::meanStdDev(a(cv::Rect(100, 50, 440, 200)), mean, sd);
  EXPECT_GT(mean[0], 100);
  EXPECT_LT(mean[0], 200);
  EXPECT_GT(sd[0], 15);
  dump("flat", a);
}

TEST(UltrasoundSim, SpeckleMovesWithTheTissue) {
  const sim::UltrasoundSimulator s(flat_phantom(), {});
  const us::LinearProbe& p = s.options().probe;
  const int shift_px = 64;
  const double shift_mm = shift_px * p.spacing_u_mm();
  const cv::Mat a = s.render(down_pose(0), 0);
  const cv::Mat b = s.render(down_pose(shift_mm), 0);  // probe slid along its array (x_D = x_S)
  // Column u of b sees what column u + shift of a saw.
  const cv::Rect ra(shift_px + 20, 20, 640 - shift_px - 40, 440), rb(20, 20, 640 - shift_px - 40, 440);
  EXPECT_GT(us::ncc(a(ra), b(rb)), 0.9);
  EXPECT_LT(us::ncc(a(rb), b(rb)), 0.3);
  // Out of plane (elevation, y_D = -y_S): the speckle decorrelates over the slice thickness.
  const double n_small = us::ncc(a, s.render(down_pose(0, 0.2), 0));
  const double n_large = us::ncc(a, s.render(down_pose(0, 3.0), 0));
  EXPECT_GT(n_small, 0.6);
  EXPECT_LT(n_large, 0.3);
  EXPECT_GT(n_small, n_large);
}

TEST(UltrasoundSim, DarkWithoutContact) {
  sim::Phantom step = flat_phantom();
  step.height_mm = [](double x, double) { return x < 0 ? -3.0 : 0.0; };  // left half 3 mm lower
  const sim::UltrasoundSimulator s(step, {});
  const cv::Mat img = s.render(down_pose(), 0);
  EXPECT_NEAR(s.contact_fraction(down_pose()), 0.5, 0.02);
  EXPECT_LT(cv::mean(img(cv::Rect(0, 0, 300, 480)))[0], 10.0);
  EXPECT_GT(cv::mean(img(cv::Rect(340, 0, 300, 480)))[0], 90.0);
  Eigen::Isometry3d lifted = down_pose();
  lifted.translation().z() = 2.0;  // 2 mm above the surface
  EXPECT_EQ(s.contact_fraction(lifted), 0.0);
  EXPECT_LT(cv::mean(s.render(lifted, 0))[0], 10.0);
  dump("step", img);
}

TEST(UltrasoundSim, DepthAttenuationWithoutTgc) {
  sim::UltrasoundSimOptions o;
  o.tgc_fraction = 0.0;
  const cv::Mat img = sim::UltrasoundSimulator(flat_phantom(), o).render(down_pose(), 0);
  const double top = cv::mean(img(cv::Rect(0, 40, 640, 80)))[0], bottom = cv::mean(img(cv::Rect(0, 380, 640, 80)))[0];
  // 0.5 dB/cm/MHz at 7.5 MHz, two-way, over ~3.4 cm: ~25 dB = ~130 grey levels at 50 dB range.
  EXPECT_GT(top - bottom, 80.0);
}

TEST(UltrasoundSim, TumourCystAndBoundaryOnTheSceneAnatomy) {
  sim::SceneOptions so;
  const sim::Scene scene(so);
  const sim::Phantom ph = sim::Phantom::from_scene(scene);
  ASSERT_GE(ph.inclusions.size(), scene.tumours().size() + 1);
  const sim::UltrasoundSimulator s(ph, {});
  const sim::Tumour& t = scene.tumours().front();  // echogenicity 1.9 (phantom 1)
  const Eigen::Vector3d c = t.surface_from_tumour.translation();
  const Eigen::Isometry3d pose = sim::transducer_on_surface(scene, c.x(), c.y());
  EXPECT_GT(s.contact_fraction(pose), 0.6);  // a flat face on the dome lifts off at its ends
  const cv::Mat img = s.render(pose, 0);
  dump("tumour", img);
  // Pixels inside the tumour vs parenchyma at the same depths, via T_U^D and the pose.
  const auto t_ud = s.options().probe.transducer_from_us_image();
  cv::Mat in = cv::Mat::zeros(img.size(), CV_8U), out = cv::Mat::zeros(img.size(), CV_8U);
  for (int v = 0; v < img.rows; v += 2)
    for (int u = 0; u < img.cols; u += 2) {
      const Eigen::Vector3d p = pose * (t_ud * mcscan::geometry::UsPixel{double(u), double(v)});
      const Eigen::Vector3d q = t.surface_from_tumour.inverse() * p;
      const double r = (q.array() / t.radii_mm.array()).matrix().norm();
      if (r < 0.8) in.at<uchar>(v, u) = 255;
      else if (r > 1.3 && std::abs(p.z() - c.z()) < t.radii_mm.z()) out.at<uchar>(v, u) = 255;
    }
  ASSERT_GT(cv::countNonZero(in), 500);
  ASSERT_GT(cv::countNonZero(out), 500);
  const double mi = mean_in(img, in), mo = mean_in(img, out);
  // 1.9x amplitude = +5.6 dB = +28 grey levels at 50 dB.
  EXPECT_GT(mi - mo, 15.0) << "inside " << mi << " outside " << mo;
}

TEST(UltrasoundSim, OptionsAreValidated) {
  sim::UltrasoundSimOptions o;
  o.tgc_fraction = 2;
  EXPECT_THROW(sim::UltrasoundSimulator(flat_phantom(), o), mcscan::InvalidArgument);
  o = {};
  o.elevation_samples = 0;
  EXPECT_THROW(o.validate(), mcscan::InvalidArgument);
  o = {};
  o.probe.depth_mm = -1;
  EXPECT_THROW(o.validate(), mcscan::InvalidArgument);
  EXPECT_THROW(sim::UltrasoundSimulator(sim::Phantom{}, {}), mcscan::InvalidArgument);
}

// The probe on the breathing tissue: compensated = the same anatomy every frame; static = the
// tissue slides under the probe (the gap is the ceiling of what compensation can gain).
TEST(UltrasoundSim, StaticVersusCompensatedSequences) {
  sim::UltrasoundRecordingOptions o;
  o.scene.profile = 1;  // tau 75 frames = 3 s, b 3 mm
  o.scene.axis = sim::Axis::Z;
  o.seconds = 3.0;
  o.us.probe.width_px = 160;  // a small image keeps the test fast; the physics is per mm
  o.us.probe.height_px = 120;
  std::map<sim::ProbeMode, us::Sequence> seqs;
  for (const auto mode : {sim::ProbeMode::Compensated, sim::ProbeMode::Static}) {
    o.mode = mode;
    us::Sequence seq;
    const us::Sequence layout = sim::simulate_ultrasound(o, [&](us::SequenceFrame&& f) { seq.frames.push_back(std::move(f)); });
    const auto frames = std::move(seq.frames);
    seq = layout;
    seq.frames = frames;
    ASSERT_EQ(seq.frames.size(), 75u);
    EXPECT_EQ(seq.header.at("SimMode"), sim::to_string(mode));
    seqs[mode] = seq;
  }
  const us::Sequence& comp = seqs[sim::ProbeMode::Compensated];
  const us::Sequence& stat = seqs[sim::ProbeMode::Static];
  // Transforms: compensated keeps TransducerToSurface, static keeps TransducerToCamera.
  for (std::size_t i = 1; i < 75; ++i) {
    EXPECT_TRUE(comp.transform(i, "TransducerToSurface")->isApprox(*comp.transform(0, "TransducerToSurface"), 1e-12));
    EXPECT_TRUE(stat.transform(i, "TransducerToCamera")->isApprox(*stat.transform(0, "TransducerToCamera"), 1e-12));
    const Eigen::Matrix4d marker = *comp.transform(i, "MarkerToCamera");
    const Eigen::Matrix4d expect = *comp.transform(i, "TransducerToCamera") * o.us.probe.marker_from_transducer.inverse().matrix();
    EXPECT_TRUE(marker.isApprox(expect, 1e-9));
    // SurfaceToCamera * TransducerToSurface = TransducerToCamera in both modes.
    for (const us::Sequence* s : {&comp, &stat})
      EXPECT_TRUE(((*s->transform(i, "SurfaceToCamera")) * (*s->transform(i, "TransducerToSurface")))
                      .isApprox(*s->transform(i, "TransducerToCamera"), 1e-9));
  }
  us::NccOptions n;  // reference: exhale, from the BreathingModel the simulator writes
  const us::NccResult rc = us::compute_ncc(comp, n), rs = us::compute_ncc(stat, n);
  EXPECT_EQ(rc.reference_source, "model");
  EXPECT_EQ(rc.reference_frame, rs.reference_frame);
  EXPECT_GT(std::stod(comp.frames[rc.reference_frame].fields.at("TissueOffset")), -0.05);  // at exhale
  EXPECT_GE(rc.summary.mean, 0.95);
  EXPECT_LT(rs.summary.mean, rc.summary.mean - 0.15);
  EXPECT_LT(rs.summary.min, 0.5);
  // Written and read back, the sequence scores the same.
  mcscan::test::TempDir tmp;
  us::write_sequence((tmp / "s.igs.mha").string(), stat);
  const us::NccResult back = us::compute_ncc(us::read_sequence((tmp / "s.igs.mha").string()), n);
  EXPECT_EQ(back.ncc, rs.ncc);
}

// The elevation slices sampled as the lanes of one AVX2 vector (lattice nodes hashed with
// AVX-512 or one at a time) give the bits of the scalar slice-by-slice loop: on the scene's
// anatomy (tumour, cyst), tilted and yawed poses, partly lifted off the surface, for 1 to 9
// slices (1 and 9: the scalar loop on both sides).
TEST(UltrasoundSim, SimdSlicesGiveTheBytesOfTheScalarLoop) {
  sim::SceneOptions so;
  const sim::Scene scene(so);
  const Eigen::Vector3d c = scene.tumours().front().surface_from_tumour.translation();
  int compared = 0;
  for (const int ne : {1, 4, 5, 7, 8, 9}) {
    sim::UltrasoundSimOptions uo;
    uo.elevation_samples = ne;
    sim::UltrasoundSimulator fast(sim::Phantom::from_scene(scene), uo), avx2(sim::Phantom::from_scene(scene), uo),
        scalar(sim::Phantom::from_scene(scene), uo);
    avx2.set_simd_level(1);
    scalar.set_simd_level(0);
    for (const auto& [dx, dy, yaw, tilt, lift] : std::vector<std::tuple<double, double, double, double, double>>{
             {0, 0, 0, 0, 0}, {3, -2, 0.7, 0.3, 0}, {-6, 4, 2.1, -0.4, 0.8}, {10, 8, -1.0, 0.9, 0}}) {
      Eigen::Isometry3d pose = sim::transducer_on_surface(scene, c.x() + dx, c.y() + dy, yaw);
      pose.linear() = pose.linear() * Eigen::AngleAxisd(tilt, Eigen::Vector3d::UnitY()).toRotationMatrix();
      pose.translation() -= lift * pose.linear().col(2);
      const cv::Mat a = fast.render(pose, 5), a2 = avx2.render(pose, 5), b = scalar.render(pose, 5);
      ASSERT_EQ(a.size(), b.size());
      EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0) << "slices " << ne << " pose " << dx << "," << dy;
      EXPECT_EQ(cv::norm(a2, b, cv::NORM_INF), 0.0) << "AVX2 hashing, slices " << ne << " pose " << dx << "," << dy;
      EXPECT_GT(cv::countNonZero(a), a.total() / 4);  // an image, not a dark frame
      ++compared;
    }
  }
  EXPECT_EQ(compared, 24);
}
