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

// Wall-clock seconds since an arbitrary epoch (steady clock).
double now_seconds();

}  // namespace matryoshka
