// OutputFile: nothing appears before commit, nothing survives a kill -9 (unnamed O_TMPFILE files;
// pid-named ones are swept by the next writer in the directory), commit replaces atomically.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "core/output_file.h"
#include "test_support.h"

namespace matryoshka {
namespace {

namespace fs = std::filesystem;
using testing::ScratchDirectory;

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

std::string contents(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// A pid that surely belongs to no process: a child that has exited and been reaped.
pid_t dead_pid() {
  const pid_t child = ::fork();
  if (child == 0) ::_exit(0);
  int status = 0;
  ::waitpid(child, &status, 0);
  return child;
}

struct Mode {
  bool named;
  const char* label;
};

class OutputFileModes : public ::testing::TestWithParam<Mode> {
 protected:
  void SetUp() override { set_output_file_force_named(GetParam().named); }
  void TearDown() override { set_output_file_force_named(false); }
};

TEST_P(OutputFileModes, CommitReplacesTheTargetAndLeavesNothingElse) {
  ScratchDirectory dir;
  const std::string target = dir.path("out.bin");
  { std::ofstream(target) << "old"; }
  {
    OutputFile out(target);
    out.append("new contents", 12);
    EXPECT_EQ(out.anonymous(), !GetParam().named);
    // Until commit the target holds the old file; an unnamed temporary is not in the directory.
    EXPECT_EQ(contents(target), "old");
    EXPECT_EQ(entries(dir.root()).size(), GetParam().named ? 2u : 1u);
    out.commit();
  }
  EXPECT_EQ(contents(target), "new contents");
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"out.bin"});
  {
    OutputFile abandoned(target);  // destroyed without commit: the old file stays, nothing else
    abandoned.append("x", 1);
  }
  EXPECT_EQ(contents(target), "new contents");
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"out.bin"});
}

TEST_P(OutputFileModes, KillDashNineLeavesNothingOnceTheNextWriterRan) {
  ScratchDirectory dir;
  const std::string target = dir.path("big.bin");
  for (int round = 0; round < 3; ++round) {
    int ready[2];
    ASSERT_EQ(::pipe(ready), 0);
    const pid_t child = ::fork();
    if (child == 0) {
      OutputFile out(target);
      std::vector<char> block(1 << 20, 'x');
      for (int i = 0; i < 8; ++i) out.append(block.data(), block.size());
      const char c = 1;
      if (::write(ready[1], &c, 1) != 1) ::_exit(3);
      for (;;) ::pause();  // killed here, mid-output
    }
    char c = 0;
    ASSERT_EQ(::read(ready[0], &c, 1), 1);
    ::close(ready[0]);
    ::close(ready[1]);
    ::kill(child, SIGKILL);
    int status = 0;
    ::waitpid(child, &status, 0);
    ASSERT_TRUE(WIFSIGNALED(status));
    // Unnamed: gone with the process. Named: the pid-tagged file stays until the next writer.
    EXPECT_EQ(entries(dir.root()).size(), GetParam().named ? 1u : 0u);
    {
      OutputFile next(target);
      next.append("ok", 2);
      next.commit();
    }
    EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"big.bin"});
    fs::remove(target);
  }
}

INSTANTIATE_TEST_SUITE_P(Both, OutputFileModes,
                         ::testing::Values(Mode{false, "unnamed"}, Mode{true, "named"}),
                         [](const auto& info) { return std::string(info.param.label); });

TEST(OutputFile, SweepRemovesOnlyTemporariesOfDeadProcesses) {
  ScratchDirectory dir;
  const std::string dead = ".a.vol.tmp." + std::to_string(dead_pid()) + ".Ab3xYz";
  const std::string alive = ".a.vol.tmp." + std::to_string(::getppid()) + ".Ab3xYz";
  const std::string legacy = ".a.vol.tmp.Ab3xYz";  // no pid: owner unknown, kept
  const std::string user = "notes.tmp.123.txt";
  for (const std::string& n : {dead, alive, legacy, user}) std::ofstream(dir.path(n)) << "x";
  EXPECT_EQ(sweep_stale_temporaries(dir.root().string()), 1);
  std::vector<std::string> expected{alive, legacy, user};
  std::sort(expected.begin(), expected.end());
  EXPECT_EQ(entries(dir.root()), expected);
}

}  // namespace
}  // namespace matryoshka
