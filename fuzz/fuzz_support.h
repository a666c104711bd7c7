// Shared by the libFuzzer targets: fuzz input as a file (memfd, no disk), a private scratch
// directory, and "resealing" that recomputes the CRCs of volume and tree files after a mutation so
// the fuzzer gets past the checksums into the fields they protect.
#pragma once
#include <sys/mman.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>

#include "core/checksum.h"

extern "C" size_t LLVMFuzzerMutate(uint8_t* data, size_t size, size_t max_size);

namespace matryoshka::fuzz {

inline uint64_t get_u64(const uint8_t* p) {
  uint64_t v;
  std::memcpy(&v, p, 8);
  return v;
}
inline uint32_t get_u32(const uint8_t* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}
inline void put_u32(uint8_t* p, uint32_t v) { std::memcpy(p, &v, 4); }

// The input as a readable file at /proc/self/fd/N; closed (and gone) when the object dies.
class MemoryFile {
 public:
  MemoryFile(const uint8_t* data, size_t size) {
    fd_ = ::memfd_create("fuzz", 0);
    size_t done = 0;
    while (fd_ >= 0 && done < size) {
      const ssize_t n = ::write(fd_, data + done, size - done);
      if (n <= 0) break;
      done += size_t(n);
    }
    path_ = "/proc/self/fd/" + std::to_string(fd_);
  }
  ~MemoryFile() {
    if (fd_ >= 0) ::close(fd_);
  }
  const std::string& path() const { return path_; }

 private:
  int fd_ = -1;
  std::string path_;
};

// A per-process scratch directory for outputs and fixed inputs.
inline const std::string& scratch_directory() {
  static const std::string dir = [] {
    std::string d = (std::filesystem::temp_directory_path() / ("matryoshka-fuzz-" + std::to_string(::getpid()))).string();
    std::filesystem::create_directories(d);
    // Outputs a fuzzed header asks for are refused past 64 MiB (core/disk_space.h reads this).
    ::setenv("MATRYOSHKA_FREE_DISK_BYTES", "67108864", 1);
    // The data file the NRRD and Voreen seeds name ("data.raw", beside the fuzzed header).
    if (FILE* f = std::fopen((d + "/data.raw").c_str(), "wb")) {
      for (int i = 0; i < 8192; ++i) std::fputc((i * 37) & 0xff, f);
      std::fclose(f);
    }
    return d;
  }();
  return dir;
}

// Volume file: brick CRCs of every entry whose range lies in the file, then the table CRC, then
// the header CRC (formats/volume.md, Checksums).
inline void reseal_volume(uint8_t* d, size_t n) {
  if (n < 256) return;
  const uint64_t table = get_u64(d + 128), table_bytes = get_u64(d + 136);
  if (table <= n && table_bytes <= n - table) {
    for (uint64_t at = table; at + 48 <= table + table_bytes; at += 48) {
      const uint64_t offset = get_u64(d + at), stored = get_u64(d + at + 8);
      if (offset <= n && stored <= n - offset) put_u32(d + at + 36, crc32(d + offset, stored));
    }
    put_u32(d + 144, crc32(d + table, table_bytes));
  }
  put_u32(d + 252, crc32(d, 252));
}

// Tree file: chunk CRCs of sections 4..7 into section 3, section CRCs 0..3, header CRC
// (formats/tree.md, Checksums).
inline void reseal_tree(uint8_t* d, size_t n) {
  if (n < 512) return;
  auto section = [&](int s, uint64_t& offset, uint64_t& bytes) {
    offset = get_u64(d + 144 + 24 * s);
    bytes = get_u64(d + 144 + 24 * s + 8);
    return offset <= n && bytes <= n - offset;
  };
  const uint32_t chunk = get_u32(d + 44);
  uint64_t crc_offset = 0, crc_bytes = 0;
  if (chunk >= 4096 && (chunk & (chunk - 1)) == 0 && section(3, crc_offset, crc_bytes)) {
    uint64_t k = 0;
    for (int s = 4; s < 8; ++s) {
      uint64_t offset = 0, bytes = 0;
      if (!section(s, offset, bytes)) break;
      for (uint64_t c = 0; c < bytes; c += chunk, ++k) {
        if (4 * k + 4 > crc_bytes) break;
        put_u32(d + crc_offset + 4 * k, crc32(d + offset + c, std::min<uint64_t>(chunk, bytes - c)));
      }
    }
  }
  for (int s = 0; s < 4; ++s) {
    uint64_t offset = 0, bytes = 0;
    if (section(s, offset, bytes)) put_u32(d + 144 + 24 * s + 16, crc32(d + offset, bytes));
  }
  put_u32(d + 508, crc32(d, 508));
}

// Mutate, then (most of the time) reseal: a few unsealed mutants keep the CRC checks covered.
template <typename Reseal>
size_t mutate_and_reseal(uint8_t* data, size_t size, size_t max_size, unsigned int seed, Reseal reseal) {
  size = LLVMFuzzerMutate(data, size, max_size);
  if (seed % 16 != 0) reseal(data, size);
  return size;
}

}  // namespace matryoshka::fuzz
