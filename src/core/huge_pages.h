// Room for large buffers in transparent huge pages. First touching memory in 4 KiB pages costs a
// page fault each, which on a virtual machine is tens of microseconds (measured here: 8 MB in
// 55 ms, against 1-13 ms in 2 MiB pages); a frame's buffers are megabytes, so the first frame
// paid that many times over. Asking before the first touch is a hint: where the kernel gives no
// huge pages nothing changes but speed.
#pragma once
#include <sys/mman.h>
#include <unistd.h>

#include <cstdint>
#include <vector>

namespace matryoshka {

// Reserves room for n values in v (at least its capacity stays n), over huge pages when the
// buffer is large. The spare 2 MiB lets the aligned range cover the whole buffer.
// Maps the pages under [p, p + bytes) now, writable, in one system call (MADV_POPULATE_WRITE,
// Linux 5.14), instead of a page fault at the first touch of each. The contents are unchanged. A
// hint as well: where the kernel refuses, first touches fault as before.
inline void populate_for_writing(const void* p, uint64_t bytes) {
#ifdef MADV_POPULATE_WRITE
  const uintptr_t page = uintptr_t(::sysconf(_SC_PAGESIZE));
  const uintptr_t begin = reinterpret_cast<uintptr_t>(p) & ~(page - 1);
  const uintptr_t end = (reinterpret_cast<uintptr_t>(p) + bytes + page - 1) & ~(page - 1);
  if (bytes > 0 && end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_POPULATE_WRITE);
#else
  (void)p, (void)bytes;
#endif
}

// Reserves room for n values in v (at least its capacity stays n), over huge pages when the
// buffer is large. The spare 2 MiB lets the aligned range cover the whole buffer. The whole
// capacity is mapped at once (populate_for_writing): a frame's buffers are filled to different
// depths from frame to frame (chunks of another size, another isovalue's cells), and each page a
// frame touched first cost it a fault there (aneurism: 300-500 faults, 2.5-3 ms, in the first
// frame after a query to a larger surface).
template <typename T, typename Allocator>
void reserve_in_huge_pages(std::vector<T, Allocator>& v, uint64_t n) {
  constexpr uint64_t kHuge = uint64_t(2) << 20;
  if (v.capacity() >= n) return;
  if (n * sizeof(T) < 2 * kHuge) {
    v.reserve(n);
    populate_for_writing(v.data(), v.capacity() * sizeof(T));
    return;
  }
  v.reserve(n + kHuge / sizeof(T));
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(v.data()) + kHuge - 1) & ~uintptr_t(kHuge - 1);
  const uintptr_t end = reinterpret_cast<uintptr_t>(v.data() + v.capacity()) & ~uintptr_t(kHuge - 1);
  if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
  populate_for_writing(v.data(), v.capacity() * sizeof(T));
}

}  // namespace matryoshka
