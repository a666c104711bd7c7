// The Matryoshka structure (paper, section 5.1): active cells of one or more isosurfaces in nested
// layers of six planes. Layer index = min over the cell's distances to the six faces of the cell
// grid; within a layer the X planes take a cell first, then Y, then Z. Each cell is stored once
// per surface as one 64-bit key, so the structure costs 8 bytes per active cell.
#pragma once
#include <algorithm>
#include <array>
#include <cstdint>
#include <functional>
#include <span>
#include <vector>

#include "core/uninitialised_allocator.h"
#include "render/vec3.h"
#include "tree/active_cell.h"
#include "volume/volume_format.h"

namespace matryoshka {

enum PlaneId : int { kPlaneXLow = 0, kPlaneXHigh, kPlaneYLow, kPlaneYHigh, kPlaneZLow, kPlaneZHigh };

// One visit of the traversal: a cell and the set of surfaces active in it (bit s = surface s).
struct CellVisit {
  uint32_t x, y, z;
  uint32_t surfaces;
};

// The traversal's output: it grows by a whole plane, then is cut back to what the plane emitted,
// and zeroing each plane's room first cost about 1.5% of aneurism's frames.
using VisitList = UninitialisedVector<CellVisit>;

// Cells [low, high] per axis; empty when low > high on an axis.
struct CellBox {
  std::array<uint32_t, 3> low{UINT32_MAX, UINT32_MAX, UINT32_MAX}, high{0, 0, 0};
  bool empty() const { return low[0] > high[0]; }
  void merge(const CellBox& o) {
    if (o.empty()) return;
    for (int a = 0; a < 3; ++a) low[a] = std::min(low[a], o.low[a]), high[a] = std::max(high[a], o.high[a]);
  }
};

class MatryoshkaLayers {
 public:
  static constexpr uint32_t kMaxSurfaces = 32;
  static constexpr uint32_t kMaxCellsPerAxis = 1u << 27;

  explicit MatryoshkaLayers(const Dims& cell_dims);

  uint64_t layer_count() const { return layers_; }
  // O(1): appends the cell to its plane's list.
  void insert(const ActiveCell& cell, uint32_t surface);
  void insert(std::span<const ActiveCell> cells, uint32_t surface);
  // Inserting from several threads at once (a query's threads, IntervalTree::query_per_thread):
  // after prepare_slots(n), insert(cells, surface, slot) with slot < n may run concurrently for
  // different slots (slot 0 is the plain insert's storage). finish() merges the slots; the result
  // is the same as inserting every cell through one thread.
  void prepare_slots(uint32_t slots);
  void insert(std::span<const ActiveCell> cells, uint32_t surface, uint32_t slot);
  // Sorts every plane for in-plane front-to-back order (done once per isovalue change, in parallel).
  void finish();

  uint64_t entries() const;       // (cell, surface) pairs stored
  uint64_t bytes() const;         // memory held by the lists
  uint64_t plane_size(uint64_t layer, int plane) const { return planes_[layer * 6 + plane].size(); }

  // Calls visit(batch) with cells in front-to-back order for parallel rays along `direction`
  // (index space): near planes of each layer from the outside in, then far planes from the inside
  // out; in each plane cells are ordered along the direction on both in-plane axes. Cells active
  // for several surfaces come as one visit.
  //
  // Layer-level occlusion (the paper's future work): when `enter` is given it is called before
  // the near planes of each layer l, after every earlier visit has been delivered; returning false
  // skips layer l and everything inside it (their near and far planes), because all of it lies in
  // layer l's box.
  //
  // Block-level occlusion: the cells of a plane come in blocks of up to 8 x 8 cells (block-major
  // order, as front to back as the row-major one). When `keep_block` is given it is called with
  // each block's cell box before the block is decoded (`far`: the block is in a far plane, and
  // every near plane has been delivered); returning false leaves the block's cells out.
  // Returns the (cell, surface) entries left out that way.
  using BlockFilter = std::function<bool(const CellBox& box, bool far)>;
  uint64_t traverse(Vec3 direction, const std::function<void(std::span<const CellVisit>)>& visit,
                    const std::function<bool(uint64_t layer)>& enter = {}, const BlockFilter& keep_block = {}) const;
  // The same order appended straight to `out`, the caller's buffer (no copy of each batch):
  // progress(far_next) is called after each layer's planes and once before the first far plane
  // (far_next true); the caller may take and clear what `out` holds there and in enter(l), but
  // not in keep_block, which runs while a plane is being appended to `out`.
  uint64_t traverse(Vec3 direction, VisitList& out, const std::function<void(bool far_next)>& progress,
                    const std::function<bool(uint64_t layer)>& enter = {}, const BlockFilter& keep_block = {}) const;
  // (cell, surface) entries of layers [first, layer_count()) (after finish()): what skipping from
  // `first` leaves out.
  uint64_t entries_from(uint64_t first) const;
  // Bounding box of the cells of layers [first, layer_count()) (after finish()).
  const CellBox& inner_box(uint64_t first) const { return inner_boxes_[std::min(first, layers_)]; }
  static uint64_t layer_of(const ActiveCell& c, const Dims& cells);
  static int plane_of(const ActiveCell& c, const Dims& cells, uint64_t layer);

 private:
  uint64_t key(const ActiveCell& c, int plane, uint32_t surface) const;
  uint64_t visit_plane(uint64_t layer, int plane, Vec3 direction, VisitList& out,
                       const BlockFilter& keep_block, bool far) const;

  Dims cells_;
  uint64_t layers_ = 0;
  std::vector<std::vector<uint64_t>> planes_;  // layer * 6 + plane
  std::vector<std::vector<std::vector<uint64_t>>> slot_planes_;  // slots 1.. of prepare_slots, merged by finish()
  std::vector<CellBox> inner_boxes_;           // per layer l: the box of layers l and inward
  std::vector<uint64_t> inner_entries_;        // per layer l: entries of layers l and inward
  bool finished_ = false;
};

}  // namespace matryoshka
