// io::write_chart (fit.png, ncc.png): 1-2-5 ticks, units in the labels, PNG and SVG.
#include "mcscan/io/chart.h"

#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "mcscan/core/error.h"
#include "mcscan_test.h"

namespace mcscan::io {
namespace {

TEST(Chart, NiceTicksAreOneTwoFiveSteps) {
  auto near = [](const std::vector<double>& got, const std::vector<double>& want) {
    ASSERT_EQ(got.size(), want.size());
    for (std::size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], 1e-12) << i;
  };
  near(nice_ticks(0, 12.3, 6), {0, 2, 4, 6, 8, 10, 12});
  near(nice_ticks(-0.26, 0.31, 6), {-0.2, -0.1, 0, 0.1, 0.2, 0.3});
  const auto t = nice_ticks(0.5, 0.97, 5);
  ASSERT_FALSE(t.empty());
  EXPECT_NEAR(t.front(), 0.5, 1e-12);
  EXPECT_NEAR(t[1] - t[0], 0.1, 1e-12);
}

TEST(Chart, WritesPanelsWithLabelsAsPngAndSvg) {
  test::TempDir tmp;
  Chart c;
  c.title = "fit";
  c.xlabel = "time (s)";
  ChartPanel top{"displacement (mm)"}, bottom{"residual (mm)"};
  ChartSeries s{"measured", {}, {}, {180, 119, 31}, 1.0, false, true};
  for (int i = 0; i < 100; ++i) s.x.push_back(i * 0.04), s.y.push_back(std::sin(i * 0.1));
  top.series.push_back(s);
  top.marks.push_back({1.0, true, "reference", {0, 0, 0}});
  bottom.weight = 0.4;
  bottom.series.push_back(s);
  c.panels = {top, bottom};
  write_chart((tmp / "c.png").string(), c);
  const cv::Mat png = cv::imread((tmp / "c.png").string());
  ASSERT_FALSE(png.empty());
  EXPECT_EQ(png.cols, c.width);
  EXPECT_EQ(png.rows, c.height);
  cv::Mat blue;
  cv::inRange(png, cv::Scalar(170, 110, 20), cv::Scalar(190, 130, 40), blue);
  EXPECT_GT(cv::countNonZero(blue), 200) << "the series is drawn";
  write_chart((tmp / "c.svg").string(), c);
  std::ifstream in(tmp / "c.svg");
  const std::string svg((std::istreambuf_iterator<char>(in)), {});
  for (const char* text : {"time (s)", "displacement (mm)", "residual (mm)", "reference", "measured"})
    EXPECT_NE(svg.find(text), std::string::npos) << text;
  EXPECT_THROW(write_chart((tmp / "c.jpg").string(), c), InvalidArgument);
  EXPECT_THROW(write_chart((tmp / "e.png").string(), Chart{}), InvalidArgument);
}

}  // namespace
}  // namespace mcscan::io
