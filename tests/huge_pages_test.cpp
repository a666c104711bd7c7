// Room reserved for a frame's buffers is mapped when it is reserved: writing all of it later takes
// no page faults, where room reserved the plain way faults at the first touch of each page.
#include "core/huge_pages.h"

#include <gtest/gtest.h>
#include <sys/resource.h>

#include <cstdint>
#include <vector>

#include "core/uninitialised_allocator.h"

namespace matryoshka {
namespace {

uint64_t minor_page_faults() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return uint64_t(u.ru_minflt);
}

// Faults taken while filling v's whole capacity (v's values are not initialised by resize).
template <typename Vector>
uint64_t faults_filling(Vector& v) {
  const uint64_t before = minor_page_faults();
  v.resize(v.capacity());
  for (size_t k = 0; k < v.size(); k += 512) v[k] = uint64_t(k);  // a write in every 4 KiB page
  return minor_page_faults() - before;
}

TEST(HugePages, ReservedRoomTakesNoPageFaultsWhenFirstWritten) {
  // Two sizes: under 4 MiB (4 KiB pages) and over (huge pages where the kernel gives them).
  for (const uint64_t values : {uint64_t(3) << 17, uint64_t(3) << 20}) {
    UninitialisedVector<uint64_t> plain;
    plain.reserve(values);
    const uint64_t pages = values * sizeof(uint64_t) / 4096;
    const uint64_t plain_faults = faults_filling(plain);
    UninitialisedVector<uint64_t> reserved;
    reserve_in_huge_pages(reserved, values);
    ASSERT_GE(reserved.capacity(), values);
    const uint64_t faults = faults_filling(reserved);
    // Where even the plain reservation hardly faults (transparent huge pages for every mapping),
    // there is nothing to tell apart; this machine's default (madvise) faults at every page.
    if (plain_faults < pages / 4) {
      std::printf("plain reservation of %llu pages: %llu faults; nothing to compare\n", (unsigned long long)pages,
                  (unsigned long long)plain_faults);
      continue;
    }
    // None in a plain build; under AddressSanitizer the writes' first reads of shadow pages
    // fault in both (one shadow page per 8 of the buffer's), so the bound is relative.
    EXPECT_LE(faults, plain_faults / 4) << pages << " pages; the plain reservation took " << plain_faults;
  }
}

}  // namespace
}  // namespace matryoshka
