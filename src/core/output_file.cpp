// Unnamed (O_TMPFILE) or pid-named temporary output, named and renamed into place on commit. A
// global registry lets a signal handler unlink the named temporaries of an interrupted run.
#include "core/output_file.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <dirent.h>

#include <atomic>
#include <random>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <vector>

#include "core/error.h"

namespace matryoshka {
namespace {

// Fixed-size table of C strings so the signal handler never allocates or locks.
constexpr int kMaxTemporaries = 64;
char g_temporaries[kMaxTemporaries][4096];
std::atomic<bool> g_used[kMaxTemporaries];
std::mutex g_register_mutex;

int register_temporary(const std::string& path) {
  std::lock_guard<std::mutex> lock(g_register_mutex);
  for (int i = 0; i < kMaxTemporaries; ++i) {
    if (!g_used[i].load()) {
      std::strncpy(g_temporaries[i], path.c_str(), sizeof(g_temporaries[i]) - 1);
      g_temporaries[i][sizeof(g_temporaries[i]) - 1] = 0;
      g_used[i].store(true);
      return i;
    }
  }
  return -1;
}

void unregister_temporary(int slot) {
  if (slot >= 0) g_used[slot].store(false);
}

thread_local int t_unused = 0;
std::atomic<bool> g_force_named{false};

// ".NAME.tmp.PID.XXXXXX" -> PID, or 0 when the name is not one of ours.
long owner_pid(const char* name) {
  const size_t length = std::strlen(name);
  if (name[0] != '.' || length < 20) return 0;
  const std::string n(name);
  const size_t suffix = length - 7;  // ".XXXXXX"
  if (n[suffix] != '.') return 0;
  const size_t tmp = n.rfind(".tmp.", suffix - 1);
  if (tmp == std::string::npos || tmp == 0) return 0;
  const std::string digits = n.substr(tmp + 5, suffix - tmp - 5);
  if (digits.empty() || digits.size() > 10 || digits.find_first_not_of("0123456789") != std::string::npos) return 0;
  return std::stol(digits);
}

std::string directory_of(const std::string& path) {
  const std::filesystem::path p(path);
  return p.has_parent_path() ? p.parent_path().string() : std::string(".");
}

// "DIR/.NAME.tmp.PID." + 6 random characters, not existing yet (the caller creates it exclusively).
std::string pid_tagged_name(const std::string& target) {
  namespace fs = std::filesystem;
  static const char alphabet[] = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789";
  thread_local std::mt19937_64 random(std::random_device{}() ^ uint64_t(::getpid()) << 32);
  std::string name = ".";  // built by appending: GCC 12 warns (-Wrestrict) on "." + string
  name += fs::path(target).filename().string();
  name += ".tmp.";
  name += std::to_string(::getpid());
  name += '.';
  for (int i = 0; i < 6; ++i) name += alphabet[random() % (sizeof(alphabet) - 1)];
  return (fs::path(directory_of(target)) / name).string();
}

void on_interrupt(int signal_number) {
  for (int i = 0; i < kMaxTemporaries; ++i)
    if (g_used[i].load()) ::unlink(g_temporaries[i]);
  const char message[] = "\ninterrupted: temporary output removed\n";
  t_unused = static_cast<int>(::write(2, message, sizeof(message) - 1));
  ::_exit(128 + signal_number);
}

}  // namespace

void install_interrupt_cleanup() {
  struct sigaction action;
  std::memset(&action, 0, sizeof(action));
  action.sa_handler = on_interrupt;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);
  sigaction(SIGHUP, &action, nullptr);
}

void set_output_file_force_named(bool force) { g_force_named.store(force); }

int sweep_stale_temporaries(const std::string& directory) {
  DIR* d = ::opendir(directory.c_str());
  if (!d) return 0;
  int removed = 0;
  const long self = ::getpid();
  while (const dirent* e = ::readdir(d)) {
    const long pid = owner_pid(e->d_name);
    if (pid <= 0 || pid == self) continue;
    // ESRCH: no such process. EPERM means it exists (another user's): leave it.
    if (::kill(pid_t(pid), 0) == 0 || errno != ESRCH) continue;
    if (::unlinkat(::dirfd(d), e->d_name, 0) == 0) ++removed;
  }
  ::closedir(d);
  return removed;
}

OutputFile::OutputFile(const std::string& target_path) : target_(target_path) {
  namespace fs = std::filesystem;
  const fs::path target(target_path);
  if (target.filename().empty()) fail(target_path, "output path names a directory");
  const std::string directory = directory_of(target_path);
  std::error_code ec;
  if (!fs::is_directory(directory, ec)) fail(target_path, "output directory does not exist");
  sweep_stale_temporaries(directory);
  // O_TMPFILE needs file-system support (ext4, xfs, btrfs, tmpfs; not NFS or FUSE) and /proc to
  // name the file later; anything else takes the pid-named path.
  if (!g_force_named.load() && ::access("/proc/self/fd", X_OK) == 0) {
    fd_ = ::open(directory.c_str(), O_TMPFILE | O_RDWR | O_CLOEXEC, 0644);
    if (fd_ >= 0) {
      anonymous_ = true;
      ::fchmod(fd_, 0644);
      return;
    }
  }
  for (int attempt = 0; attempt < 100 && fd_ < 0; ++attempt) {
    temporary_ = pid_tagged_name(target_path);
    fd_ = ::open(temporary_.c_str(), O_CREAT | O_EXCL | O_RDWR | O_CLOEXEC, 0644);
    if (fd_ < 0 && errno != EEXIST) break;
  }
  if (fd_ < 0) fail(target_path, std::string("cannot create temporary file: ") + std::strerror(errno));
  ::fchmod(fd_, 0644);
  slot_ = register_temporary(temporary_);
}

OutputFile::~OutputFile() {
  if (fd_ >= 0) ::close(fd_);
  if (!committed_ && !temporary_.empty()) ::unlink(temporary_.c_str());
  unregister_temporary(slot_);
}

void OutputFile::write_at(uint64_t offset, const void* data, uint64_t size) {
  const auto* p = static_cast<const uint8_t*>(data);
  while (size > 0) {
    const ssize_t n = ::pwrite(fd_, p, size > (1ull << 30) ? (1ull << 30) : size,
                               static_cast<off_t>(offset));
    if (n < 0) {
      if (errno == EINTR) continue;
      fail(target_, std::string("write failed: ") + std::strerror(errno));
    }
    p += n;
    offset += static_cast<uint64_t>(n);
    size -= static_cast<uint64_t>(n);
    bytes_written_ += static_cast<uint64_t>(n);
    if (offset > size_) size_ = offset;
  }
}

void OutputFile::read_at(uint64_t offset, void* data, uint64_t size) const {
  auto* p = static_cast<uint8_t*>(data);
  while (size > 0) {
    const ssize_t n = ::pread(fd_, p, size, static_cast<off_t>(offset));
    if (n <= 0) {
      if (n < 0 && errno == EINTR) continue;
      fail(target_, "read-back of temporary output failed");
    }
    p += n;
    offset += static_cast<uint64_t>(n);
    size -= static_cast<uint64_t>(n);
  }
}

uint64_t OutputFile::append(const void* data, uint64_t size) {
  const uint64_t offset = size_;
  write_at(offset, data, size);
  return offset;
}

void OutputFile::pad_to(uint64_t alignment) {
  const uint64_t remainder = size_ % alignment;
  if (remainder == 0) return;
  std::vector<uint8_t> zeros(alignment - remainder, 0);
  append(zeros.data(), zeros.size());
}

void OutputFile::resize(uint64_t size) {
  if (::ftruncate(fd_, static_cast<off_t>(size)) != 0)
    fail(target_, std::string("cannot resize: ") + std::strerror(errno));
  size_ = size;
}

void OutputFile::commit() {
  if (::fsync(fd_) != 0) fail(target_, std::string("fsync failed: ") + std::strerror(errno));
  if (anonymous_) {
    // linkat cannot replace an existing file: give the inode a pid-tagged name, then rename that
    // over the target. A kill between the two leaves a name the next run's sweep removes.
    const std::string proc = "/proc/self/fd/" + std::to_string(fd_);
    for (int attempt = 0; attempt < 100; ++attempt) {
      temporary_ = pid_tagged_name(target_);
      slot_ = register_temporary(temporary_);
      if (::linkat(AT_FDCWD, proc.c_str(), AT_FDCWD, temporary_.c_str(), AT_SYMLINK_FOLLOW) == 0) break;
      const int error = errno;
      unregister_temporary(slot_);
      slot_ = -1;
      temporary_.clear();
      if (error != EEXIST) fail(target_, std::string("cannot name the temporary output: ") + std::strerror(error));
    }
    if (temporary_.empty()) fail(target_, "cannot name the temporary output: no free name");
  }
  if (::rename(temporary_.c_str(), target_.c_str()) != 0)
    fail(target_, std::string("cannot rename temporary into place: ") + std::strerror(errno));
  committed_ = true;
  unregister_temporary(slot_);
  slot_ = -1;
  const std::string directory = directory_of(target_);
  const int dir_fd = ::open(directory.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dir_fd >= 0) {
    ::fsync(dir_fd);
    ::close(dir_fd);
  }
}

}  // namespace matryoshka
