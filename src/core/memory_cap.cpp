// Memory cgroups for one child process: find the hierarchy, make a child cgroup beside this
// process, move the forked child in before it runs, read the peak and the OOM count, remove it.
#include "core/memory_cap.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <new>
#include <optional>
#include <sstream>
#include <thread>

#include "core/error.h"
#include "core/resource_usage.h"

namespace matryoshka {

namespace {

namespace fs = std::filesystem;

constexpr const char* kPrefix = "matryoshka-cap-";

std::optional<std::string> read_text(const std::string& path) {
  std::ifstream in(path);
  if (!in) return std::nullopt;
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// Writes `text` with one write(2), as cgroup files require; false with errno text in `error`.
bool write_text(const std::string& path, const std::string& text, std::string* error = nullptr) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0) {
    if (error) *error = path + ": " + std::strerror(errno);
    return false;
  }
  const ssize_t n = ::write(fd, text.data(), text.size());
  const int saved = errno;
  ::close(fd);
  if (n != ssize_t(text.size())) {
    if (error) *error = "writing '" + text + "' to " + path + ": " + std::strerror(n < 0 ? saved : EIO);
    return false;
  }
  return true;
}

std::optional<uint64_t> read_number(const std::string& path) {
  const auto text = read_text(path);
  if (!text) return std::nullopt;
  try {
    return std::stoull(*text);
  } catch (const std::exception&) {
    return std::nullopt;  // "max"
  }
}

// The value of `key` in a "key value" per line file (memory.events, memory.oom_control).
uint64_t keyed_number(const std::string& path, const std::string& key) {
  const auto text = read_text(path);
  if (!text) return 0;
  std::istringstream in(*text);
  std::string line, k;
  while (std::getline(in, line)) {
    std::istringstream fields(line);
    uint64_t v;
    if (fields >> k >> v && k == key) return v;
  }
  return 0;
}

bool has_token(const std::string& list, const std::string& token, char separator) {
  std::stringstream in(list);
  std::string part;
  while (std::getline(in, part, separator)) {
    while (!part.empty() && (part.back() == '\n' || part.back() == ' ')) part.pop_back();
    if (part == token) return true;
  }
  return false;
}

struct Mount {
  std::string root, point, type, super_options;
};

std::vector<Mount> cgroup_mounts() {
  std::vector<Mount> mounts;
  std::ifstream in("/proc/self/mountinfo");
  std::string line;
  while (std::getline(in, line)) {
    // id parent major:minor root mountpoint options [optional...] - type source super_options
    std::istringstream s(line);
    std::vector<std::string> f;
    std::string w;
    while (s >> w) f.push_back(w);
    size_t dash = 0;
    while (dash < f.size() && f[dash] != "-") ++dash;
    if (f.size() < 5 || dash + 1 >= f.size()) continue;
    Mount m{f[3], f[4], f[dash + 1], dash + 3 < f.size() ? f[dash + 3] : ""};
    if (m.type == "cgroup" || m.type == "cgroup2") mounts.push_back(m);
  }
  return mounts;
}

// This process's cgroup path in the hierarchy holding `controller` ("" = the v2 line "0::").
std::optional<std::string> own_cgroup(const std::string& controller) {
  std::ifstream in("/proc/self/cgroup");
  std::string line;
  while (std::getline(in, line)) {
    const size_t a = line.find(':'), b = line.find(':', a + 1);
    if (a == std::string::npos || b == std::string::npos) continue;
    const std::string controllers = line.substr(a + 1, b - a - 1), path = line.substr(b + 1);
    if (controller.empty() ? (line.substr(0, a) == "0" && controllers.empty()) : has_token(controllers, controller, ','))
      return path;
  }
  return std::nullopt;
}

// The directory of cgroup `path` under a mount of that hierarchy whose root is `mount.root`.
std::optional<std::string> cgroup_directory(const Mount& mount, const std::string& path) {
  std::string relative = path;
  if (mount.root != "/") {
    if (relative.rfind(mount.root, 0) != 0) return std::nullopt;
    relative = relative.substr(mount.root.size());
  }
  const fs::path dir = fs::path(mount.point) / fs::path(relative).relative_path();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return std::nullopt;
  return dir.string();
}

struct Hierarchy {
  int version = 0;
  std::string parent;  // where the child cgroups go
};

std::optional<Hierarchy> find_hierarchy(std::string* why) {
  std::vector<std::string> reasons;
  const std::vector<Mount> mounts = cgroup_mounts();
  for (const Mount& m : mounts) {
    if (m.type != "cgroup2") continue;
    const auto own = own_cgroup("");
    if (!own) continue;
    const auto dir = cgroup_directory(m, *own);
    if (!dir) {
      reasons.push_back("cgroup v2 at " + m.point + ": this process's cgroup " + *own + " is not visible there");
      continue;
    }
    const auto controllers = read_text(*dir + "/cgroup.controllers");
    if (!controllers || !has_token(*controllers, "memory", ' ')) {
      reasons.push_back("cgroup v2 at " + m.point + ": no memory controller in " + *dir);
      continue;
    }
    const auto subtree = read_text(*dir + "/cgroup.subtree_control");
    std::string error;
    if (!(subtree && has_token(*subtree, "memory", ' ')) && !write_text(*dir + "/cgroup.subtree_control", "+memory", &error)) {
      reasons.push_back("cgroup v2: cannot enable the memory controller for children of " + *dir + " (" + error +
                        "; a non-root cgroup holding processes cannot delegate controllers)");
      continue;
    }
    return Hierarchy{2, *dir};
  }
  for (const Mount& m : mounts) {
    if (m.type != "cgroup" || !has_token(m.super_options, "memory", ',')) continue;
    const auto own = own_cgroup("memory");
    if (!own) {
      reasons.push_back("cgroup v1 memory at " + m.point + ": this process is in no memory cgroup");
      continue;
    }
    const auto dir = cgroup_directory(m, *own);
    if (!dir) {
      reasons.push_back("cgroup v1 memory at " + m.point + ": this process's cgroup " + *own + " is not visible there");
      continue;
    }
    if (::access((*dir + "/memory.limit_in_bytes").c_str(), F_OK) != 0) {
      reasons.push_back("cgroup v1 memory: no memory.limit_in_bytes in " + *dir);
      continue;
    }
    return Hierarchy{1, *dir};
  }
  if (why) {
    if (reasons.empty()) *why = "no cgroup filesystem with a memory controller is mounted (see /proc/self/mountinfo)";
    else {
      *why = reasons[0];
      for (size_t i = 1; i < reasons.size(); ++i) *why += "; " + reasons[i];
    }
  }
  return std::nullopt;
}

bool swap_configured() {
  return keyed_number("/proc/meminfo", "SwapTotal:") > 0;
}

// Removes cgroups a killed run left behind: ours by name, of a pid that no longer exists, empty.
void remove_stale(const std::string& parent) {
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(parent, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(kPrefix, 0) != 0) continue;
    const long pid = std::strtol(name.c_str() + std::strlen(kPrefix), nullptr, 10);
    if (pid <= 0 || (::kill(pid_t(pid), 0) != 0 && errno == ESRCH)) ::rmdir(entry.path().c_str());
  }
}

class Cgroup {
 public:
  Cgroup(const Hierarchy& h, uint64_t limit) : version_(h.version) {
    static std::atomic<uint64_t> counter{0};
    remove_stale(h.parent);
    dir_ = h.parent + "/" + kPrefix + std::to_string(::getpid()) + "-" + std::to_string(counter++);
    if (::mkdir(dir_.c_str(), 0755) != 0) {
      const std::string e = std::strerror(errno);
      dir_.clear();
      throw Error("memory cap: cannot create a cgroup in " + h.parent + ": " + e);
    }
    std::string error;
    if (version_ == 2) {
      if (::access(file("memory.max").c_str(), F_OK) != 0)
        fail_here("the memory controller is not enabled for " + dir_ + " (no memory.max)");
      if (!write_text(file("memory.max"), limit ? std::to_string(limit) : "max", &error)) fail_here(error);
      if (limit && ::access(file("memory.swap.max").c_str(), F_OK) == 0 && !write_text(file("memory.swap.max"), "0", &error))
        fail_here(error);
      has_peak_ = ::access(file("memory.peak").c_str(), F_OK) == 0;
    } else {
      if (limit) {
        if (!write_text(file("memory.limit_in_bytes"), std::to_string(limit), &error)) fail_here(error);
        // With swap configured and accounted, cap memory + swap too (no escape to swap). Without
        // swap it adds nothing, and some kernels then count the limit hits in neither failcnt.
        if (swap_configured() && ::access(file("memory.memsw.limit_in_bytes").c_str(), F_OK) == 0 &&
            !write_text(file("memory.memsw.limit_in_bytes"), std::to_string(limit), &error))
          fail_here(error);
      }
      has_peak_ = true;  // memory.max_usage_in_bytes
    }
  }
  ~Cgroup() { destroy(); }
  Cgroup(const Cgroup&) = delete;
  Cgroup& operator=(const Cgroup&) = delete;

  std::string file(const char* name) const { return dir_ + "/" + name; }
  bool has_peak() const { return has_peak_; }
  void add(pid_t pid) {
    std::string error;
    if (!write_text(file("cgroup.procs"), std::to_string(pid), &error)) throw Error("memory cap: " + error);
  }
  uint64_t current() const {
    return read_number(file(version_ == 2 ? "memory.current" : "memory.usage_in_bytes")).value_or(0);
  }
  uint64_t peak() const {
    return read_number(file(version_ == 2 ? "memory.peak" : "memory.max_usage_in_bytes")).value_or(0);
  }
  uint64_t oom_kills() const {
    return keyed_number(file(version_ == 2 ? "memory.events" : "memory.oom_control"), "oom_kill");
  }
  uint64_t limit_hits() const {
    if (version_ == 2) return keyed_number(file("memory.events"), "max");
    // With memsw limited too, the memory+swap counter is charged first and takes the hits.
    return read_number(file("memory.failcnt")).value_or(0) + read_number(file("memory.memsw.failcnt")).value_or(0);
  }

  // Kills whatever is left inside, then removes the directory (retrying while tasks drain).
  void destroy() noexcept {
    if (dir_.empty()) return;
    for (int attempt = 0; attempt < 200; ++attempt) {
      if (::rmdir(dir_.c_str()) == 0 || errno == ENOENT) break;
      if (errno != EBUSY) break;
      if (version_ == 2 && ::access(file("cgroup.kill").c_str(), F_OK) == 0) write_text(file("cgroup.kill"), "1");
      if (const auto procs = read_text(file("cgroup.procs"))) {
        std::istringstream in(*procs);
        long pid;
        while (in >> pid)
          if (pid > 0) ::kill(pid_t(pid), SIGKILL);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    dir_.clear();
  }

 private:
  [[noreturn]] void fail_here(const std::string& what) {
    destroy();
    throw Error("memory cap: " + what);
  }
  int version_;
  std::string dir_;
  bool has_peak_ = false;
};

struct ChildIo {
  uint64_t rchar = 0, wchar = 0, read_bytes = 0, write_bytes = 0;
};

ChildIo read_child_io(pid_t pid) {
  ChildIo io;
  const auto text = read_text("/proc/" + std::to_string(pid) + "/io");
  if (!text) return io;
  std::istringstream in(*text);
  std::string key;
  uint64_t value;
  while (in >> key >> value) {
    if (key == "rchar:") io.rchar = value;
    else if (key == "wchar:") io.wchar = value;
    else if (key == "read_bytes:") io.read_bytes = value;
    else if (key == "write_bytes:") io.write_bytes = value;
  }
  return io;
}

int open_output(const std::string& path) {
  if (path.empty()) return -1;
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw Error(path + ": cannot open for the child's output: " + std::strerror(errno));
  return fd;
}

// The child side between fork and exec (or the function): only async-signal-safe calls until
// the parent says go.
struct ChildSetup {
  int go_read, error_write, out_fd, err_fd;
};

void child_prepare(const ChildSetup& s) {
  if (s.out_fd >= 0) ::dup2(s.out_fd, 1);
  if (s.err_fd >= 0) ::dup2(s.err_fd, 2);
  char c;
  ssize_t n;
  do n = ::read(s.go_read, &c, 1);
  while (n < 0 && errno == EINTR);
  if (n != 1) ::_exit(127);  // the parent could not place us in the cgroup
  ::close(s.go_read);
}

MemoryCapResult run_child(const std::function<void(const ChildSetup&)>& child_main, const MemoryCapOptions& options,
                          const std::string& what) {
  MemoryCapResult result;
  result.limit_bytes = options.limit_bytes;
  std::optional<Cgroup> cgroup;
  std::string why;
  if (const auto h = find_hierarchy(&why)) {
    try {
      cgroup.emplace(*h, options.limit_bytes);
      result.cgroup = h->version == 2 ? "v2" : "v1";
    } catch (const Error& e) {
      why = e.what();
    }
  }
  if (!cgroup) {
    if (!options.allow_uncapped) throw Error(why.rfind("memory cap:", 0) == 0 ? why : "memory cap: " + why);
    result.why_uncapped = why;
  }
  result.capped = cgroup.has_value();

  struct Fd {
    int fd = -1;
    ~Fd() {
      if (fd >= 0) ::close(fd);
    }
  } out, err, go_r, go_w, er_r, er_w;
  out.fd = open_output(options.stdout_path);
  err.fd = open_output(options.stderr_path);
  int p[2];
  if (::pipe2(p, O_CLOEXEC) != 0) throw Error(std::string("memory cap: pipe: ") + std::strerror(errno));
  go_r.fd = p[0], go_w.fd = p[1];
  if (::pipe2(p, O_CLOEXEC) != 0) throw Error(std::string("memory cap: pipe: ") + std::strerror(errno));
  er_r.fd = p[0], er_w.fd = p[1];
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) throw Error(std::string("memory cap: fork: ") + std::strerror(errno));
  if (pid == 0) {
    child_main(ChildSetup{go_r.fd, er_w.fd, out.fd, err.fd});
    ::_exit(127);
  }
  ::close(go_r.fd), go_r.fd = -1;
  ::close(er_w.fd), er_w.fd = -1;
  auto reap = [&] {
    int status;
    while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
    }
  };
  if (cgroup) {
    try {
      cgroup->add(pid);
    } catch (...) {
      ::kill(pid, SIGKILL);
      reap();
      throw;
    }
  }
  const double start = now_seconds();
  if (::write(go_w.fd, "g", 1) != 1) {
    ::kill(pid, SIGKILL);
    reap();
    throw Error("memory cap: cannot start the child");
  }
  ::close(go_w.fd), go_w.fd = -1;
  int exec_errno = 0;
  ssize_t n;
  do n = ::read(er_r.fd, &exec_errno, sizeof exec_errno);
  while (n < 0 && errno == EINTR);
  if (n == ssize_t(sizeof exec_errno)) {
    reap();
    throw Error("memory cap: cannot run " + what + ": " + std::strerror(exec_errno));
  }

  // Wait for the exit without reaping, so /proc/<pid>/io still describes the child.
  uint64_t sampled_peak = 0;
  const bool sample = cgroup && !cgroup->has_peak();
  for (;;) {
    siginfo_t info;
    std::memset(&info, 0, sizeof info);
    const int r = ::waitid(P_PID, id_t(pid), &info, WEXITED | WNOWAIT | (sample ? WNOHANG : 0));
    if (r < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if (info.si_pid == pid || !cgroup) break;
    sampled_peak = std::max(sampled_peak, cgroup->current());
    std::this_thread::sleep_for(std::chrono::duration<double>(options.poll_seconds));
  }
  const ChildIo io = read_child_io(pid);
  int status = 0;
  struct rusage usage;
  std::memset(&usage, 0, sizeof usage);
  while (::wait4(pid, &status, 0, &usage) < 0 && errno == EINTR) {
  }
  result.seconds = now_seconds() - start;
  result.rchar = io.rchar;
  result.wchar = io.wchar;
  result.read_bytes = io.read_bytes;
  result.write_bytes = io.write_bytes;
  result.peak_resident_bytes = uint64_t(usage.ru_maxrss) * 1024;
  result.exited = WIFEXITED(status);
  result.exit_code = result.exited ? WEXITSTATUS(status) : -1;
  result.signal = WIFSIGNALED(status) ? WTERMSIG(status) : 0;
  if (cgroup) {
    result.peak_sampled = sample;
    result.peak_bytes = sample ? std::max(sampled_peak, cgroup->current()) : cgroup->peak();
    result.oom_killed = cgroup->oom_kills() > 0;
    result.limit_hits = cgroup->limit_hits();
    cgroup->destroy();
  }
  return result;
}

}  // namespace

nlohmann::json MemoryCapResult::to_json() const {
  nlohmann::json j = {{"capped", capped}, {"cgroup", cgroup}, {"limit_bytes", limit_bytes},
                      {"peak_bytes", peak_bytes}, {"peak_sampled", peak_sampled},
                      {"peak_resident_bytes", peak_resident_bytes}, {"oom_killed", oom_killed},
                      {"limit_hits", limit_hits}, {"exited", exited}, {"exit_code", exit_code},
                      {"signal", signal}, {"seconds", seconds}, {"rchar", rchar}, {"wchar", wchar},
                      {"read_bytes", read_bytes}, {"write_bytes", write_bytes}};
  if (!capped) j["why_uncapped"] = why_uncapped;
  return j;
}

uint64_t available_memory_bytes() {
  const long pages = ::sysconf(_SC_PHYS_PAGES), page = ::sysconf(_SC_PAGESIZE);
  uint64_t limit = pages > 0 && page > 0 ? uint64_t(pages) * uint64_t(page) : (4ull << 30);
  for (const Mount& m : cgroup_mounts()) {
    const bool v2 = m.type == "cgroup2";
    if (!v2 && !has_token(m.super_options, "memory", ',')) continue;
    const auto own = own_cgroup(v2 ? "" : "memory");
    if (!own) continue;
    auto dir = cgroup_directory(m, *own);
    // Walk up to the mount point: the tightest limit on the way binds ("max" and the v1
    // "unlimited" value read as no number, or as a number beyond RAM).
    for (fs::path d = dir ? fs::path(*dir) : fs::path(); !d.empty(); d = d.parent_path()) {
      if (const auto v = read_number((d / (v2 ? "memory.max" : "memory.limit_in_bytes")).string())) limit = std::min(limit, *v);
      if (d == fs::path(m.point) || d == d.parent_path()) break;
    }
  }
  return limit;
}

bool memory_cap_available(std::string* why) {
  const auto h = find_hierarchy(why);
  if (!h) return false;
  try {
    Cgroup probe(*h, 64ull << 20);
  } catch (const Error& e) {
    if (why) *why = e.what();
    return false;
  }
  return true;
}

MemoryCapResult run_with_memory_cap(const std::vector<std::string>& argv, const MemoryCapOptions& options) {
  if (argv.empty()) throw Error("memory cap: no program to run", 2);
  // Built before the fork: the child only calls execv.
  std::vector<char*> pointers;
  for (const std::string& a : argv) pointers.push_back(const_cast<char*>(a.c_str()));
  pointers.push_back(nullptr);
  return run_child(
      [&](const ChildSetup& s) {
        child_prepare(s);
        ::execv(pointers[0], pointers.data());
        const int e = errno;
        if (::write(s.error_write, &e, sizeof e) < 0) {
        }
        ::_exit(127);
      },
      options, argv[0]);
}

MemoryCapResult run_with_memory_cap(const std::function<int()>& child, const MemoryCapOptions& options) {
  return run_child(
      [&](const ChildSetup& s) {
        child_prepare(s);
        ::close(s.error_write);
        int code = 1;
        try {
          code = child();
        } catch (const std::bad_alloc&) {
          code = 3;
        } catch (...) {
          code = 1;
        }
        std::fflush(nullptr);
        ::_exit(code);
      },
      options, "the child function");
}

void drop_page_cache(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return;
  ::fdatasync(fd);
  ::posix_fadvise(fd, 0, 0, POSIX_FADV_DONTNEED);
  ::close(fd);
}

}  // namespace matryoshka
