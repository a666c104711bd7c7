// Room for large buffers in transparent huge pages. First touching memory in 4 KiB pages costs a
// page fault each, which on a virtual machine is tens of microseconds (measured here: 8 MB in
// 55 ms, against 1-13 ms in 2 MiB pages); a frame's buffers are megabytes, so the first frame
// paid that many times over. Asking before the first touch is a hint: where the kernel gives no
// huge pages nothing changes but speed.
#pragma once
#include <sys/mman.h>

#include <cstdint>
#include <vector>

namespace matryoshka {

// Reserves room for n values in v (at least its capacity stays n), over huge pages when the
// buffer is large. The spare 2 MiB lets the aligned range cover the whole buffer.
template <typename T, typename Allocator>
void reserve_in_huge_pages(std::vector<T, Allocator>& v, uint64_t n) {
  constexpr uint64_t kHuge = uint64_t(2) << 20;
  if (v.capacity() >= n) return;
  if (n * sizeof(T) < 2 * kHuge) {
    v.reserve(n);
    return;
  }
  v.reserve(n + kHuge / sizeof(T));
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(v.data()) + kHuge - 1) & ~uintptr_t(kHuge - 1);
  const uintptr_t end = reinterpret_cast<uintptr_t>(v.data() + v.capacity()) & ~uintptr_t(kHuge - 1);
  if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
}

}  // namespace matryoshka
