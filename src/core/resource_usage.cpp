// Reads /proc/self/io; on systems without it the I/O counters stay zero.
#include "core/resource_usage.h"

#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstring>

namespace matryoshka {

ResourceUsage current_resource_usage() {
  ResourceUsage usage;
  struct rusage ru;
  if (getrusage(RUSAGE_SELF, &ru) == 0) usage.peak_resident_bytes = uint64_t(ru.ru_maxrss) * 1024;
  if (FILE* f = std::fopen("/proc/self/io", "r")) {
    char key[64];
    unsigned long long value;
    while (std::fscanf(f, "%63[^:]: %llu\n", key, &value) == 2) {
      if (!std::strcmp(key, "rchar")) usage.bytes_read = value;
      else if (!std::strcmp(key, "wchar")) usage.bytes_written = value;
      else if (!std::strcmp(key, "read_bytes")) usage.storage_bytes_read = value;
    }
    std::fclose(f);
  }
  return usage;
}

uint64_t major_page_faults() {
  struct rusage ru;
  return getrusage(RUSAGE_SELF, &ru) == 0 ? uint64_t(ru.ru_majflt) : 0;
}

double now_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace matryoshka
