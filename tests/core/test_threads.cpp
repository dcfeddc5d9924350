// thread_budget (mcscan/core/threads.h): MCSCAN_THREADS as `evaluate --jobs` sets it, else the
// CPUs of the process, clamped to the stage's maximum; a bad value is an error naming the variable.
#include <sched.h>
#include <stdlib.h>

#include <string>

#include "mcscan/core/error.h"
#include "mcscan/core/threads.h"
#include <gtest/gtest.h>

namespace mcscan {
namespace {

class ThreadBudget : public ::testing::Test {
 protected:
  void SetUp() override {
    if (const char* v = std::getenv("MCSCAN_THREADS")) saved_ = v, had_ = true;
  }
  void TearDown() override {
    if (had_) setenv("MCSCAN_THREADS", saved_.c_str(), 1);
    else unsetenv("MCSCAN_THREADS");
  }
  std::string saved_;
  bool had_ = false;
};

TEST_F(ThreadBudget, EnvironmentSetsTheBudgetClampedToTheMaximum) {
  setenv("MCSCAN_THREADS", "3", 1);
  EXPECT_EQ(thread_budget(8), 3);
  EXPECT_EQ(thread_budget(2), 2);
  setenv("MCSCAN_THREADS", "1", 1);
  EXPECT_EQ(thread_budget(2), 1);
}

TEST_F(ThreadBudget, UnsetIsTheCpusOfTheProcess) {
  unsetenv("MCSCAN_THREADS");
  cpu_set_t set;
  CPU_ZERO(&set);
  ASSERT_EQ(sched_getaffinity(0, sizeof set, &set), 0);
  const int cpus = CPU_COUNT(&set);
  EXPECT_EQ(thread_budget(1024), cpus);
  EXPECT_EQ(thread_budget(1), 1);
}

TEST_F(ThreadBudget, BadValueNamesTheVariable) {
  for (const char* bad : {"0", "two", "-1", "2x"}) {
    setenv("MCSCAN_THREADS", bad, 1);
    try {
      thread_budget(2);
      ADD_FAILURE() << "no error for MCSCAN_THREADS=" << bad;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("MCSCAN_THREADS"), std::string::npos) << e.what();
    }
  }
}

}  // namespace
}  // namespace mcscan
