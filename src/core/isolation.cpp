// fork/exec with setrlimit in the child (only async-signal-safe calls between fork and exec, so
// it is safe from a multi-threaded parent), waitpid polling against a deadline in the parent.
#include "core/isolation.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <thread>

#include "core/error.h"

namespace matryoshka {

namespace {
#if defined(__SANITIZE_ADDRESS__)
constexpr bool kAddressSanitizer = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool kAddressSanitizer = true;
#else
constexpr bool kAddressSanitizer = false;
#endif
#else
constexpr bool kAddressSanitizer = false;
#endif
}  // namespace

int run_isolated(const std::vector<std::string>& argv, const std::string& file, const std::string& library,
                 const IsolationLimits& limits) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  const pid_t parent = ::getpid();
  const pid_t child = ::fork();
  if (child < 0) throw Error(file + ": cannot start the " + library + " reader process: " + std::strerror(errno));
  if (child == 0) {
    // The child dies with its parent (kill -9 of the command must not leave a writer behind).
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (::getppid() != parent) ::_exit(1);
    struct rlimit none = {0, 0};
    ::setrlimit(RLIMIT_CORE, &none);
    // ASan reserves terabytes of shadow memory as private mappings: a data limit would stop it.
    if (limits.data_bytes > 0 && !kAddressSanitizer) {
      struct rlimit data = {rlim_t(limits.data_bytes), rlim_t(limits.data_bytes)};
      ::setrlimit(RLIMIT_DATA, &data);
    }
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  const auto start = std::chrono::steady_clock::now();
  int status = 0;
  for (auto pause = std::chrono::microseconds(200);; pause = std::min(pause * 2, std::chrono::microseconds(20000))) {
    const pid_t done = ::waitpid(child, &status, WNOHANG);
    if (done == child) break;
    if (done < 0 && errno != EINTR) throw Error(file + ": lost the " + library + " reader process: " + std::strerror(errno));
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (limits.seconds > 0 && elapsed > limits.seconds) {
      ::kill(child, SIGKILL);
      ::waitpid(child, &status, 0);
      throw Error(file + ": the " + library + " reader did not finish within the time limit of " +
                  std::to_string(int64_t(limits.seconds)) + " s and was stopped (--time-limit); no output written");
    }
    std::this_thread::sleep_for(pause);
  }
  if (WIFSIGNALED(status)) {
    const int s = WTERMSIG(status);
    throw Error(file + ": the " + library + " reader crashed on this file (signal " + std::to_string(s) + ", " +
                strsignal(s) + "); no output written");
  }
  if (WIFEXITED(status) && WEXITSTATUS(status) == 127)
    throw Error(file + ": cannot run the " + library + " reader process (" + argv[0] + ")");
  return WIFEXITED(status) ? WEXITSTATUS(status) : 1;
}

}  // namespace matryoshka
