// The progress observer: it hears each meter, and returning false cancels the work it watches,
// which then leaves no output behind.
#include <gtest/gtest.h>

#include <filesystem>

#include "core/progress.h"
#include "generate/procedural.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

struct ObserverScope {
  explicit ObserverScope(ProgressObserver o) { Progress::set_observer(std::move(o)); }
  ~ObserverScope() { Progress::set_observer(nullptr); }
};

TEST(Progress, ObserverHearsLabelAndFinalFraction) {
  std::vector<std::pair<std::string, double>> heard;
  ObserverScope scope([&](const std::string& label, double f) { heard.push_back({label, f}); return true; });
  {
    Progress p("counting", 10);
    for (int i = 0; i < 10; ++i) p.advance();
    p.finish();
  }
  ASSERT_GE(heard.size(), 2u);
  EXPECT_EQ(heard.front().first, "counting");
  EXPECT_DOUBLE_EQ(heard.front().second, 0.1);  // the first advance is reported at once
  EXPECT_DOUBLE_EQ(heard.back().second, 1.0);
}

TEST(Progress, ReturningFalseCancelsATreeBuildAndLeavesNoFile) {
  testing::ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::sphere;
  g.dims = {64, 64, 64};
  generate_volume(dir.path("s.vol"), g);
  Volume volume(dir.path("s.vol"));
  int calls = 0;
  ObserverScope scope([&](const std::string&, double) { ++calls; return false; });
  TreeBuildOptions o;
  o.show_progress = false;
  EXPECT_THROW(build_tree(volume, dir.path("s.tree"), o), Cancelled);
  EXPECT_GE(calls, 1);
  for (const auto& e : std::filesystem::directory_iterator(dir.root()))
    EXPECT_EQ(e.path().filename(), "s.vol") << "left behind: " << e.path();
}

}  // namespace
}  // namespace matryoshka
