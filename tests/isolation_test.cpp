// run_isolated (core/isolation): exit codes pass through; a crash or a hang in the child is a clean
// Error naming the file; and the CLI's OpenVDB/HDF5 import turns a reader that blocks for ever (a
// FIFO named like a data file) into exit 1 with nothing written.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <chrono>
#include <filesystem>

#include "core/error.h"
#include "core/isolation.h"
#include "core/sanitizers.h"
#include "test_support.h"

namespace matryoshka {
namespace {

std::string error_of(const std::vector<std::string>& argv, const IsolationLimits& limits) {
  try {
    run_isolated(argv, "input.vdb", "OpenVDB", limits);
  } catch (const Error& e) {
    EXPECT_EQ(e.exit_code(), 1);
    return e.what();
  }
  return "";
}

TEST(Isolation, ExitCodesPassThrough) {
  EXPECT_EQ(run_isolated({"/bin/sh", "-c", "exit 0"}, "f", "lib", {}), 0);
  EXPECT_EQ(run_isolated({"/bin/sh", "-c", "exit 2"}, "f", "lib", {}), 2);
}

TEST(Isolation, CrashAndHangBecomeErrorsNamingTheFile) {
  const std::string crash = error_of({"/bin/sh", "-c", "kill -SEGV $$"}, {});
  EXPECT_EQ(crash.rfind("input.vdb: the OpenVDB reader crashed on this file (signal 11", 0), 0u) << crash;
  IsolationLimits limits;
  limits.seconds = 0.3;
  const auto start = std::chrono::steady_clock::now();
  const std::string hang = error_of({"/bin/sleep", "30"}, limits);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5.0);
  EXPECT_NE(hang.find("did not finish within the time limit"), std::string::npos) << hang;
  EXPECT_NE(error_of({"/nonexistent/program"}, {}).find("cannot run"), std::string::npos);
}

// What import_volume_in_child reads back: stdout whole, stderr and fd 3 line by line (the last
// line without its newline too), while the child still runs; 2 MB of stdout must not stall it
// (a full pipe would, if it were read only at the end).
TEST(Isolation, PipesCarryStdoutStderrAndFd3Lines) {
  IsolationPipes pipes;
  pipes.capture_stdout = true;
  std::vector<std::string> err, three;
  pipes.stderr_line = [&](const std::string& l) { err.push_back(l); };
  pipes.fd3_line = [&](const std::string& l) { three.push_back(l); };
  const int code = run_isolated({"/bin/sh", "-c",
                                 "echo out; echo first >&2; printf '1 2 x\\n3 4 y' >&3; head -c 2000000 /dev/zero; "
                                 "echo second >&2; exit 3"},
                                "f", "lib", {}, &pipes);
  EXPECT_EQ(code, 3);
  ASSERT_EQ(pipes.stdout_text.size(), 4u + 2000000u);
  EXPECT_EQ(pipes.stdout_text.substr(0, 4), "out\n");
  EXPECT_EQ(err, (std::vector<std::string>{"first", "second"}));
  EXPECT_EQ(three, (std::vector<std::string>{"1 2 x", "3 4 y"}));
  // Without pipes, nothing is captured, and fd 3 is closed in the child even when the parent has one
  // open (ctest does): the child inherits only stdin, stdout and stderr.
  EXPECT_EQ(run_isolated({"/bin/sh", "-c", "echo x >&3"}, "f", "lib", {}), 2);
}

// Whatever the child writes, what is kept stays bounded: lines are cut at 64 KB, stdout at 16 MB.
TEST(Isolation, PipedOutputIsBounded) {
  IsolationPipes pipes;
  pipes.capture_stdout = true;
  std::vector<size_t> lines;
  pipes.stderr_line = [&](const std::string& l) { lines.push_back(l.size()); };
  EXPECT_EQ(run_isolated({"/bin/sh", "-c", "head -c 200000 /dev/zero | tr '\\0' a >&2; head -c 20000000 /dev/zero"},
                         "f", "lib", {}, &pipes),
            0);
  EXPECT_EQ(pipes.stdout_text.size(), size_t(16) << 20);
  size_t total = 0;
  for (size_t n : lines) {
    EXPECT_LE(n, size_t(64) << 10);
    total += n;
  }
  EXPECT_GE(lines.size(), 3u);
  EXPECT_LE(total, 200000u);
}

// A callback that throws (the Python caller pressed Ctrl-C) stops the child at once.
TEST(Isolation, AThrowingCallbackKillsTheChild) {
  IsolationPipes pipes;
  pipes.fd3_line = [](const std::string&) { throw Error("cancelled"); };
  const auto start = std::chrono::steady_clock::now();
  try {
    run_isolated({"/bin/sh", "-c", "echo go >&3; exec sleep 30"}, "f", "lib", {}, &pipes);
    ADD_FAILURE() << "the callback's exception should propagate";
  } catch (const Error& e) {
    EXPECT_STREQ(e.what(), "cancelled");
  }
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5.0);
}

TEST(Isolation, DataLimitStopsARunawayAllocation) {
  if (kAddressSanitizer)
    GTEST_SKIP() << "ASan build: run_isolated sets no data limit (ASan's shadow memory would hit it)";
  IsolationLimits limits;
  limits.data_bytes = 64ull << 20;
  // dd allocates its 1 GiB block buffer up front: refused under a 64 MiB data limit.
  const int code = run_isolated({"/bin/dd", "if=/dev/zero", "of=/dev/null", "bs=1G", "count=1"}, "f", "lib", limits);
  EXPECT_NE(code, 0);
}

TEST(Isolation, CliImportOfABlockingFileStopsAtTheTimeLimit) {
  testing::ScratchDirectory dir;
  for (const char* format : {"hdf5", "vdb"}) {
    const std::string fifo = dir.path(std::string("blocks.") + format);
    ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
    const auto r = testing::run_cli("import " + fifo + " --format " + format + " --time-limit 1 -o " + dir.path("out.vol"));
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_NE(r.err.find("blocks."), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("time limit of 1 s"), std::string::npos) << r.err;
    EXPECT_FALSE(std::filesystem::exists(dir.path("out.vol")));
  }
}

}  // namespace
}  // namespace matryoshka
