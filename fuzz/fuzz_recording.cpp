// libFuzzer target: recording.yaml (io::open_recording) in a folder with a real calibration and
// two tiny PNG streams; every frame the manifest admits is read.
#include <opencv2/imgcodecs.hpp>

#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/io/calibration.h"
#include "mcscan/io/recording.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  // OpenCV's gPhoto2 back-end looks for USB cameras whenever a file is opened as a video, and
  // leaks in libgphoto2/libusb each time (not mcscan's): off, so that leaks are findings here.
  ::setenv("OPENCV_VIDEOIO_PRIORITY_GPHOTO2", "0", 1);
  const auto d = fz::scratch() / "rec";
  std::filesystem::create_directories(d / "left");
  std::filesystem::create_directories(d / "right");
  mcscan::io::StereoCalibration c;
  c.image_size = cv::Size(8, 6);
  c.M1 = (cv::Mat_<double>(3, 3) << 10, 0, 4, 0, 10, 3, 0, 0, 1);
  c.M2 = c.M1.clone();
  c.D1 = cv::Mat::zeros(1, 5, CV_64F);
  c.D2 = c.D1.clone();
  c.R = cv::Mat::eye(3, 3, CV_64F);
  c.T = (cv::Mat_<double>(3, 1) << -5, 0, 0);
  mcscan::io::write_stereo_calibration((d / "calibration.yaml").string(), c);
  for (int i = 0; i < 3; ++i) {
    const cv::Mat m(6, 8, CV_8UC3, cv::Scalar(10 * i, 20, 30));
    char name[32];
    std::snprintf(name, sizeof name, "%06d.png", i);
    cv::imwrite((d / "left" / name).string(), m);
    cv::imwrite((d / "right" / name).string(), m);
  }
  cv::imwrite((d / "sbs.png").string(), cv::Mat(6, 16, CV_8UC3, cv::Scalar(1, 2, 3)));
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const auto text = fz::as_view(data, size);
  if (fz::names_system_files(text) || text.find(".avi") != std::string_view::npos) return 0;  // no video decoding here
  const auto dir = fz::scratch() / "rec";
  {
    std::ofstream f(dir / "recording.yaml", std::ios::binary | std::ios::trunc);
    f.write(text.data(), static_cast<std::streamsize>(text.size()));
  }
  try {
    auto rec = mcscan::io::open_recording(dir.string());
    cv::Mat l, r;
    for (std::size_t i = 0; i < rec->frame_count() && i < 8; ++i) rec->read(i, l, r);
    if (rec->frame_count() > 0 && (l.size() != rec->calibration().image_size || r.size() != l.size())) __builtin_trap();
  } catch (const mcscan::Error&) {
  }
  return 0;
}
