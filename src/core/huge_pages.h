// Room for large buffers in transparent huge pages, and the pages of smaller ones mapped ahead of
// their first write. First touching memory in 4 KiB pages costs a page fault each, which on a
// virtual machine is tens of microseconds (measured here: 8 MB in 55 ms, against 1-13 ms in 2 MiB
// pages); a frame's buffers are megabytes, so the first frame paid that many times over. Asking
// before the first touch is a hint: where the kernel gives no huge pages nothing changes but speed.
#pragma once
#include <sys/mman.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace matryoshka {

constexpr uint64_t kHugePage = uint64_t(2) << 20;
constexpr uint64_t kHugePageBuffer = 2 * kHugePage;  // the smallest buffer given huge pages

// Reserves room for n values in v (at least its capacity stays n), over huge pages when the
// buffer is large. The spare 2 MiB lets the aligned range cover the whole buffer.
template <typename T, typename Allocator>
void reserve_in_huge_pages(std::vector<T, Allocator>& v, uint64_t n) {
  if (v.capacity() >= n) return;
  if (n * sizeof(T) < kHugePageBuffer) {
    v.reserve(n);
    return;
  }
  v.reserve(n + kHugePage / sizeof(T));
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(v.data()) + kHugePage - 1) & ~uintptr_t(kHugePage - 1);
  const uintptr_t end = reinterpret_cast<uintptr_t>(v.data() + v.capacity()) & ~uintptr_t(kHugePage - 1);
  if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
}

// How much of a buffer's storage fault_in_ahead() has had mapped: its first `bytes` from `data`,
// storage of `capacity` bytes (both tell new storage from the old: a buffer reallocated twice
// between two calls may be back at an address it had).
struct MappedRoom {
  const void* data = nullptr;
  uint64_t capacity = 0;
  uint64_t bytes = 0;
};

// Has the pages of [data, data + bytes) mapped writable before they are first written, in one
// system call (MADV_POPULATE_WRITE) where a first write would take a page fault each: 6 MB in
// 0.7 ms here, against 12 ms of faults. Only the part past what `room` says is mapped already
// (all of it when the storage moved; a caller that frees a buffer and allocates it again resets
// the room, since the new storage may have the old address), so a buffer written a little
// further each frame costs nothing the next time. Callers ask for what they are about to write
// (or, for a list whose length is known only as it is written, about as far as it goes), so the
// memory is about what the writes would take anyway. Where the kernel has no
// MADV_POPULATE_WRITE (before Linux 5.14) the writes take their faults as before. A buffer of
// the size reserve_in_huge_pages gives huge pages (kHugePageBuffer or more) is left to its
// faults, one per 2 MiB where it has them: mapping a 1024^2 frame's 24 MB ahead made the first
// frame slower (20.7 against 17.6 ms), not faster.
inline void fault_in_ahead(const void* data, uint64_t capacity, uint64_t bytes, MappedRoom& room) {
  if (data != room.data || capacity != room.capacity) room = {data, capacity, 0};
  bytes = std::min(bytes, capacity);
  if (bytes <= room.bytes) return;
  constexpr uintptr_t kPage = 4096;
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(data) + room.bytes) & ~(kPage - 1);
  const uintptr_t end = reinterpret_cast<uintptr_t>(data) + bytes;
  room.bytes = bytes;
#if defined(MADV_POPULATE_WRITE)
  ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_POPULATE_WRITE);  // a hint: failure changes nothing
#else
  (void)begin, (void)end;
#endif
}
template <typename T, typename Allocator>
void fault_in_ahead(const std::vector<T, Allocator>& v, uint64_t n, MappedRoom& room) {
  const uint64_t capacity = uint64_t(v.capacity()) * sizeof(T);
  if (capacity >= kHugePageBuffer) return;
  fault_in_ahead(v.data(), capacity, std::min<uint64_t>(n, v.capacity()) * sizeof(T), room);
}

}  // namespace matryoshka
