// Peak resident memory and bytes read/written by this process, for build and render reports.
#pragma once
#include <cstdint>

namespace matryoshka {

struct ResourceUsage {
  uint64_t peak_resident_bytes = 0;  // getrusage ru_maxrss
  uint64_t bytes_read = 0;           // /proc/self/io rchar (includes page-cache hits)
  uint64_t bytes_written = 0;        // /proc/self/io wchar
  uint64_t storage_bytes_read = 0;   // /proc/self/io read_bytes (reached the block device)
};

ResourceUsage current_resource_usage();
// Page faults that had to read from storage so far (getrusage ru_majflt): one system call, cheap
// enough to sample every frame, unlike current_resource_usage (which also reads /proc).
uint64_t major_page_faults();

// Wall-clock seconds since an arbitrary epoch (steady clock).
double now_seconds();

}  // namespace matryoshka
