// A mapped interval tree file and its query. Opening costs O(1) in the tree's size: the header and
// the small sections (nodes, buckets, code boundaries, chunk checksums) are checked, the reference
// arrays are checksummed a chunk at a time the first time a query touches them.
#pragma once
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "core/mapped_file.h"
#include "tree/active_cell.h"
#include "tree/tree_format.h"
#include "tree/value_codes.h"
#include "volume/volume.h"

namespace matryoshka {

struct QueryStats {
  double isovalue = 0;
  uint64_t active_cells = 0;   // delivered to the sink
  uint64_t cells_tested = 0;   // cells whose corners were read to decide
  uint64_t entries = 0;        // list entries visited (cells or groups)
  uint64_t nodes_visited = 0;
  double seconds = 0;
  nlohmann::json to_json() const;
};

struct QueryOptions {
  // 1: this thread only. 0: as many threads as TBB may use here (honouring a ThreadLimit).
  // N > 1: at most N. With several threads query() still calls its sink one thread at a time
  // (a costly sink, over a few ns a cell, on the calling thread only: the others hand it their
  // batches), but batches arrive in no fixed order; the set of cells is the same. A query too
  // small to gain from a second thread (a few tens of microseconds of work) runs on the calling
  // thread alone.
  int threads = 1;
  // With several threads: 0 shares the query out in pieces of about equal work, sized from the
  // query; N > 0 cuts it into pieces of at most N records and shares them out however small the
  // query is (tests use it to exercise the split on small volumes).
  uint64_t split_records = 0;
  // u8 ordered trees: walk each group's order bytes cell by cell, stopping early (fewer cells
  // read), instead of testing the whole group's 8 cells in SSE registers (less time here; see
  // `matryoshka bench trees`). Other voxel types always walk the orders.
  bool walk_u8_orders = false;
};

class IntervalTree {
 public:
  explicit IntervalTree(const std::string& path);
  ~IntervalTree();

  const TreeHeader& header() const { return header_; }
  const std::string& path() const { return file_.path(); }
  uint64_t file_size() const { return file_.size(); }
  TreeVariant variant() const { return header_.variant; }
  const ValueCodes& codes() const { return codes_; }
  uint64_t cell_count() const;

  // Throws an Error unless `volume` is the volume this tree was built from.
  void check_volume(const Volume& volume) const;
  // Streams every active cell for `isovalue` (closed convention: min <= q <= max) to `sink`, each once.
  QueryStats query(const Volume& volume, double isovalue, const ActiveCellSink& sink,
                   const QueryOptions& options = {}) const;
  // The same cells, but with several threads the sink is called concurrently, from each thread
  // that takes part with its own `slot` (0 <= slot < query_thread_slots(options), evaluated where
  // the query runs): calls with the same slot never overlap, so a caller can keep per-slot state
  // without locks. Nothing serialises the deliveries.
  QueryStats query_per_thread(const Volume& volume, double isovalue, const ActiveCellSlotSink& sink,
                              const QueryOptions& options = {}) const;
  // Verifies every chunk checksum now (reads the whole file).
  void verify_all() const;

 private:
  friend class TreeQuery;
  QueryStats run_query(const Volume& volume, double isovalue, const ActiveCellSink* sink,
                       const ActiveCellSlotSink* slot_sink, const QueryOptions& options) const;
  void ensure_verified(int section, uint64_t byte_begin, uint64_t byte_end) const;
  NodeRecord node(uint32_t position) const;
  BucketRecord bucket(uint64_t index) const;

  MappedFile file_;
  TreeHeader header_;
  ValueCodes codes_;
  uint64_t chunk_index_base_[kSectionCount] = {};
  mutable std::unique_ptr<std::atomic<uint8_t>[]> chunk_verified_;
  uint64_t chunk_total_ = 0;
};

bool is_tree_file(const std::string& path);

// How many threads (distinct slots) a query with `options` may use on this thread, under its
// ThreadLimit and task arena: at least 1.
uint32_t query_thread_slots(const QueryOptions& options);

}  // namespace matryoshka
