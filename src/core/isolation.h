// Runs a command line in a child process with resource limits, so that a crash or a hang inside
// a third-party library (libhdf5, OpenVDB: not designed for hostile files) becomes a clean error
// naming the file instead of taking the caller down with it.
#pragma once
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace matryoshka {

struct IsolationLimits {
  double seconds = 0;          // wall-clock limit, 0 = none; the child is killed past it
  uint64_t data_bytes = 0;     // RLIMIT_DATA (heap and private mappings, not file maps), 0 = none
};

// Pipes from the child, read on the calling thread while it waits. A callback may throw (say,
// the caller cancelled): the child is killed and reaped first, then the exception propagates.
struct IsolationPipes {
  bool capture_stdout = false;
  std::string stdout_text;                                 // the child's stdout when captured
  std::function<void(const std::string&)> stderr_line;    // each stderr line (unset: inherited)
  std::function<void(const std::string&)> fd3_line;       // each line written to fd 3 (unset: no fd 3)
};

// fork + exec of argv (argv[0] is an executable path; stdin, stdout and stderr inherited unless
// `pipes` says otherwise, no other descriptor of the parent), no core dumps. Returns the child's
// exit code. Throws Error (exit 1) naming `file` and `library` when the child dies of a signal or
// is killed at the time limit.
int run_isolated(const std::vector<std::string>& argv, const std::string& file, const std::string& library,
                 const IsolationLimits& limits, IsolationPipes* pipes = nullptr);

}  // namespace matryoshka
