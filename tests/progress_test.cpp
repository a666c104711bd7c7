// Progress observers: a meter reports to the observer of the thread that made it, ends at
// done == total, and an observer that throws aborts the work.
#include <gtest/gtest.h>

#include <stdexcept>
#include <thread>
#include <vector>

#include "core/progress.h"

namespace matryoshka {
namespace {

TEST(Progress, ReportsToTheObserverOfTheCreatingThread) {
  std::vector<std::pair<uint64_t, uint64_t>> seen;
  std::string label;
  {
    Progress::ObserverScope scope([&](const std::string& l, uint64_t done, uint64_t total) {
      label = l;
      seen.push_back({done, total});
    });
    Progress meter("work", 10);
    // Another thread advances it (as TBB workers do): still this observer.
    std::thread worker([&] { meter.advance(4); });
    worker.join();
    meter.advance(20);  // more than the total is reported as the total
    meter.finish();
    // A meter made on another thread has no observer.
    std::thread other([] { Progress elsewhere("other", 5); elsewhere.finish(); });
    other.join();
  }
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(label, "work");
  EXPECT_EQ(seen.back(), (std::pair<uint64_t, uint64_t>{10, 10}));
  for (const auto& s : seen) EXPECT_LE(s.first, s.second);
  // After the scope: no observer.
  seen.clear();
  Progress after("after", 3);
  after.finish();
  EXPECT_TRUE(seen.empty());
}

TEST(Progress, ObserverThatThrowsAbortsTheWork) {
  Progress::ObserverScope scope([](const std::string&, uint64_t, uint64_t) { throw std::runtime_error("stop"); });
  Progress meter("work", 1);
  EXPECT_THROW(meter.finish(), std::runtime_error);
}

}  // namespace
}  // namespace matryoshka
