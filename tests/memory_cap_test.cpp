// The memory cap: a child far over the cap dies, one under it succeeds with a sensible peak, the
// cgroup is gone afterwards. Skips (with the reason) where no memory cgroup can be made.
#include "core/memory_cap.h"

#include <signal.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>

#include "core/error.h"
#include "test_support.h"

namespace matryoshka {
namespace {

#define REQUIRE_MEMORY_CAP()                                             \
  do {                                                                   \
    std::string why;                                                     \
    if (!memory_cap_available(&why)) GTEST_SKIP() << "no memory cgroup: " << why; \
  } while (0)

// Allocates and touches `bytes` (every page written), then returns 0.
int touch(uint64_t bytes) {
  std::vector<char> block(bytes);
  for (uint64_t i = 0; i < bytes; i += 4096) block[i] = char(i);
  volatile char sink = block[bytes / 2];
  (void)sink;
  return 0;
}

constexpr uint64_t kMiB = 1ull << 20;

TEST(MemoryCap, ChildOverTheCapIsKilled) {
  REQUIRE_MEMORY_CAP();
  MemoryCapOptions o;
  o.limit_bytes = 64 * kMiB;
  const MemoryCapResult r = run_with_memory_cap([] { return touch(512 * kMiB); }, o);
  EXPECT_TRUE(r.capped);
  EXPECT_FALSE(r.succeeded());
  // The OOM killer (SIGKILL) or, where the allocation itself is refused, std::bad_alloc (exit 3).
  EXPECT_TRUE(r.oom_killed || r.signal == SIGKILL || r.exit_code == 3) << r.to_json().dump();
  EXPECT_LE(r.peak_bytes, o.limit_bytes + kMiB) << r.to_json().dump();
  EXPECT_GE(r.peak_bytes, o.limit_bytes / 2) << r.to_json().dump();
  EXPECT_TRUE(r.limit_hits > 0 || r.oom_killed);
}

TEST(MemoryCap, ChildUnderTheCapSucceedsWithItsPeak) {
  REQUIRE_MEMORY_CAP();
  MemoryCapOptions o;
  o.limit_bytes = 128 * kMiB;
  const MemoryCapResult r = run_with_memory_cap([] { return touch(48 * kMiB); }, o);
  EXPECT_TRUE(r.capped);
  EXPECT_TRUE(r.succeeded()) << r.to_json().dump();
  EXPECT_FALSE(r.oom_killed);
  EXPECT_GE(r.peak_bytes, 40 * kMiB) << r.to_json().dump();
  EXPECT_LE(r.peak_bytes, o.limit_bytes) << r.to_json().dump();
  EXPECT_GE(r.peak_resident_bytes, 40 * kMiB);
  EXPECT_GT(r.seconds, 0);
}

TEST(MemoryCap, UnlimitedStillMeasures) {
  REQUIRE_MEMORY_CAP();
  MemoryCapOptions o;  // limit 0: a cgroup without a limit
  const MemoryCapResult r = run_with_memory_cap([] { return touch(96 * kMiB); }, o);
  EXPECT_TRUE(r.succeeded());
  EXPECT_GE(r.peak_bytes, 90 * kMiB);
}

TEST(MemoryCap, ProgramExitCodeOutputAndIo) {
  REQUIRE_MEMORY_CAP();
  testing::ScratchDirectory scratch;
  MemoryCapOptions o;
  o.limit_bytes = 64 * kMiB;
  o.stdout_path = scratch.path("out");
  MemoryCapResult r = run_with_memory_cap({"/bin/sh", "-c", "echo hello; head -c 3000000 /dev/zero >/dev/null; exit 7"}, o);
  EXPECT_TRUE(r.exited);
  EXPECT_EQ(r.exit_code, 7);
  std::ifstream in(o.stdout_path);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "hello");
  // The shell's own I/O (its children's are not counted: /proc/<pid>/io of the child only).
  EXPECT_GT(r.rchar, 0u);
  EXPECT_THROW(run_with_memory_cap({"/nonexistent/program"}, o), Error);
}

TEST(MemoryCap, CgroupIsRemovedAfterwards) {
  REQUIRE_MEMORY_CAP();
  testing::ScratchDirectory scratch;
  MemoryCapOptions o;
  o.limit_bytes = 64 * kMiB;
  o.stdout_path = scratch.path("cgroup");
  ASSERT_TRUE(run_with_memory_cap({"/bin/cat", "/proc/self/cgroup"}, o).succeeded());
  std::ifstream in(o.stdout_path);
  std::string line, path;
  while (std::getline(in, line))
    if (line.find("matryoshka-cap-") != std::string::npos) path = line.substr(line.find(':', line.find(':') + 1) + 1);
  ASSERT_FALSE(path.empty()) << "the child was not in a matryoshka-cap cgroup";
  for (const char* mount : {"/sys/fs/cgroup", "/sys/fs/cgroup/memory", "/sys/fs/cgroup/unified"})
    EXPECT_FALSE(std::filesystem::exists(std::string(mount) + path)) << mount << path;
}

TEST(MemoryCap, UncappedFallbackIsMarked) {
  // Whatever the machine, allow_uncapped must never throw for want of a cgroup.
  MemoryCapOptions o;
  o.limit_bytes = 64 * kMiB;
  o.allow_uncapped = true;
  const MemoryCapResult r = run_with_memory_cap([] { return 0; }, o);
  EXPECT_TRUE(r.succeeded());
  std::string why;
  EXPECT_EQ(r.capped, memory_cap_available(&why));
  if (!r.capped) {
    EXPECT_FALSE(r.why_uncapped.empty());
  }
}

}  // namespace
}  // namespace matryoshka
