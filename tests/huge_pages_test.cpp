// fault_in_ahead maps exactly the pages asked for, keeps what they hold, and does nothing twice;
// the renderer's first frame after an isovalue with more active cells takes no page faults on
// its buffers. Residency is read back from the kernel (mincore), not from our own bookkeeping.
#include <gtest/gtest.h>
#include <linux/perf_event.h>
#include <sys/mman.h>
#include <sys/syscall.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <vector>

#include "core/huge_pages.h"
#include "core/sanitizers.h"
#include "generate/procedural.h"
#include "render/render_session.h"
#include "test_support.h"
#include "tree/tree_build.h"

namespace matryoshka {
namespace {

constexpr uint64_t kPage = 4096;

// Whether this kernel maps pages ahead (Linux 5.14 and later); elsewhere fault_in_ahead is a
// hint that changes nothing, and these tests have nothing to check.
bool kernel_populates() {
#if defined(MADV_POPULATE_WRITE)
  void* p = ::mmap(nullptr, kPage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (p == MAP_FAILED) return false;
  const bool ok = ::madvise(p, kPage, MADV_POPULATE_WRITE) == 0;
  ::munmap(p, kPage);
  return ok;
#else
  return false;
#endif
}

// Resident pages of [p, p + pages * kPage), one flag each.
std::vector<bool> resident(const char* p, uint64_t pages) {
  std::vector<unsigned char> flags(pages);
  EXPECT_EQ(::mincore(const_cast<char*>(p), pages * kPage, flags.data()), 0);
  std::vector<bool> out(pages);
  for (uint64_t k = 0; k < pages; ++k) out[k] = flags[k] & 1;
  return out;
}

TEST(FaultInAhead, MapsThePagesAskedForAndKeepsTheirContents) {
  if (!kernel_populates()) GTEST_SKIP() << "this kernel has no MADV_POPULATE_WRITE";
  constexpr uint64_t pages = 64;
  char* p = static_cast<char*>(::mmap(nullptr, pages * kPage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0));
  ASSERT_NE(p, MAP_FAILED);
  ::madvise(p, pages * kPage, MADV_NOHUGEPAGE);
  for (uint64_t k = 0; k < 100; ++k) p[k] = char(k + 1);  // the first page, written
  EXPECT_TRUE(resident(p, pages)[0]);
  EXPECT_FALSE(resident(p, pages)[1]);

  const uint64_t storage = 44 * kPage;  // the buffer: pages 0..43 of the mapping
  MappedRoom room;
  fault_in_ahead(p, storage, 20 * kPage + 1, room);  // into page 20
  std::vector<bool> r = resident(p, pages);
  for (uint64_t k = 0; k < pages; ++k) EXPECT_EQ(r[k], k <= 20) << "page " << k;
  EXPECT_EQ(room.data, p);
  EXPECT_EQ(room.bytes, 20 * kPage + 1);
  for (uint64_t k = 0; k < 100; ++k) ASSERT_EQ(p[k], char(k + 1)) << "byte " << k << " kept";

  fault_in_ahead(p, storage, 5 * kPage, room);  // less than mapped: nothing to do, the room stays
  EXPECT_EQ(room.bytes, 20 * kPage + 1);
  fault_in_ahead(p, storage, 40 * kPage, room);  // further: pages 21..39 too
  r = resident(p, pages);
  for (uint64_t k = 0; k < pages; ++k) EXPECT_EQ(r[k], k < 40) << "page " << k;
  fault_in_ahead(p, storage, 60 * kPage, room);  // past the storage: no further than its end
  EXPECT_EQ(room.bytes, storage);
  r = resident(p, pages);
  for (uint64_t k = 0; k < pages; ++k) EXPECT_EQ(r[k], k < 44) << "page " << k;

  // Storage that moved starts over: its room says nothing about the new pages.
  fault_in_ahead(p + 48 * kPage, 8 * kPage, kPage, room);
  EXPECT_EQ(room.data, p + 48 * kPage);
  EXPECT_EQ(room.bytes, kPage);
  EXPECT_TRUE(resident(p, pages)[48]);
  EXPECT_FALSE(resident(p, pages)[49]);
  // So does storage at the same address with another capacity (a buffer reallocated twice).
  fault_in_ahead(p + 48 * kPage, 16 * kPage, 2 * kPage, room);
  EXPECT_EQ(room.capacity, 16 * kPage);
  EXPECT_EQ(room.bytes, 2 * kPage);
  EXPECT_TRUE(resident(p, pages)[49]);
  EXPECT_FALSE(resident(p, pages)[50]);
  ::munmap(p, pages * kPage);
}

TEST(FaultInAhead, LeavesBuffersInHugePagesToTheirFaults) {
  UninitialisedVector<uint8_t> big;
  reserve_in_huge_pages(big, kHugePageBuffer);
  MappedRoom room;
  fault_in_ahead(big, kHugePageBuffer, room);
  EXPECT_EQ(room.bytes, 0u);
  UninitialisedVector<uint8_t> small;
  small.reserve(kHugePageBuffer / 4);
  fault_in_ahead(small, kHugePageBuffer, room);  // no further than the capacity
  EXPECT_EQ(room.data, small.data());
  EXPECT_EQ(room.bytes, kHugePageBuffer / 4);
}

// Page faults the calling thread takes from now on, as the kernel's software event counts them:
// faults a write traps into, and not the pages a populating system call maps (which the thread's
// ru_minflt counts as well).
class ThreadPageFaults {
 public:
  ThreadPageFaults() {
    perf_event_attr attr{};
    attr.type = PERF_TYPE_SOFTWARE;
    attr.size = sizeof attr;
    attr.config = PERF_COUNT_SW_PAGE_FAULTS;
    attr.exclude_kernel = 1;  // the faults of user code's accesses (what perf_event_paranoid 2 allows)
    attr.exclude_hv = 1;
    fd_ = int(::syscall(SYS_perf_event_open, &attr, 0, -1, -1, 0));
  }
  ~ThreadPageFaults() {
    if (fd_ >= 0) ::close(fd_);
  }
  bool available() const { return fd_ >= 0; }
  uint64_t count() const {
    uint64_t n = 0;
    return ::read(fd_, &n, sizeof n) == sizeof n ? n : 0;
  }

 private:
  int fd_ = -1;
};

// The viewer's case: an isovalue whose active cells fill more of the frame's buffers than any
// before it. Its first frame took a page fault per 4 KiB of the part not written before (62 here,
// 300 on aneurism at 512^2 with two threads); now those pages are mapped in one call per buffer
// first (3-4 faults left here). One thread, so that every fault of the frame is the counting
// thread's.
TEST(FaultInAhead, FirstFrameAfterALargerQueryTakesFewPageFaults) {
  if (!kernel_populates()) GTEST_SKIP() << "this kernel has no MADV_POPULATE_WRITE";
  if (kAddressSanitizer || kThreadSanitizer) GTEST_SKIP() << "a sanitizer's shadow memory takes faults of its own";
  ThreadPageFaults faults;
  if (!faults.available()) GTEST_SKIP() << "no software perf events here (perf_event_paranoid)";
  tbb::global_control one_thread(tbb::global_control::max_allowed_parallelism, 1);
  testing::ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {128, 128, 128};
  g.brick_edge = 16;
  generate_volume(dir.path("n.vol"), g);
  TreeBuildOptions o;
  o.show_progress = false;
  build_tree_file(dir.path("n.vol"), dir.path("n.tree"), o);
  Scene scene;
  scene.volume_path = dir.path("n.vol");
  scene.tree_path = dir.path("n.tree");
  scene.camera.width = scene.camera.height = 256;
  scene.surfaces = {Surface{250, {0.9f, 0.5f, 0.3f}, 1.0f}};  // few active cells
  RenderSession session(scene);
  FrameResult frame;
  session.render(scene.camera, frame);
  const uint64_t few = session.active_cells()[0];
  session.set_surfaces({Surface{128, {0.9f, 0.5f, 0.3f}, 1.0f}});  // many more
  session.prepare();
  ASSERT_GT(session.active_cells()[0], std::max<uint64_t>(20 * few, 20000)) << "the second query must fill more of the buffers";
  const uint64_t before = faults.count();
  session.render(scene.camera, frame);
  const uint64_t taken = faults.count() - before;
  EXPECT_GT(frame.stats.cells_visited, 5000u);
  // What is left: the volume's pages (the frame is the first to read them; the kernel maps 16
  // around each fault) and the allocator's, not a fault per page of the buffers.
  EXPECT_LT(taken, 20u) << frame.stats.cells_visited << " cells visited";
}

}  // namespace
}  // namespace matryoshka
