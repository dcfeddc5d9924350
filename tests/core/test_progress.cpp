// core: ProgressBar prints a slow phase as plain lines with its name and fixed total, and keeps a
// phase that ends within 2 s silent (issue 14: "every command that runs over ~2 s shows progress").
#include <chrono>
#include <string>
#include <thread>

#include "mcscan/core/progress.h"
#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace mcscan {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

TEST(ProgressBar, APhaseThatEndsWithinTwoSecondsPrintsNothing) {
  testing::internal::CaptureStderr();
  {
    ProgressBar bar("1/2 rendering", 0.2);
    for (std::size_t i = 1; i <= 10; ++i) bar.update(i, 10);
  }
  EXPECT_EQ(testing::internal::GetCapturedStderr(), "");
}

TEST(ProgressBar, ASlowPhaseShowsItsNameAndFixedTotalAsPlainLinesAndItsEnd) {
  testing::internal::CaptureStderr();  // not a terminal: plain lines
  {
    ProgressBar bar("1/2 rendering", 0.2);
    bar.update(1, 3);
    std::this_thread::sleep_for(std::chrono::milliseconds(2300));  // the ticker prints after 2 s
    bar.update(2, 3);
    bar.update(3, 3);
  }
  const std::string err = testing::internal::GetCapturedStderr();
  EXPECT_THAT(err, HasSubstr("1/2 rendering: 1/3 (33%)"));  // the ticker's line with the last counts
  EXPECT_THAT(err, HasSubstr("1/2 rendering: 3/3 (100%)"));  // the final line
  EXPECT_THAT(err, Not(HasSubstr("\r")));
}

}  // namespace
}  // namespace mcscan
