// Free space on the file system of an output, checked before a large write starts, so a hostile
// or mistaken size is refused up front instead of filling the disk.
#pragma once
#include <cstdint>
#include <string>

namespace matryoshka {

// Bytes an unprivileged process may still write on the file system holding `path` (a file that
// need not exist yet: its directory is asked). UINT64_MAX when statvfs cannot tell.
uint64_t free_disk_bytes(const std::string& path);

// Throws Error (exit 1) naming `path`, both numbers and `hint` when `bytes` do not fit.
// MATRYOSHKA_FREE_DISK_BYTES overrides the free space (tests simulate a small disk with it).
void require_disk_space(const std::string& path, uint64_t bytes, const std::string& what, const std::string& hint = "");

// "158.0 GB" style, for messages.
std::string human_bytes(uint64_t bytes);

}  // namespace matryoshka
