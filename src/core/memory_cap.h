// Running a child process inside a memory cgroup, so its heap and the page cache it pulls in are
// capped together, the way a machine with that much RAM would cap them: the tool for checking
// that an out-of-core step really runs in bounded memory.
//
// cgroup v2 (a child of this process's cgroup with memory.max, and memory.swap.max = 0 when
// present) is used when the memory controller is available there; otherwise cgroup v1 (a child
// of this process's memory cgroup with memory.limit_in_bytes, and memory.memsw.limit_in_bytes
// when present and swap is configured). The cgroup is always removed afterwards, and stale ones left by killed runs
// (named after a pid that no longer exists) are removed the next time one is made.
#pragma once
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace matryoshka {

// True when a memory cgroup can be made here; otherwise false with the reason in `why`.
bool memory_cap_available(std::string* why = nullptr);

struct MemoryCapOptions {
  // The cap on memory.current / memory.usage_in_bytes (anonymous memory and page cache).
  // 0: no limit, but the child still runs in its own cgroup (when one can be made) so its peak
  // is measured the same way.
  uint64_t limit_bytes = 0;
  // Without a cgroup: throw (false) or run the child uncapped and say so in the result (true).
  bool allow_uncapped = false;
  std::string stdout_path, stderr_path;  // redirect the child's output here ("": inherited)
  double poll_seconds = 0.005;           // sampling of memory.current when no peak file exists
};

struct MemoryCapResult {
  bool capped = false;        // ran inside a cgroup with the limit (or unlimited, when limit_bytes = 0)
  std::string cgroup;         // "v1" or "v2", "" when none could be made
  std::string why_uncapped;   // why no cgroup, when capped is false
  uint64_t limit_bytes = 0;
  uint64_t peak_bytes = 0;    // cgroup peak (v2 memory.peak or sampled memory.current; v1 max_usage_in_bytes)
  bool peak_sampled = false;  // peak_bytes came from polling (may miss short spikes)
  uint64_t peak_resident_bytes = 0;  // the child's ru_maxrss (anonymous and mapped pages it touched)
  bool oom_killed = false;    // the cgroup's OOM killer fired (memory.events / memory.oom_control oom_kill)
  uint64_t limit_hits = 0;    // v1 memory.failcnt (+ memsw), v2 memory.events max; 0 where not tracked
  bool exited = false;        // normal exit (else killed by `signal`)
  int exit_code = -1;
  int signal = 0;
  double seconds = 0;         // wall time from exec to exit
  // /proc/<pid>/io of the child just before it was reaped.
  uint64_t rchar = 0, wchar = 0, read_bytes = 0, write_bytes = 0;
  bool succeeded() const { return exited && exit_code == 0; }
  nlohmann::json to_json() const;
};

// Runs argv[0] (a path; not searched in PATH) with `argv` inside a fresh memory cgroup.
// Throws Error when the cgroup cannot be made (unless allow_uncapped) or the program cannot be run.
MemoryCapResult run_with_memory_cap(const std::vector<std::string>& argv, const MemoryCapOptions& options);
// Runs `child` in a forked child inside the cgroup; its return value is the exit code (an
// exception exits 1, std::bad_alloc exits 3). The child is a fork of a possibly multithreaded
// process: keep it to plain computation and allocation.
MemoryCapResult run_with_memory_cap(const std::function<int()>& child, const MemoryCapOptions& options);

// The memory this process may use: physical RAM, or less when the process sits in a memory cgroup
// with a limit (its own or an ancestor's, v1 or v2). Defaults (tree budgets, brick caches) are
// fractions of this, so a run inside a cap sizes itself to the cap instead of to the machine.
uint64_t available_memory_bytes();

// Drops the page cache held for `path` (after writing back its dirty pages), so the next reader
// charges its reads to its own cgroup instead of finding them cached. Errors are ignored.
void drop_page_cache(const std::string& path);

}  // namespace matryoshka
