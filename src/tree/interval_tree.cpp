// The query: a descent of the implicit tree in which each node contributes a prefix of its low
// list (q below the centre), of its high list (q above), or all of it (q on the centre). Buckets
// tell where a prefix ends without reading any entry; only entries whose codes cannot decide
// (mixed buckets, float codes on the boundary) and the cells of groups are tested against voxels.
#include "tree/interval_tree.h"

#include <atomic>
#include <bit>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <exception>
#include <fstream>
#include <limits>
#include <mutex>
#include <optional>
#include <type_traits>
#include <vector>

#include <tbb/global_control.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include "core/byte_order.h"
#include "core/checksum.h"
#include "core/error.h"
#include "core/memory_cap.h"
#include "tree/cell_range.h"
#include "tree/tree_shape.h"
#include "volume/brick_accessor.h"

namespace matryoshka {

nlohmann::json QueryStats::to_json() const {
  return {{"isovalue", isovalue}, {"active_cells", active_cells}, {"cells_tested", cells_tested},
          {"entries", entries}, {"nodes_visited", nodes_visited}, {"seconds", seconds}};
}

bool is_tree_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  char magic[8] = {0};
  in.read(magic, 8);
  return in.gcount() == 8 && std::memcmp(magic, kTreeMagic, 8) == 0;
}

IntervalTree::IntervalTree(const std::string& path) : file_(path) {
  header_ = decode_tree_header(file_.data(), file_.size(), path);
  for (int s = 0; s < kFirstChunkedSection; ++s) {
    const SectionEntry& e = header_.sections[s];
    if (crc32(file_.data() + e.offset, e.bytes) != e.crc)
      fail_format(path, std::string("section.") + tree_section_name(s) + ".crc", 144 + 24 * s + 16,
                  "the CRC of the section", "a mismatch (tree corrupted)");
  }
  if (header_.code_mode == 0) {
    codes_ = ValueCodes::integer(header_.code_offset, header_.code_count);
  } else {
    std::vector<double> b(header_.code_count);
    const uint8_t* p = file_.data() + header_.sections[kSectionBoundaries].offset;
    for (uint32_t i = 0; i < header_.code_count; ++i) {
      b[i] = load_le<double>(p + 8 * uint64_t(i));
      if (!std::isfinite(b[i]) || (i > 0 && !(b[i] > b[i - 1])))
        fail_format(path, "boundaries", header_.sections[kSectionBoundaries].offset + 8 * i,
                    "finite, strictly increasing values", "other values");
    }
    codes_ = ValueCodes::from_boundaries(std::move(b));
  }
  // Node and bucket ranges must stay inside their arrays; checked once here so the query need not.
  const uint64_t bucket_count = header_.sections[kSectionBuckets].bytes / kBucketRecordSize;
  uint64_t expected_start = 0;
  for (uint32_t p = 1; p <= header_.code_count; ++p) {
    const NodeRecord n = node(p);
    const uint64_t at = header_.sections[kSectionNodes].offset + uint64_t(p - 1) * kNodeRecordSize;
    if (n.start != expected_start || n.count > header_.record_count - n.start)
      fail_format(path, "node[" + std::to_string(p - 1) + "].start/count", at, "contiguous ranges inside the lists",
                  std::to_string(n.start) + "+" + std::to_string(n.count));
    expected_start += n.count;
    if (header_.version_minor <= kTreeVersionMinor && load_le<uint64_t>(file_.data() + at + 56) != 0)
      fail_format(path, "node[" + std::to_string(p - 1) + "].reserved", at + 56, "0", "non-zero");
    if (n.low_bucket_begin > bucket_count || n.low_bucket_count > bucket_count - n.low_bucket_begin ||
        n.high_bucket_begin > bucket_count || n.high_bucket_count > bucket_count - n.high_bucket_begin ||
        n.constant_begin > n.count || n.constant_count > n.count - n.constant_begin)
      fail_format(path, "node[" + std::to_string(p - 1) + "].buckets", at + 16, "ranges inside the bucket array",
                  "out-of-range values");
    for (int list = 0; list < 2; ++list) {
      const uint64_t begin = list == 0 ? n.low_bucket_begin : n.high_bucket_begin;
      const uint64_t count = list == 0 ? n.low_bucket_count : n.high_bucket_count;
      uint64_t previous = 0;
      for (uint64_t b = begin; b < begin + count; ++b) {
        const BucketRecord r = bucket(b);
        if (r.end < previous || r.end > n.count || r.first_code >= header_.code_count || r.last_code >= header_.code_count)
          fail_format(path, "bucket[" + std::to_string(b) + "]",
                      header_.sections[kSectionBuckets].offset + b * kBucketRecordSize, "increasing ends within the node",
                      "out-of-range values");
        previous = r.end;
      }
      if (count > 0 && previous != n.count)
        fail_format(path, "node[" + std::to_string(p - 1) + "] buckets", at, "buckets covering the node's list",
                    "a gap");
    }
  }
  if (expected_start != header_.record_count)
    fail_format(path, "nodes", header_.sections[kSectionNodes].offset, std::to_string(header_.record_count) + " entries",
                std::to_string(expected_start));
  uint64_t k = 0;
  for (int s = kFirstChunkedSection; s < kSectionCount; ++s) {
    chunk_index_base_[s] = k;
    k += (header_.sections[s].bytes + header_.chunk_bytes - 1) / header_.chunk_bytes;
  }
  chunk_total_ = k;
  chunk_verified_ = std::make_unique<std::atomic<uint8_t>[]>(k);
  for (uint64_t i = 0; i < k; ++i) chunk_verified_[i].store(0, std::memory_order_relaxed);
}

IntervalTree::~IntervalTree() = default;

uint64_t IntervalTree::cell_count() const {
  return (header_.dims[0] - 1) * (header_.dims[1] - 1) * (header_.dims[2] - 1);
}

NodeRecord IntervalTree::node(uint32_t position) const {
  return decode_node(file_.data() + header_.sections[kSectionNodes].offset + uint64_t(position - 1) * kNodeRecordSize);
}

BucketRecord IntervalTree::bucket(uint64_t index) const {
  return decode_bucket(file_.data() + header_.sections[kSectionBuckets].offset + index * kBucketRecordSize);
}

void IntervalTree::check_volume(const Volume& volume) const {
  if (volume.dims() != header_.dims || volume.type() != header_.voxel_type ||
      volume.fingerprint() != header_.volume_fingerprint || volume.file_size() != header_.volume_file_size)
    throw Error(path() + ": this tree was built from a different volume than " + volume.path() +
                " (dims, type or content differ); run 'matryoshka preprocess' on it again");
}

void IntervalTree::ensure_verified(int section, uint64_t byte_begin, uint64_t byte_end) const {
  const uint64_t chunk = header_.chunk_bytes;
  const SectionEntry& e = header_.sections[section];
  if (byte_end > e.bytes) byte_end = e.bytes;
  if (byte_begin >= byte_end) return;
  for (uint64_t c = byte_begin / chunk; c <= (byte_end - 1) / chunk; ++c) {
    const uint64_t k = chunk_index_base_[section] + c;
    if (chunk_verified_[k].load(std::memory_order_acquire)) continue;
    const uint64_t begin = c * chunk, n = std::min(chunk, e.bytes - begin);
    const uint32_t stored = load_le<uint32_t>(file_.data() + header_.sections[kSectionChunkCrcs].offset + 4 * k);
    if (crc32(file_.data() + e.offset + begin, n) != stored)
      fail_format(path(), std::string("section.") + tree_section_name(section) + " chunk " + std::to_string(c),
                  e.offset + begin, "the chunk's CRC", "a mismatch (tree corrupted)");
    chunk_verified_[k].store(1, std::memory_order_release);
  }
}

void IntervalTree::verify_all() const {
  for (int s = kFirstChunkedSection; s < kSectionCount; ++s) ensure_verified(s, 0, header_.sections[s].bytes);
}

// The closed-convention test in the voxel type: for integers q becomes floor(q) and ceil(q), so the
// inner loops compare integers and never convert.
template <typename T>
struct IsoTest {
  T low, high;  // active: min <= low && max >= high
  bool never = false;
  explicit IsoTest(double q) {
    if constexpr (std::is_integral_v<T>) {
      const double f = std::floor(q), c = std::ceil(q);
      if (f < double(std::numeric_limits<T>::lowest()) || c > double(std::numeric_limits<T>::max())) {
        never = true;
        low = high = T(0);
      } else {
        low = T(f);
        high = T(c);
      }
    } else {
      low = high = T(q);
      if (double(low) != q) exact_value = false, value = q;
    }
  }
  bool active(T mn, T mx) const {
    if constexpr (std::is_integral_v<T>) return !never && mn <= low && mx >= high;
    else return exact_value ? (mn <= low && mx >= high) : (double(mn) <= value && value <= double(mx));
  }
  bool min_above(T mn) const {  // min > q
    if constexpr (std::is_integral_v<T>) return never || mn > low;
    else return exact_value ? mn > low : double(mn) > value;
  }
  bool max_below(T mx) const {  // max < q
    if constexpr (std::is_integral_v<T>) return never || mx < high;
    else return exact_value ? mx < high : double(mx) < value;
  }
  bool exact_value = true;
  double value = 0;
};

// A thread's output batch, kept for its next query: a query pays no allocation and no page
// faults for it (a query of 100 K cells takes 0.2 ms). A query on a thread whose batch is in use
// (a sink that queries again) gets a batch of its own.
class BatchLease {
 public:
  BatchLease() {
    thread_local Buffer kept;
    if (kept.busy) {
      own_ = std::make_unique<Buffer>();
      buffer_ = own_.get();
    } else {
      buffer_ = &kept;
    }
    buffer_->busy = true;
  }
  ~BatchLease() { buffer_->busy = false; }
  BatchLease(const BatchLease&) = delete;
  BatchLease& operator=(const BatchLease&) = delete;
  // Room for `cells` cells and one spare, keeping those stored.
  ActiveCell* reserve(size_t cells) {
    if (buffer_->cells.size() < cells + 1) buffer_->cells.resize(cells + 1);
    return buffer_->cells.data();
  }
  std::vector<ActiveCell>& cells() { return buffer_->cells; }

 private:
  struct Buffer {
    std::vector<ActiveCell> cells;
    bool busy = false;
  };
  Buffer* buffer_;
  std::unique_ptr<Buffer> own_;
};

// Several threads and one sink (IntervalTree::query), called by one thread at a time. Where it
// is called is chosen by what it costs, timed as it runs:
// - a cheap sink (a checksum, a copy: under kCheapPicoseconds a cell) is called by the thread
//   that filled the batch, after any other thread's call: the cells are read where they were
//   written (reading another core's batch costs about 1 ns a cell here, more than such a sink,
//   and more than waiting for its call);
// - a costly one (the renderer's layer insertion, 10+ ns a cell) gets the helpers' batches
//   handed here and is called by the calling thread alone, between its own pieces, so its own
//   data stays in one core's cache; a helper waits only when kMaxQueued batches are queued.
// Handed batches are not copied: a helper's buffer is swapped for a spare, and buffers are kept
// for later queries (a fresh one costs page faults, ~25 us per 4 KiB page on this VM).
class BatchMailbox {
 public:
  static constexpr size_t kMaxQueued = 8, kMaxSpares = 32;
  static constexpr uint64_t kCheapPicoseconds = 2500;
  explicit BatchMailbox(const ActiveCellSink& sink) : sink_(sink) {}
  // Any thread: the sink, once no other thread is in it.
  void call(std::span<const ActiveCell> cells) {
    if (!spin_lock()) sink_mutex_.lock();
    std::lock_guard<std::mutex> hold(sink_mutex_, std::adopt_lock);
    timed_call(cells);
  }
  // A helper: calls a cheap sink; false when the batch must be posted.
  bool call_if_cheap(std::span<const ActiveCell> cells) {
    if (picoseconds_per_cell_.load(std::memory_order_relaxed) >= kCheapPicoseconds || !spin_lock()) return false;
    std::lock_guard<std::mutex> hold(sink_mutex_, std::adopt_lock);
    timed_call(cells);
    return true;
  }
  ~BatchMailbox() {
    for (Batch& b : queue_) keep_spare(std::move(b.cells));
  }
  // Helper side: the first `n` cells of `cells` are delivered; `cells` comes back as a spare
  // buffer (maybe empty). After stop() (the caller met an error) batches are dropped.
  void post(std::vector<ActiveCell>& cells, size_t n) {
    std::unique_lock<std::mutex> hold(mutex_);
    changed_.wait(hold, [&] { return queue_.size() < kMaxQueued || stopped_; });
    if (stopped_) return;
    queue_.push_back({std::move(cells), n});
    cells = take_spare();
    queued_.store(true, std::memory_order_relaxed);
    changed_.notify_all();
  }
  void enter() {
    std::lock_guard<std::mutex> hold(mutex_);
    ++active_;
  }
  void leave() {
    std::lock_guard<std::mutex> hold(mutex_);
    --active_;
    changed_.notify_all();
  }
  // Caller side: delivers what is queued (`wait_for_helpers`: until every helper that entered
  // has left and nothing is queued).
  void drain(bool wait_for_helpers) {
    for (;;) {
      // The helpers' last pieces take microseconds, waking from the condition variable tens of
      // them on this VM: spin a while first.
      if (wait_for_helpers) {
        const auto until = std::chrono::steady_clock::now() + std::chrono::microseconds(500);
        while (!queued() && active_.load(std::memory_order_relaxed) > 0 && std::chrono::steady_clock::now() < until)
          for (int k = 0; k < 32; ++k) _mm_pause();
      }
      std::vector<Batch> got;
      {
        std::unique_lock<std::mutex> hold(mutex_);
        if (wait_for_helpers) changed_.wait(hold, [&] { return !queue_.empty() || active_ == 0; });
        if (queue_.empty()) return;
        got.swap(queue_);
        queued_.store(false, std::memory_order_relaxed);
      }
      changed_.notify_all();
      for (Batch& b : got) {
        call(std::span<const ActiveCell>(b.cells.data(), b.n));
        keep_spare(std::move(b.cells));
      }
      if (!wait_for_helpers) return;
    }
  }
  bool queued() const { return queued_.load(std::memory_order_relaxed); }
  void stop() {
    std::lock_guard<std::mutex> hold(mutex_);
    stopped_ = true;
    changed_.notify_all();
  }

  static std::vector<ActiveCell> take_spare() {
    std::lock_guard<std::mutex> hold(spares_mutex_);
    if (spares_.empty()) return {};
    std::vector<ActiveCell> b = std::move(spares_.back());
    spares_.pop_back();
    return b;
  }
  static void keep_spare(std::vector<ActiveCell>&& b) {
    std::lock_guard<std::mutex> hold(spares_mutex_);
    if (spares_.size() < kMaxSpares) spares_.push_back(std::move(b));
  }

 private:
  struct Batch {
    std::vector<ActiveCell> cells;
    size_t n;
  };
  // The sink's lock, if it comes within about a cheap call's time (a thread that sleeps on a
  // mutex takes tens of microseconds to wake here).
  bool spin_lock() {
    if (sink_mutex_.try_lock()) return true;
    const auto until = std::chrono::steady_clock::now() + std::chrono::microseconds(20);
    do {
      for (int k = 0; k < 32; ++k) _mm_pause();
      if (sink_mutex_.try_lock()) return true;
    } while (std::chrono::steady_clock::now() < until);
    return false;
  }
  void timed_call(std::span<const ActiveCell> cells) {  // under sink_mutex_
    const auto start = std::chrono::steady_clock::now();
    sink_(cells);
    const uint64_t ps = uint64_t(std::chrono::duration<double, std::pico>(std::chrono::steady_clock::now() - start).count()) /
                        std::max<size_t>(1, cells.size());
    const uint64_t before = picoseconds_per_cell_.load(std::memory_order_relaxed);
    picoseconds_per_cell_.store(before == kUnknown ? ps : (3 * before + ps) / 4, std::memory_order_relaxed);
  }
  static constexpr uint64_t kUnknown = ~0ull;  // costly until timed
  const ActiveCellSink& sink_;
  std::mutex sink_mutex_;
  std::atomic<uint64_t> picoseconds_per_cell_{kUnknown};
  static inline std::mutex spares_mutex_;
  static inline std::vector<std::vector<ActiveCell>> spares_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::vector<Batch> queue_;
  std::atomic<bool> queued_{false};
  std::atomic<int> active_{0};  // changed under mutex_, read without it to spin
  bool stopped_ = false;
};

// One query's state: the tree, the volume, the isovalue, the output batch. With several threads
// each has its own (brick views, batch) and they share the descent's pieces.
class TreeQuery {
 public:
  TreeQuery(const IntervalTree& tree, const Volume& volume, double q, const QueryOptions& options)
      : tree_(tree), header_(tree.header_), accessor_(volume), q_(q), walk_u8_orders_(options.walk_u8_orders) {
    const TreeGeometry g = TreeGeometry::make(header_.dims, header_.variant, header_.metacell_edge);
    bits_ = g.bits;
    record_edge_ = g.record_edge;
    // A metacell's cells must lie in one brick (the builder sees to it; a volume rewritten with
    // other bricks has another fingerprint, so this only guards against a forged header).
    if (record_edge_ > volume.grid().edge)
      fail(tree.path(), "metacells of " + std::to_string(record_edge_) + " cells do not fit the volume's bricks of " +
                            std::to_string(volume.grid().edge));
    ref_mask_ = header_.ref_bytes >= 8 ? ~0ull : ((1ull << (8 * header_.ref_bytes)) - 1);
    cells_ = volume.cell_dims();
    edge_ = volume.grid().edge;
    const uint8_t* base = tree.file_.data();
    refs_[0] = base + header_.sections[kSectionLowRefs].offset;
    refs_[1] = base + header_.sections[kSectionHighRefs].offset;
    orders_[0] = base + header_.sections[kSectionLowOrders].offset;
    orders_[1] = base + header_.sections[kSectionHighOrders].offset;
  }

  // Where batches go: `slot_sink` with this thread's slot, else to `post_to` (a helper of a
  // query with one sink), else to `sink`, after which the helpers' batches in `drain` follow.
  void deliver_to(const ActiveCellSink* sink, const ActiveCellSlotSink* slot_sink, uint32_t slot,
                  BatchMailbox* post_to, BatchMailbox* drain) {
    sink_ = sink, slot_sink_ = slot_sink, slot_ = slot, post_to_ = post_to, drain_ = drain;
  }

  // list 0 = low (case A), 1 = high (case B), 2 = whole node (case C, through the low list),
  // 3 = constant groups (all cells active, untested).
  struct WorkRange {
    int list;
    uint64_t begin, end;
    bool test;
  };
  void plan();
  const std::vector<WorkRange>& work() const { return work_; }
  // Time to read a range, in units of about one delivered cell of the normal tree's untested
  // ranges (~2 ns): what the threads' shares are balanced on.
  uint64_t work_units(const WorkRange& w) const;
  template <typename T>
  void execute(const WorkRange& w);
  void finish() { flush(); }
  const QueryStats& stats() const { return stats_; }

 private:
  static constexpr size_t kBatch = 4096;
  void emit(uint32_t x, uint32_t y, uint32_t z) {
    batch_[batch_size_++] = {x, y, z};
    if (batch_size_ == kBatch) flush();
  }
  // The cells k (bit k of `mask`, k = dx + 2 dy + 4 dz) of the group whose first cell is `first`
  // = (x, y, z, 0), in ascending k. Branch-free: every one of the 8 cells is stored, as 16 bytes,
  // at the byte offset where it goes if its bit is set (kGroupEmitOffsets), so a cell whose bit is
  // clear is overwritten by the next one or lies past the end (the batch has a spare cell).
  __attribute__((always_inline)) void emit_group(__m128i first, uint32_t mask) {
    alignas(16) static constexpr uint32_t kCellOffsets[8][4] = {{0, 0, 0, 0}, {1, 0, 0, 0}, {0, 1, 0, 0}, {1, 1, 0, 0},
                                                                {0, 0, 1, 0}, {1, 0, 1, 0}, {0, 1, 1, 0}, {1, 1, 1, 0}};
    if (batch_size_ > kBatch - 8) flush();
    uint8_t* const out = reinterpret_cast<uint8_t*>(batch_ + batch_size_);
    const uint8_t* at = kGroupEmitOffsets[mask].data();
    for (int c = 0; c < 8; ++c)
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + at[c]),
                       _mm_add_epi32(first, _mm_load_si128(reinterpret_cast<const __m128i*>(kCellOffsets[c]))));
    batch_size_ += size_t(std::popcount(mask));
    if (batch_size_ == kBatch) flush();
  }
  // [mask][k]: sizeof(ActiveCell) times the number of set bits of `mask` below bit k.
  static constexpr auto kGroupEmitOffsets = [] {
    std::array<std::array<uint8_t, 8>, 256> t{};
    for (uint32_t m = 0; m < 256; ++m)
      for (uint32_t k = 0; k < 8; ++k) t[m][k] = uint8_t(sizeof(ActiveCell) * std::popcount(m & ((1u << k) - 1)));
    return t;
  }();
  // Hands the batch over (see deliver_to).
  __attribute__((noinline)) void flush() {
    if (!batch_size_) return;
    const std::span<const ActiveCell> cells(batch_, batch_size_);
    stats_.active_cells += batch_size_;
    batch_size_ = 0;
    if (slot_sink_) {
      (*slot_sink_)(cells, slot_);
    } else if (post_to_) {
      if (post_to_->call_if_cheap(cells)) return;
      post_to_->post(lease_.cells(), cells.size());
      batch_ = lease_.reserve(kBatch);
    } else if (drain_) {
      drain_->call(cells);
      if (drain_->queued()) drain_->drain(false);
    } else {
      (*sink_)(cells);
    }
  }
  uint64_t ref(int list, uint64_t index) const {
    uint64_t v;
    std::memcpy(&v, refs_[list] + index * header_.ref_bytes, 8);
    return v & ref_mask_;
  }
  uint32_t order(int list, uint64_t index) const {
    uint32_t v = 0;
    std::memcpy(&v, orders_[list] + index * kOrderBytes, kOrderBytes);
    return v;
  }
  void unpack(uint64_t v, uint64_t& x, uint64_t& y, uint64_t& z) const {
    x = v & ((1ull << bits_[0]) - 1);
    y = (v >> bits_[0]) & ((1ull << bits_[1]) - 1);
    z = v >> (bits_[0] + bits_[1]);
  }
  // list 0 = low (case A), 1 = high (case B), 2 = whole node (case C, read through the low list).
  template <typename T>
  void entries(int list, uint64_t begin, uint64_t end, bool test);
  template <typename T>
  void group_entries(int list, uint64_t begin, uint64_t end);
  void group_entries_u8(int array, uint64_t begin, uint64_t end);
  template <typename T>
  void constant_groups(uint64_t begin, uint64_t end);
  template <typename T>
  void metacell_entries(int array, uint64_t begin, uint64_t end);

  const IntervalTree& tree_;
  const TreeHeader& header_;
  BrickAccessor accessor_;
  double q_;
  const ActiveCellSink* sink_ = nullptr;
  const ActiveCellSlotSink* slot_sink_ = nullptr;
  uint32_t slot_ = 0;
  BatchMailbox* post_to_ = nullptr;
  BatchMailbox* drain_ = nullptr;
  bool walk_u8_orders_ = false;
  std::array<uint8_t, 3> bits_;
  uint32_t record_edge_ = 1;  // cells per record edge
  uint64_t ref_mask_;
  Dims cells_;
  uint32_t edge_;
  const uint8_t* refs_[2];
  const uint8_t* orders_[2];
  void add_work(int list, uint64_t begin, uint64_t end, bool test) {
    if (begin < end) work_.push_back({list, begin, end, test});
  }

  BatchLease lease_;
  ActiveCell* batch_ = lease_.reserve(kBatch);  // + 1 spare cell: emit_group's 16-byte stores
  size_t batch_size_ = 0;
  QueryStats stats_;
  std::vector<WorkRange> work_;
};

template <typename T>
void TreeQuery::entries(int list, uint64_t begin, uint64_t end, bool test) {
  if (begin >= end) return;
  const int array = list == 1 ? 1 : 0;
  tree_.ensure_verified(kSectionLowRefs + array, begin * header_.ref_bytes, end * header_.ref_bytes + 8);
  stats_.entries += end - begin;
  const IsoTest<T> iso(q_);
  if (header_.variant == TreeVariant::normal) {
    // The tree's constants in locals: the compiler cannot keep members in registers across the
    // stores of cells (they might alias).
    const uint8_t* const refs = refs_[array];
    const uint64_t rb = header_.ref_bytes, rmask = ref_mask_;
    const uint32_t b0 = bits_[0], b01 = bits_[0] + bits_[1];
    const uint64_t m0 = (1ull << bits_[0]) - 1, m1 = (1ull << bits_[1]) - 1;
    const uint64_t cx = cells_[0], cy = cells_[1], cz = cells_[2];
    auto cell_at = [&](uint64_t i, uint64_t& x, uint64_t& y, uint64_t& z) {
      uint64_t v;
      std::memcpy(&v, refs + i * rb, 8);
      v &= rmask;
      x = v & m0, y = (v >> b0) & m1, z = v >> b01;
      if ((x >= cx) | (y >= cy) | (z >= cz))
        fail(tree_.path(), "corrupted reference " + std::to_string(i) + " (cell outside the volume)");
    };
    if (!test) {
      // Active untested: straight into the batch, a batch-full at a time.
      for (uint64_t i = begin; i < end;) {
        const uint64_t n = std::min<uint64_t>(end - i, kBatch - batch_size_);
        ActiveCell* out = batch_ + batch_size_;
        for (uint64_t j = 0; j < n; ++j) {
          uint64_t x, y, z;
          cell_at(i + j, x, y, z);
          out[j] = {uint32_t(x), uint32_t(y), uint32_t(z)};
        }
        batch_size_ += n, i += n;
        if (batch_size_ == kBatch) flush();
      }
      return;
    }
    for (uint64_t i = begin; i < end; ++i) {
      uint64_t x, y, z;
      cell_at(i, x, y, z);
      const BrickView& b = accessor_.brick_of_cell(x, y, z);
      const CellRange<T> r = BrickCells<T>(b).cell(x - b.origin[0], y - b.origin[1], z - b.origin[2]);
      ++stats_.cells_tested;
      if (iso.active(r.min, r.max)) emit(uint32_t(x), uint32_t(y), uint32_t(z));
    }
    return;
  }
  if (header_.variant == TreeVariant::compact) {
    metacell_entries<T>(array, begin, end);
    return;
  }
  group_entries<T>(list, begin, end);
}

// Asking the kernel for bricks ahead costs a system call per brick change: worth it only when
// the volume may have to come from the disk (larger than half the memory available at start).
inline bool volume_may_not_fit_in_memory(const Volume& volume) {
  static const uint64_t available = available_memory_bytes();
  return volume.file_size() > available / 2;
}

// Two cells of a u8 group against q at once: their 8 corners each (four 2-byte rows) fill the
// two halves of one SSE register. Bits 0/1 of the result say min <= low / max >= high for the
// first cell, bits 2/3 the same for the second.
inline uint64_t cell_corners_u8(const uint8_t* p, uint64_t row, uint64_t slice) {
  uint16_t a, b, c, d;
  std::memcpy(&a, p, 2);
  std::memcpy(&b, p + row, 2);
  std::memcpy(&c, p + slice, 2);
  std::memcpy(&d, p + slice + row, 2);
  return uint64_t(a) | uint64_t(b) << 16 | uint64_t(c) << 32 | uint64_t(d) << 48;
}
inline uint32_t two_cell_test_u8(uint64_t first, uint64_t second, __m128i q_low, __m128i q_high) {
  const __m128i v = _mm_set_epi64x(int64_t(second), int64_t(first)), zero = _mm_setzero_si128();
  const uint32_t le = uint32_t(_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_subs_epu8(v, q_low), zero)));
  const uint32_t ge = uint32_t(_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_subs_epu8(q_high, v), zero)));
  return ((le & 0xFF) ? 1u : 0u) | ((ge & 0xFF) ? 2u : 0u) | ((le >> 8) ? 4u : 0u) | ((ge >> 8) ? 8u : 0u);
}

// Groups of 2x2x2 cells. Entries are sorted by value, so consecutive ones are rarely neighbours
// in space and each group's 3x3x3 voxels are a likely cache miss: the voxels of the group
// kAhead entries on are requested (software prefetch) while this one is tested, keeping many
// misses in flight. The writer stores entries of equal codes brick by brick, in Morton order
// within a brick (formats/tree.md, "Entry order"), so consecutive entries mostly share a brick,
// whose view is kept across entries and looked up again only when the brick changes.
// `ordered` trees walk each group's cells in the list's order and stop at the first cell that
// starts above q (low list) or ends below it (high list): the rest are inactive, unread.
template <typename T>
void TreeQuery::group_entries(int list, uint64_t begin, uint64_t end) {
  const int array = list == 1 ? 1 : 0;
  const bool ordered = header_.variant == TreeVariant::ordered && list != 2;
  if constexpr (std::is_same_v<T, uint8_t>) {
    if (!(ordered && walk_u8_orders_)) return group_entries_u8(array, begin, end);
  }
  if (ordered) tree_.ensure_verified(kSectionLowOrders + array, begin * kOrderBytes, end * kOrderBytes + 8);
  const IsoTest<T> iso(q_);
  if (iso.never) return;
  const BrickGrid& grid = accessor_.volume().grid();
  const Volume& volume = accessor_.volume();
  // A volume larger than RAM is read here at random: the bricks of entries ahead are also
  // requested from the kernel when their brick changes (as the compact tree does).
  const bool advise = volume_may_not_fit_in_memory(volume);
  constexpr uint64_t kAhead = 12;
  const uint64_t vs = sizeof(T);
  BrickView current;  // a copy: prefetching may replace the accessor's slot
  uint64_t current_index = ~0ull, last_advised = ~0ull;
  uint64_t row = 0, slice = 0;
  auto locate = [&](uint64_t i, uint64_t& x, uint64_t& y, uint64_t& z) {
    uint64_t gx, gy, gz;
    unpack(ref(array, i), gx, gy, gz);
    x = 2 * gx, y = 2 * gy, z = 2 * gz;
    return grid.index(grid.brick_of(0, x), grid.brick_of(1, y), grid.brick_of(2, z));
  };
  auto prefetch = [&](uint64_t k) {
    uint64_t x, y, z;
    const uint64_t brick = locate(k, x, y, z);
    if (x >= cells_[0] || y >= cells_[1] || z >= cells_[2]) return;  // reported when visited
    const BrickView& b = brick == current_index ? current : accessor_.get(brick);
    if (advise && brick != last_advised && brick != current_index) volume.prefetch_brick(brick), last_advised = brick;
    const uint64_t r = b.extent[0], sl = r * b.extent[1];
    const uint8_t* p = b.data + ((z - b.origin[2]) * sl + (y - b.origin[1]) * r + (x - b.origin[0])) * vs;
    for (int k2 = 0; k2 < 3; ++k2) {
      __builtin_prefetch(p + k2 * sl * vs);
      __builtin_prefetch(p + (k2 * sl + 2 * r) * vs);
    }
  };
  // The SSE test's isovalue bytes, for u8 only: another type's bounds (-1.1 for a float volume)
  // do not convert to a byte (UBSan caught it).
  [[maybe_unused]] __m128i q_low = _mm_setzero_si128(), q_high = _mm_setzero_si128();
  if constexpr (std::is_same_v<T, uint8_t>) {
    q_low = _mm_set1_epi8(char(iso.low));
    q_high = _mm_set1_epi8(char(iso.high));
  }
  uint64_t tested = 0;
  for (uint64_t k = begin; k < std::min(end, begin + kAhead); ++k) prefetch(k);
  for (uint64_t i = begin; i < end; ++i) {
    if (i + kAhead < end) prefetch(i + kAhead);
    uint64_t x, y, z;
    const uint64_t brick = locate(i, x, y, z);
    if (x >= cells_[0] || y >= cells_[1] || z >= cells_[2])
      fail(tree_.path(), "corrupted reference " + std::to_string(i) + " (group outside the volume)");
    if (brick != current_index) {
      current = accessor_.get(brick);
      current_index = brick;
      row = current.extent[0];
      slice = row * current.extent[1];
    }
    const uint64_t lx = x - current.origin[0], ly = y - current.origin[1], lz = z - current.origin[2];
    const bool has[3] = {x + 1 < cells_[0], y + 1 < cells_[1], z + 1 < cells_[2]};
    if constexpr (std::is_same_v<T, uint8_t>) {
      const uint8_t* p = current.data + lz * slice + ly * row + lx;
      if (ordered) {  // walk_u8_orders_: otherwise group_entries_u8 has the entries
        // The list's order, cell by cell; the absent cells of a partial group come last.
        const int valid = (1 + has[0]) * (1 + has[1]) * (1 + has[2]);
        // Cells are read two at a time (one SSE compare for both).
        uint32_t packed = order(array, i);
        const uint32_t stop_bit = list == 0 ? 1u : 2u;
        for (int k = 0; k < valid; k += 2, packed >>= 6) {
          const uint32_t c0 = packed & 7, c1 = (packed >> 3) & 7;
          const bool pair = k + 1 < valid;
          const uint64_t o0 = (c0 >> 2) * slice + ((c0 >> 1) & 1) * row + (c0 & 1);
          const uint64_t o1 = (c1 >> 2) * slice + ((c1 >> 1) & 1) * row + (c1 & 1);
          const uint64_t v0 = cell_corners_u8(p + o0, row, slice);
          const uint32_t t = two_cell_test_u8(v0, pair ? cell_corners_u8(p + o1, row, slice) : v0, q_low, q_high);
          tested += pair ? 2 : 1;
          if (!(t & stop_bit)) break;  // the rest start higher (low list) or end lower (high list)
          if ((t & 3u) == 3u) emit(uint32_t(x + (c0 & 1)), uint32_t(y + ((c0 >> 1) & 1)), uint32_t(z + (c0 >> 2)));
          if (!pair || !(t & (stop_bit << 2))) break;
          if ((t >> 2) == 3u) emit(uint32_t(x + (c1 & 1)), uint32_t(y + ((c1 >> 1) & 1)), uint32_t(z + (c1 >> 2)));
        }
        continue;
      }
    }
    const BrickCells<T> cells(current);
    if (ordered) {
      const int valid = (1 + has[0]) * (1 + has[1]) * (1 + has[2]);
      uint32_t packed = order(array, i);
      for (int k = 0; k < valid; ++k, packed >>= 3) {
        const uint32_t c = packed & 7;
        const uint32_t dx = c & 1, dy = (c >> 1) & 1, dz = c >> 2;
        const CellRange<T> r = cells.cell(lx + dx, ly + dy, lz + dz);
        ++tested;
        if (list == 0) {
          if (iso.min_above(r.min)) break;  // the rest start higher still
          if (!iso.max_below(r.max)) emit(uint32_t(x + dx), uint32_t(y + dy), uint32_t(z + dz));
        } else {
          if (iso.max_below(r.max)) break;  // the rest end lower still
          if (!iso.min_above(r.min)) emit(uint32_t(x + dx), uint32_t(y + dy), uint32_t(z + dz));
        }
      }
    } else {
      GroupCells<T> g;
      read_group<T>(current, lx, ly, lz, has[0], has[1], has[2], g);
      for (uint32_t c = 0; c < 8; ++c) {
        if (!(g.valid & (1u << c))) continue;
        ++tested;
        if (iso.active(g.cells[c].min, g.cells[c].max))
          emit(uint32_t(x + (c & 1)), uint32_t(y + ((c >> 1) & 1)), uint32_t(z + (c >> 2)));
      }
    }
  }
  stats_.cells_tested += tested;
}

// u8 groups, each tested whole (all eight cells at once in SSE registers), the default for the
// grouped and ordered trees. Where the time went before (callgrind, aneurism, all 256 queries):
// decoding each reference twice (once to prefetch, once to test), per-cell branches to emit and
// member loads the compiler could not hoist. Here entries go in blocks: one pass decodes a block's
// references into voxel addresses and requests their rows (software prefetch), the next tests the
// block before and stores its cells branch-free, so each block's voxels are on their way while the
// block before it is tested.
void TreeQuery::group_entries_u8(int array, uint64_t begin, uint64_t end) {
  const IsoTest<uint8_t> iso(q_);
  if (iso.never) return;
  const Volume& volume = accessor_.volume();
  const BrickGrid& grid = volume.grid();
  const bool advise = volume_may_not_fit_in_memory(volume);  // see group_entries
  const uint8_t* const refs = refs_[array];
  const uint64_t rb = header_.ref_bytes, rmask = ref_mask_;
  const uint32_t b0 = bits_[0], b01 = bits_[0] + bits_[1], shift = grid.shift;
  const uint64_t m0 = (1ull << bits_[0]) - 1, m1 = (1ull << bits_[1]) - 1;
  const uint64_t cx = cells_[0], cy = cells_[1], cz = cells_[2], n0 = grid.counts[0], n1 = grid.counts[1];
  const __m128i q_low = _mm_set1_epi8(char(iso.low)), q_high = _mm_set1_epi8(char(iso.high));
  enum : uint32_t { kFull = 0, kFullThreeByteRows = 1, kPartial = 2 };
  struct Slot {
    alignas(16) uint32_t first[4];  // the group's first cell (x, y, z, 0)
    const uint8_t* p;               // its first voxel
    uint32_t row, slice;
    uint32_t kind;
    uint32_t has;  // kPartial: bits 0-2 set when the group has a second cell along x, y, z
  };
  constexpr uint64_t kBlock = 32;
  Slot slots[2][kBlock];
  // The current brick: its data, first cell, strides, and the group positions (brick-local first
  // cells) below which a group is whole and read fast, and inside the brick. A value, not
  // captured state, so that the decoding loop keeps it in registers.
  struct Brick {
    const uint8_t* data = nullptr;
    uint64_t ox = 0, oy = 0, oz = 0, row = 0, slice = 0;
    uint64_t fast[3] = {0, 0, 0}, owned[3] = {0, 0, 0};  // all 0: the first entry enters its brick
  };
  auto enter_brick = [&](uint64_t i, uint64_t x, uint64_t y, uint64_t z) __attribute__((noinline)) {
    if ((x >= cx) | (y >= cy) | (z >= cz))
      fail(tree_.path(), "corrupted reference " + std::to_string(i) + " (group outside the volume)");
    const uint64_t index = (x >> shift) + n0 * ((y >> shift) + n1 * (z >> shift));
    const BrickView& view = accessor_.get(index);
    if (advise) volume.prefetch_brick(index);
    Brick b;
    b.data = view.data;
    b.ox = view.origin[0], b.oy = view.origin[1], b.oz = view.origin[2];
    b.row = view.extent[0], b.slice = b.row * view.extent[1];
    const uint64_t o[3] = {b.ox, b.oy, b.oz}, c[3] = {cx, cy, cz};
    for (int a = 0; a < 3; ++a) {
      b.owned[a] = std::min<uint64_t>(grid.edge, c[a] - o[a]);
      b.fast[a] = std::min<uint64_t>(b.owned[a], c[a] - 1 - o[a]);  // x + 1 < cx: a second cell
    }
    b.fast[0] = std::min<uint64_t>(b.fast[0], b.row >= 3 ? b.row - 3 : 0);  // the row's 4th byte in the row
    return b;
  };
  Brick brick;
  auto decode = [&](uint64_t from, uint64_t to, Slot* out) __attribute__((always_inline)) {
    Brick b = brick;
    for (uint64_t i = from; i < to; ++i, ++out) {
      uint64_t v;
      std::memcpy(&v, refs + i * rb, 8);
      v &= rmask;
      const uint64_t x = (v & m0) << 1, y = ((v >> b0) & m1) << 1, z = (v >> b01) << 1;
      uint64_t lx = x - b.ox, ly = y - b.oy, lz = z - b.oz;  // wrap to huge when below the brick
      uint32_t kind = kFull, has = 7;
      if ((lx >= b.fast[0]) | (ly >= b.fast[1]) | (lz >= b.fast[2])) [[unlikely]] {
        if ((lx >= b.owned[0]) | (ly >= b.owned[1]) | (lz >= b.owned[2])) {
          b = enter_brick(i, x, y, z);
          lx = x - b.ox, ly = y - b.oy, lz = z - b.oz;
        }
        has = uint32_t(x + 1 < cx) | uint32_t(y + 1 < cy) << 1 | uint32_t(z + 1 < cz) << 2;
        kind = has != 7 ? kPartial : lx + 3 < b.row ? kFull : kFullThreeByteRows;
      }
      const uint8_t* p = b.data + lz * b.slice + ly * b.row + lx;
      out->first[0] = uint32_t(x), out->first[1] = uint32_t(y), out->first[2] = uint32_t(z), out->first[3] = 0;
      out->p = p;
      out->row = uint32_t(b.row), out->slice = uint32_t(b.slice);
      out->kind = kind, out->has = has;
      // The first and last line of each slice's three rows (69 bytes in a brick of 32: a third
      // line in between only when the rows start in the last 4 bytes of a line).
      for (uint64_t k = 0; k < 3; ++k) {
        __builtin_prefetch(p + k * b.slice);
        __builtin_prefetch(p + k * b.slice + 2 * b.row + 2);
      }
    }
    brick = b;
  };
  uint64_t tested = 0;
  auto test = [&](const Slot* in, uint64_t n) __attribute__((always_inline)) {
    for (uint64_t j = 0; j < n; ++j) {
      const Slot& s = in[j];
      const __m128i first = _mm_load_si128(reinterpret_cast<const __m128i*>(s.first));
      if (s.kind == kFull) [[likely]] {
        tested += 8;
        emit_group(first, full_group_active_mask_u8<true>(s.p, s.row, s.slice, q_low, q_high));
        continue;
      }
      if (s.kind == kFullThreeByteRows) {
        tested += 8;
        emit_group(first, full_group_active_mask_u8<false>(s.p, s.row, s.slice, q_low, q_high));
        continue;
      }
      // A partial group on a far face: its valid cells one by one.
      uint32_t mask = 0;
      for (uint32_t c = 0; c < 8; ++c) {
        const uint32_t dx = c & 1, dy = (c >> 1) & 1, dz = c >> 2;
        if ((dx && !(s.has & 1u)) || (dy && !(s.has & 2u)) || (dz && !(s.has & 4u))) continue;
        const uint64_t corners = cell_corners_u8(s.p + dz * s.slice + dy * s.row + dx, s.row, s.slice);
        ++tested;
        if ((two_cell_test_u8(corners, corners, q_low, q_high) & 3u) == 3u) mask |= 1u << c;
      }
      emit_group(first, mask);
    }
  };
  // No brick yet: every limit 0 sends the first entry to enter_brick.
  uint64_t block_begin = begin, block_end = std::min(end, begin + kBlock);
  decode(block_begin, block_end, slots[0]);
  for (int which = 0; block_begin < end; which ^= 1) {
    const uint64_t next_end = std::min(end, block_end + kBlock);
    decode(block_end, next_end, slots[which ^ 1]);
    test(slots[which], block_end - block_begin);
    block_begin = block_end, block_end = next_end;
  }
  stats_.cells_tested += tested;
}

// Every cell of each metacell is tested: cell ranges come from the metacell's voxels reduced
// pairwise along x, then y, then z, so each voxel is loaded once (a cell's 8 corners are shared
// with its neighbours) and the reductions run over contiguous rows.
template <typename T>
void TreeQuery::metacell_entries(int array, uint64_t begin, uint64_t end) {
  const IsoTest<T> iso(q_);
  const BrickGrid& grid = accessor_.volume().grid();
  const uint64_t edge = record_edge_;
  thread_local std::vector<T> x_low, x_high, y_low, y_high;
  x_low.resize((edge + 1) * (edge + 1) * edge);
  x_high.resize(x_low.size());
  y_low.resize((edge + 1) * edge * edge);
  y_high.resize(y_low.size());
  // A volume larger than RAM is read here at random: ask the kernel for the bricks of the entries
  // a few ahead (one request per brick change, so a cached volume pays little), which keeps many
  // reads in flight instead of one page fault at a time.
  constexpr uint64_t kAhead = 32;
  const Volume& volume = accessor_.volume();
  uint64_t last_prefetched = ~0ull;
  auto prefetch = [&](uint64_t k) {
    uint64_t px, py, pz;
    unpack(ref(array, k), px, py, pz);
    if (px * edge >= cells_[0] || py * edge >= cells_[1] || pz * edge >= cells_[2]) return;
    const uint64_t brick = grid.index(grid.brick_of(0, px * edge), grid.brick_of(1, py * edge), grid.brick_of(2, pz * edge));
    if (brick != last_prefetched) {
      volume.prefetch_brick(brick);
      last_prefetched = brick;
    }
  };
  for (uint64_t k = begin; k < std::min(end, begin + kAhead); ++k) prefetch(k);
  for (uint64_t i = begin; i < end; ++i) {
    if (i + kAhead < end) prefetch(i + kAhead);
    uint64_t mx, my, mz;
    unpack(ref(array, i), mx, my, mz);
    const uint64_t x0 = mx * edge, y0 = my * edge, z0 = mz * edge;
    if (x0 >= cells_[0] || y0 >= cells_[1] || z0 >= cells_[2])
      fail(tree_.path(), "corrupted reference " + std::to_string(i) + " (metacell outside the volume)");
    const uint64_t nx = std::min<uint64_t>(edge, cells_[0] - x0), ny = std::min<uint64_t>(edge, cells_[1] - y0),
                   nz = std::min<uint64_t>(edge, cells_[2] - z0);
    const BrickView& b = accessor_.get(grid.brick_of(0, x0), grid.brick_of(1, y0), grid.brick_of(2, z0));
    const T* voxels = reinterpret_cast<const T*>(b.data);
    const uint64_t row = b.extent[0], slice = uint64_t(b.extent[0]) * b.extent[1];
    const T* origin = voxels + (z0 - b.origin[2]) * slice + (y0 - b.origin[1]) * row + (x0 - b.origin[0]);
    for (uint64_t vz = 0; vz <= nz; ++vz)
      for (uint64_t vy = 0; vy <= ny; ++vy) {
        const T* v = origin + vz * slice + vy * row;
        T* lo = x_low.data() + (vz * (ny + 1) + vy) * nx;
        T* hi = x_high.data() + (vz * (ny + 1) + vy) * nx;
        for (uint64_t x = 0; x < nx; ++x) lo[x] = std::min(v[x], v[x + 1]), hi[x] = std::max(v[x], v[x + 1]);
      }
    for (uint64_t vz = 0; vz <= nz; ++vz)
      for (uint64_t y = 0; y < ny; ++y) {
        const T* lo0 = x_low.data() + (vz * (ny + 1) + y) * nx;
        const T* hi0 = x_high.data() + (vz * (ny + 1) + y) * nx;
        T* lo = y_low.data() + (vz * ny + y) * nx;
        T* hi = y_high.data() + (vz * ny + y) * nx;
        for (uint64_t x = 0; x < nx; ++x) lo[x] = std::min(lo0[x], lo0[x + nx]), hi[x] = std::max(hi0[x], hi0[x + nx]);
      }
    stats_.cells_tested += nx * ny * nz;
    const uint64_t plane = ny * nx;
    for (uint64_t z = 0; z < nz; ++z)
      for (uint64_t y = 0; y < ny; ++y) {
        const T* lo = y_low.data() + z * plane + y * nx;
        const T* hi = y_high.data() + z * plane + y * nx;
        for (uint64_t x = 0; x < nx; ++x)
          if (iso.active(std::min(lo[x], lo[x + plane]), std::max(hi[x], hi[x + plane])))
            emit(uint32_t(x0 + x), uint32_t(y0 + y), uint32_t(z0 + z));
      }
  }
}

template <typename T>
void TreeQuery::constant_groups(uint64_t begin, uint64_t end) {
  // Groups (or metacells) whose every cell holds exactly the centre value: all their cells are
  // active, untested.
  if (begin >= end) return;
  tree_.ensure_verified(kSectionLowRefs, begin * header_.ref_bytes, end * header_.ref_bytes + 8);
  stats_.entries += end - begin;
  // Constants in locals, as in entries().
  const uint8_t* const refs = refs_[0];
  const uint64_t rb = header_.ref_bytes, rmask = ref_mask_, e = record_edge_;
  const uint32_t b0 = bits_[0], b01 = bits_[0] + bits_[1];
  const uint64_t m0 = (1ull << bits_[0]) - 1, m1 = (1ull << bits_[1]) - 1;
  const uint64_t cx = cells_[0], cy = cells_[1], cz = cells_[2];
  for (uint64_t i = begin; i < end; ++i) {
    uint64_t v;
    std::memcpy(&v, refs + i * rb, 8);
    v &= rmask;
    const uint64_t x = e * (v & m0), y = e * ((v >> b0) & m1), z = e * (v >> b01);
    if ((x >= cx) | (y >= cy) | (z >= cz))
      fail(tree_.path(), "corrupted reference " + std::to_string(i) + " (group outside the volume)");
    const uint64_t x1 = std::min<uint64_t>(x + e, cx), y1 = std::min<uint64_t>(y + e, cy), z1 = std::min<uint64_t>(z + e, cz);
    if (e == 2 && x1 == x + 2 && y1 == y + 2 && z1 == z + 2) {  // a whole group: eight stores
      emit_group(_mm_setr_epi32(int(x), int(y), int(z), 0), 0xFFu);
      continue;
    }
    for (uint64_t cz = z; cz < z1; ++cz)
      for (uint64_t cy = y; cy < y1; ++cy)
        for (uint64_t cx = x; cx < x1; ++cx) emit(uint32_t(cx), uint32_t(cy), uint32_t(cz));
  }
}

// The descent: which ranges of which list to read, and whether their entries need testing.
void TreeQuery::plan() {
  const ValueCodes& codes = tree_.codes_;
  const double lowest = codes.value(0), highest = codes.value(codes.count() - 1);
  if (!(q_ >= lowest && q_ <= highest) || header_.record_count == 0 || !std::isfinite(q_)) return;
  const bool exact = codes.exact();
  const uint32_t k_low = codes.lower(q_), k_high = codes.upper(q_);
  const bool groups = header_.variant != TreeVariant::normal;
  const TreeShape shape = TreeShape::make(codes.count());
  uint32_t p = shape.root;
  while (true) {
    const uint32_t level = TreeShape::level(p);
    if (p <= codes.count()) {
      ++stats_.nodes_visited;
      const NodeRecord n = tree_.node(p);
      const uint32_t c = p - 1;
      if (n.count > 0) {
        if (k_low < c) {
          // Low list prefix: entries whose lower code <= k_low.
          uint64_t prefix = 0, test_from = 0;
          for (uint64_t b = n.low_bucket_begin; b < n.low_bucket_begin + n.low_bucket_count; ++b) {
            const BucketRecord r = tree_.bucket(b);
            if (r.first_code > k_low) break;
            test_from = prefix;
            prefix = r.end;
            if (r.last_code < k_low || (exact && r.last_code == k_low)) test_from = prefix;
          }
          if (!exact && c == k_high) test_from = 0;  // upper codes equal to k_high cannot decide
          if (groups) {
            add_work(0, n.start, n.start + prefix, true);
          } else {
            add_work(0, n.start, n.start + test_from, false);
            add_work(0, n.start + test_from, n.start + prefix, true);
          }
        } else if (k_high > c) {
          uint64_t prefix = 0, test_from = 0;
          for (uint64_t b = n.high_bucket_begin; b < n.high_bucket_begin + n.high_bucket_count; ++b) {
            const BucketRecord r = tree_.bucket(b);
            if (r.first_code < k_high) break;
            test_from = prefix;
            prefix = r.end;
            if (r.last_code > k_high || (exact && r.last_code == k_high)) test_from = prefix;
          }
          if (!exact && c == k_low) test_from = 0;
          if (groups) {
            add_work(1, n.start, n.start + prefix, true);
          } else {
            add_work(1, n.start, n.start + test_from, false);
            add_work(1, n.start + test_from, n.start + prefix, true);
          }
        } else {
          // q is on this node's centre: every entry spans it.
          if (groups) {
            const uint64_t cb = n.start + n.constant_begin, ce = cb + n.constant_count;
            if (exact) {
              add_work(2, n.start, cb, true);
              add_work(3, cb, ce, false);
            } else {
              add_work(2, n.start, ce, true);
            }
            add_work(2, ce, n.start + n.count, true);
          } else {
            add_work(0, n.start, n.start + n.count, !exact);
          }
        }
      }
      if (k_low >= c && k_high <= c) break;  // case C: neither subtree can hold an active cell
      if (level == 0) break;
      p = k_low < c ? p - (1u << (level - 1)) : p + (1u << (level - 1));
    } else {
      if (level == 0) break;
      p -= 1u << (level - 1);
    }
  }
}

template <typename T>
void TreeQuery::execute(const WorkRange& w) {
  if (w.list == 3) constant_groups<T>(w.begin, w.end);
  else entries<T>(w.list, w.begin, w.end, w.test);
}

uint64_t TreeQuery::work_units(const WorkRange& w) const {
  const uint64_t n = w.end - w.begin;
  if (w.list == 3) return 2 * n;  // constant groups: eight stores each
  switch (header_.variant) {
    case TreeVariant::normal: return w.test ? 4 * n : n;
    case TreeVariant::compact: return uint64_t(record_edge_) * record_edge_ * record_edge_ * n;
    default: {
      const bool walked = header_.voxel_type != VoxelType::u8 || (walk_u8_orders_ && header_.variant == TreeVariant::ordered);
      return (walked ? 32 : 8) * n;
    }
  }
}

namespace {

// Below this much work (about 30 us) a second thread costs more than it saves: waking a worker
// takes tens of microseconds here.
constexpr uint64_t kSerialWorkUnits = 16384;
// Pieces: about this many per thread, so that a thread that starts late (or is descheduled)
// still gets its share, and at least kMinPieceUnits each, so that taking a piece stays cheap.
constexpr uint64_t kPiecesPerThread = 8, kMinPieceUnits = 2048;

uint32_t helper_threads(const QueryOptions& options) {
  if (options.threads == 1) return 0;
  size_t n = std::min<size_t>(size_t(tbb::this_task_arena::max_concurrency()),
                              tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism));
  if (options.threads > 1) n = std::min<size_t>(n, size_t(options.threads));
  return n > 1 ? uint32_t(n - 1) : 0;
}

}  // namespace

uint32_t query_thread_slots(const QueryOptions& options) { return 1 + helper_threads(options); }

QueryStats IntervalTree::query(const Volume& volume, double isovalue, const ActiveCellSink& sink,
                                const QueryOptions& options) const {
  return run_query(volume, isovalue, &sink, nullptr, options);
}

QueryStats IntervalTree::query_per_thread(const Volume& volume, double isovalue, const ActiveCellSlotSink& sink,
                                          const QueryOptions& options) const {
  return run_query(volume, isovalue, nullptr, &sink, options);
}

QueryStats IntervalTree::run_query(const Volume& volume, double isovalue, const ActiveCellSink* sink,
                                   const ActiveCellSlotSink* slot_sink, const QueryOptions& options) const {
  const auto start = std::chrono::steady_clock::now();
  check_volume(volume);
  // A range-limited tree lacks cells active only outside its range: refuse rather than answer short.
  if ((header_.flags & kTreeFlagRangeLimited) && !(isovalue >= header_.range_low && isovalue <= header_.range_high)) {
    char text[160];
    std::snprintf(text, sizeof text, ": isovalue %.17g is outside [%.17g, %.17g], the range this tree was built for",
                  isovalue, header_.range_low, header_.range_high);
    throw Error(path() + text, 2);
  }
  // The descent is planned on this thread; its ranges are then read here alone, or, with several
  // threads and enough work, cut into pieces of about equal work that the threads take in turn
  // (an atomic counter) while this thread starts on them at once, so a worker that wakes late
  // takes less and a small query loses nothing. Each thread has its own query state (brick views,
  // output batch).
  TreeQuery main(*this, volume, isovalue, options);
  main.plan();
  const uint32_t helpers = helper_threads(options);
  uint64_t total = 0;
  for (const TreeQuery::WorkRange& w : main.work()) total += main.work_units(w);
  auto finish = [&](QueryStats stats) {
    stats.isovalue = isovalue;
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return stats;
  };
  if (helpers == 0 || (options.split_records == 0 && total < kSerialWorkUnits)) {
    main.deliver_to(sink, slot_sink, 0, nullptr, nullptr);
    dispatch_voxel_type(header_.voxel_type, [&](auto tag) {
      for (const TreeQuery::WorkRange& w : main.work()) main.execute<decltype(tag)>(w);
    });
    main.finish();
    return finish(main.stats());
  }
  std::vector<TreeQuery::WorkRange> pieces;
  {
    const uint64_t piece_units = std::max(kMinPieceUnits, total / (kPiecesPerThread * (helpers + 1)));
    for (const TreeQuery::WorkRange& w : main.work()) {
      const uint64_t per_record = std::max<uint64_t>(1, main.work_units({w.list, 0, 1, w.test}));
      const uint64_t records = options.split_records ? options.split_records : std::max<uint64_t>(1, piece_units / per_record);
      for (uint64_t b = w.begin; b < w.end; b += records) pieces.push_back({w.list, b, std::min(w.end, b + records), w.test});
    }
  }
  std::atomic<size_t> next{0};
  std::vector<QueryStats> helper_stats(helpers);
  // One sink: called through the mailbox (BatchMailbox); a sink per thread: by each thread itself.
  std::optional<BatchMailbox> mailbox;
  if (sink) mailbox.emplace(*sink);
  BatchMailbox* const box = mailbox ? &*mailbox : nullptr;
  // Takes pieces until none is left; stops everyone on an error (a corrupt reference, a sink
  // that throws), which tbb hands to the wait below.
  auto take_pieces = [&](TreeQuery& q, bool caller) {
    try {
      dispatch_voxel_type(header_.voxel_type, [&](auto tag) {
        for (size_t i; (i = next.fetch_add(1, std::memory_order_relaxed)) < pieces.size();) {
          q.execute<decltype(tag)>(pieces[i]);
          if (caller && box && box->queued()) box->drain(false);
        }
      });
      q.finish();
    } catch (...) {
      next.store(pieces.size(), std::memory_order_relaxed);
      throw;
    }
  };
  tbb::task_group group;
  const uint32_t spawned = uint32_t(std::min<size_t>(helpers, pieces.size() - 1));
  for (uint32_t h = 0; h < spawned; ++h)
    group.run([&, h] {
      // Entered before taking a piece: the caller waits for the batches of every helper that took one.
      struct Entered {
        BatchMailbox* box;
        explicit Entered(BatchMailbox* b) : box(b) {
          if (box) box->enter();
        }
        ~Entered() {
          if (box) box->leave();
        }
      } entered(box);
      if (next.load(std::memory_order_relaxed) >= pieces.size()) return;  // all taken already
      TreeQuery q(*this, volume, isovalue, options);
      q.deliver_to(nullptr, slot_sink, h + 1, box, nullptr);
      take_pieces(q, false);
      helper_stats[h] = q.stats();
    });
  main.deliver_to(sink, slot_sink, 0, nullptr, box);
  std::exception_ptr error;
  try {
    take_pieces(main, true);
    if (box) box->drain(true);
  } catch (...) {
    error = std::current_exception();
    next.store(pieces.size(), std::memory_order_relaxed);
    if (box) box->stop();  // helpers waiting to post go on (and drop their cells)
  }
  try {
    group.wait();
  } catch (...) {
    if (!error) error = std::current_exception();
  }
  if (error) std::rethrow_exception(error);
  QueryStats stats = main.stats();
  for (const QueryStats& h : helper_stats) {
    stats.active_cells += h.active_cells;
    stats.cells_tested += h.cells_tested;
    stats.entries += h.entries;
  }
  return finish(stats);
}

}  // namespace matryoshka
