// statvfs of the output's directory.
#include "core/disk_space.h"

#include <sys/statvfs.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>

#include "core/error.h"

namespace matryoshka {

uint64_t free_disk_bytes(const std::string& path) {
  if (const char* forced = std::getenv("MATRYOSHKA_FREE_DISK_BYTES")) return std::strtoull(forced, nullptr, 10);
  const std::filesystem::path p(path);
  std::string directory = p.has_parent_path() ? p.parent_path().string() : std::string(".");
  if (std::filesystem::is_directory(p)) directory = path;
  struct statvfs s;
  if (::statvfs(directory.c_str(), &s) != 0) return UINT64_MAX;
  uint64_t bytes = 0;
  if (__builtin_mul_overflow(uint64_t(s.f_bavail), uint64_t(s.f_frsize), &bytes)) return UINT64_MAX;
  return bytes;
}

std::string human_bytes(uint64_t bytes) {
  const char* units[] = {"bytes", "KB", "MB", "GB", "TB", "PB", "EB"};
  double v = double(bytes);
  int u = 0;
  while (v >= 1000 && u < 6) v /= 1000, ++u;
  char buffer[64];
  if (u == 0) std::snprintf(buffer, sizeof buffer, "%llu bytes", static_cast<unsigned long long>(bytes));
  else std::snprintf(buffer, sizeof buffer, "%.1f %s", v, units[u]);
  return buffer;
}

void require_disk_space(const std::string& path, uint64_t bytes, const std::string& what, const std::string& hint) {
  const uint64_t free = free_disk_bytes(path);
  if (bytes <= free) return;
  throw Error(path + ": " + what + " needs " + std::to_string(bytes) + " bytes (" + human_bytes(bytes) + ") but the file system has " +
              std::to_string(free) + " bytes (" + human_bytes(free) + ") free" + (hint.empty() ? "" : "; " + hint));
}

}  // namespace matryoshka
