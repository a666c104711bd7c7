// Progress observers: a meter reports to the observer of the thread that made it, ends at
// done == total, and an observer that throws aborts the work.
#include <gtest/gtest.h>

#include <filesystem>
#include <stdexcept>
#include <thread>
#include <vector>

#include "core/progress.h"
#include "generate/procedural.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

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

TEST(Progress, CancellingATreeBuildLeavesNoFile) {
  testing::ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::sphere;
  g.dims = {64, 64, 64};
  generate_volume(dir.path("s.vol"), g);
  Volume volume(dir.path("s.vol"));
  int calls = 0;
  Progress::ObserverScope scope([&](const std::string& label, uint64_t, uint64_t) {
    ++calls;
    throw Cancelled(label);
  });
  TreeBuildOptions o;
  o.show_progress = false;
  EXPECT_THROW(build_tree(volume, dir.path("s.tree"), o), Cancelled);
  EXPECT_GE(calls, 1);
  for (const auto& e : std::filesystem::directory_iterator(dir.root()))
    EXPECT_EQ(e.path().filename(), "s.vol") << "left behind: " << e.path();
}

}  // namespace
}  // namespace matryoshka
