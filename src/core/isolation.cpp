// fork/exec with setrlimit in the child (only async-signal-safe calls between fork and exec, so
// it is safe from a multi-threaded parent), waitpid polling against a deadline in the parent.
#include "core/isolation.h"

#include <signal.h>
#include <fcntl.h>
#include <poll.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <thread>

#include "core/error.h"
#include "core/sanitizers.h"

namespace matryoshka {

namespace {

// The read end of one pipe from the child, split into lines for a callback (or kept whole). Both
// are bounded, whatever the child writes: a line is cut at kLineBytes, stdout kept to kWholeBytes.
struct PipeReader {
  static constexpr size_t kLineBytes = 64 << 10, kWholeBytes = 16 << 20;
  int fd = -1;
  std::string pending;
  std::string* whole = nullptr;                          // stdout: kept as it is
  const std::function<void(const std::string&)>* line = nullptr;
  // Reads what is there; false at end of file (or an error other than "try again").
  bool drain() {
    char buffer[4096];
    for (;;) {
      const ssize_t n = ::read(fd, buffer, sizeof buffer);
      if (n == 0) return false;
      if (n < 0) return errno == EAGAIN || errno == EINTR;
      if (whole) {
        whole->append(buffer, std::min(size_t(n), kWholeBytes - std::min(kWholeBytes, whole->size())));
        continue;
      }
      pending.append(buffer, size_t(n));
      for (size_t end; (end = pending.find('\n')) != std::string::npos;) {
        const std::string text = pending.substr(0, end);
        pending.erase(0, end + 1);
        (*line)(text);
      }
      if (pending.size() > kLineBytes) {
        const std::string text = pending.substr(0, kLineBytes);
        pending.clear();
        (*line)(text);
      }
    }
  }
  void finish() {
    if (line && !pending.empty()) (*line)(pending);
    pending.clear();
  }
};

}  // namespace

int run_isolated(const std::vector<std::string>& argv, const std::string& file, const std::string& library,
                 const IsolationLimits& limits, IsolationPipes* pipes) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  // Pipes for stdout, stderr and fd 3 as asked: {read, write}, close-on-exec (the child's copies
  // are dup2'ed onto 1, 2 and 3, which clears the flag there).
  int fds[3][2] = {{-1, -1}, {-1, -1}, {-1, -1}};
  const bool wanted[3] = {pipes && pipes->capture_stdout, pipes && bool(pipes->stderr_line), pipes && bool(pipes->fd3_line)};
  auto close_all = [&] {
    for (auto& f : fds)
      for (int& d : f)
        if (d >= 0) ::close(d), d = -1;
  };
  for (int k = 0; k < 3; ++k)
    if (wanted[k] && ::pipe2(fds[k], O_CLOEXEC) != 0) {
      close_all();
      throw Error(file + ": cannot start the " + library + " reader process: " + std::strerror(errno));
    }
  const pid_t parent = ::getpid();
  const pid_t child = ::fork();
  if (child < 0) {
    close_all();
    throw Error(file + ": cannot start the " + library + " reader process: " + std::strerror(errno));
  }
  if (child == 0) {
    // The child dies with its parent (kill -9 of the command must not leave a writer behind).
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (::getppid() != parent) ::_exit(1);
    for (int k = 0; k < 3; ++k) {
      if (!wanted[k]) continue;
      const int target = k + 1;
      if (fds[k][1] == target) ::fcntl(target, F_SETFD, 0);
      else if (::dup2(fds[k][1], target) < 0) ::_exit(127);
    }
    // Nothing else of the parent's (a Python process's files, the viewer's sockets) reaches a
    // reader of hostile files.
    const unsigned first_closed = wanted[2] ? 4 : 3;
    if (::close_range(first_closed, ~0u, 0) != 0)
      for (int fd = int(first_closed); fd < 4096; ++fd) ::close(fd);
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
  PipeReader readers[3];
  int open_readers = 0;
  for (int k = 0; k < 3; ++k) {
    if (!wanted[k]) continue;
    ::close(fds[k][1]);
    fds[k][1] = -1;
    readers[k].fd = fds[k][0];
    ::fcntl(readers[k].fd, F_SETFL, ::fcntl(readers[k].fd, F_GETFL) | O_NONBLOCK);
    if (k == 0) readers[k].whole = &pipes->stdout_text;
    if (k == 1) readers[k].line = &pipes->stderr_line;
    if (k == 2) readers[k].line = &pipes->fd3_line;
    ++open_readers;
  }
  auto kill_child = [&] {
    int ignored = 0;
    ::kill(child, SIGKILL);
    ::waitpid(child, &ignored, 0);
    close_all();
  };
  const auto start = std::chrono::steady_clock::now();
  int status = 0;
  try {
    for (auto pause = std::chrono::microseconds(200);; pause = std::min(pause * 2, std::chrono::microseconds(20000))) {
      const pid_t done = ::waitpid(child, &status, WNOHANG);
      if (done == child) break;
      if (done < 0 && errno != EINTR) throw Error(file + ": lost the " + library + " reader process: " + std::strerror(errno));
      const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      if (limits.seconds > 0 && elapsed > limits.seconds) {
        kill_child();
        throw Error(file + ": the " + library + " reader did not finish within the time limit of " +
                    std::to_string(int64_t(limits.seconds)) + " s and was stopped (--time-limit); no output written");
      }
      if (open_readers > 0) {
        // Wait on the pipes instead of sleeping, so output is read as it comes (a full pipe
        // would stop the child).
        pollfd polled[3];
        int n = 0;
        for (auto& r : readers)
          if (r.fd >= 0) polled[n++] = {r.fd, POLLIN, 0};
        ::poll(polled, nfds_t(n), int(std::max<int64_t>(1, pause.count() / 1000)));
        for (int k = 0; k < 3; ++k)
          if (readers[k].fd >= 0 && !readers[k].drain()) {
            readers[k].finish();
            ::close(readers[k].fd);
            readers[k].fd = fds[k][0] = -1;
            --open_readers;
          }
      } else {
        std::this_thread::sleep_for(pause);
      }
    }
    // The child is gone: what it wrote is all in the pipes.
    for (auto& r : readers)
      if (r.fd >= 0) {
        r.drain();
        r.finish();
      }
  } catch (...) {
    if (::waitpid(child, &status, WNOHANG) == 0) kill_child();
    close_all();
    throw;
  }
  close_all();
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
