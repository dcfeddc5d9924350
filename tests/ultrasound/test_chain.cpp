// ultrasound: per-frame transform chains (PLUS names) and the Slicer/PLUS chain written to files.
#include "mcscan/geometry/transforms.h"
#include "mcscan/ultrasound/chain.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace mcscan::ultrasound {
namespace {

TEST(Chain, SplitsPlusTransformNames) {
  using P = std::pair<std::string, std::string>;
  EXPECT_EQ(*split_transform_name("ProbeToTracker"), P("Probe", "Tracker"));
  EXPECT_EQ(*split_transform_name("TrueTransducerToCamera"), P("TrueTransducer", "Camera"));
  EXPECT_EQ(*split_transform_name("ImageToCroppedImage"), P("Image", "CroppedImage"));
  EXPECT_FALSE(split_transform_name("Tooltip"));
  EXPECT_FALSE(split_transform_name("ToTracker"));
}

TEST(Chain, FindsPathsThroughFrameAndFixedTransforms) {
  SequenceFrame f;
  const Eigen::Matrix4d tracker_from_probe = geometry::make_isometry({0.1, 0.2, 0.3}, {1, 2, 3}).matrix();
  const Eigen::Matrix4d tracker_from_ref = geometry::make_isometry({-0.3, 0.1, 0}, {40, 0, 9}).matrix();
  f.transforms["ProbeToTracker"] = {tracker_from_probe, true};
  f.transforms["ReferenceToTracker"] = {tracker_from_ref, true};
  Eigen::Matrix4d probe_from_image = Eigen::Matrix4d::Identity();
  probe_from_image.topLeftCorner<3, 3>() *= 0.1;
  const auto m = find_transform(f, "Image", "Reference", {{"Image", "Probe", probe_from_image}});
  ASSERT_TRUE(m);
  EXPECT_TRUE(m->isApprox(tracker_from_ref.inverse() * tracker_from_probe * probe_from_image, 1e-12));
  EXPECT_FALSE(find_transform(f, "Image", "Reference"));  // no calibration
  f.transforms["ReferenceToTracker"].valid = false;         // INVALID poses break the chain
  EXPECT_FALSE(find_transform(f, "Image", "Reference", {{"Image", "Probe", probe_from_image}}));
}

TEST(Chain, SlicerChainIsWrittenAndReadBack) {
  Sequence s;
  s.width = 4, s.height = 3;
  const Eigen::Matrix4d image_to_probe = geometry::make_translation({-19, 0, 0}).matrix() * Eigen::Vector4d(0.06, 0.08, 1, 1).asDiagonal();
  const Eigen::Matrix4d probe_to_ref = geometry::make_isometry({0.2, 0, 0.4}, {5, 6, 70}).matrix();
  for (int k = 0; k < 2; ++k) {
    SequenceFrame f;
    f.image = cv::Mat(3, 4, CV_8UC1, cv::Scalar(k));
    f.timestamp_s = k * 0.1;
    add_slicer_chain(f, image_to_probe, probe_to_ref, k == 0);
    s.frames.push_back(f);
  }
  test::TempDir dir;
  write_sequence((dir / "c.igs.mha").string(), s);
  const Sequence back = read_sequence((dir / "c.igs.mha").string());
  ASSERT_TRUE(back.transform(0, "ImageToReference"));
  EXPECT_TRUE(back.transform(0, "ImageToReference")->isApprox(probe_to_ref * image_to_probe, 1e-12));
  EXPECT_TRUE(back.transform(0, "ImageToProbe")->isApprox(image_to_probe, 1e-12));
  EXPECT_TRUE(back.transform(0, "ProbeToReference")->isApprox(probe_to_ref, 1e-12));
  EXPECT_FALSE(back.transform(1, "ImageToReference"));  // the pose was not valid: status INVALID
  EXPECT_TRUE(back.transform(1, "ImageToProbe"));
}

}  // namespace
}  // namespace mcscan::ultrasound
