// Temporary-name-and-rename output. A global registry lets a signal handler unlink the
// temporaries of an interrupted run.
#include "core/output_file.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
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

OutputFile::OutputFile(const std::string& target_path) : target_(target_path) {
  namespace fs = std::filesystem;
  const fs::path target(target_path);
  if (target.filename().empty()) fail(target_path, "output path names a directory");
  const fs::path directory = target.has_parent_path() ? target.parent_path() : fs::path(".");
  std::error_code ec;
  if (!fs::is_directory(directory, ec)) fail(target_path, "output directory does not exist");
  std::string name = ".";  // built by appending: GCC 12 warns (-Wrestrict) on "." + string
  name += target.filename().string();
  name += ".tmp.XXXXXX";
  std::string pattern = (directory / name).string();
  std::vector<char> buffer(pattern.begin(), pattern.end());
  buffer.push_back(0);
  fd_ = ::mkstemp(buffer.data());
  if (fd_ < 0) fail(target_path, std::string("cannot create temporary file: ") + std::strerror(errno));
  temporary_ = buffer.data();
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
  if (::rename(temporary_.c_str(), target_.c_str()) != 0)
    fail(target_, std::string("cannot rename temporary into place: ") + std::strerror(errno));
  committed_ = true;
  unregister_temporary(slot_);
  slot_ = -1;
  namespace fs = std::filesystem;
  const fs::path target(target_);
  const std::string directory =
      target.has_parent_path() ? target.parent_path().string() : std::string(".");
  const int dir_fd = ::open(directory.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dir_fd >= 0) {
    ::fsync(dir_fd);
    ::close(dir_fd);
  }
}

}  // namespace matryoshka
