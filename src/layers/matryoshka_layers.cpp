// Layer insertion and traversal. A plane's key packs its cell's in-plane position in blocks of
// kBlock x kBlock cells: (outer block, inner block, outer offset, inner offset, surface), so an
// integer sort gives block-major order, row by row within a block. The traversal walks runs of
// equal prefix (block rows, blocks, rows) forwards or backwards, which serves all four
// direction-sign cases without re-sorting, and can leave a whole block out before decoding it.
//
// Block-major order is as front to back as row-major order: if cell B lies on or beyond cell A
// along both in-plane axes (the only way A can occlude B within a plane), B's block does too, so
// B comes later whether it shares A's block or not.
#include "layers/matryoshka_layers.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <string>

#include "core/error.h"

namespace matryoshka {

namespace {
constexpr int kSurfaceBits = 5;  // 32 surfaces
constexpr int kBlockBits = 3;    // blocks of 8 x 8 cells of a plane
constexpr int kHighBits = 27 - kBlockBits;
constexpr uint64_t kBlockMask = (1ull << kBlockBits) - 1;
constexpr uint64_t kHighMask = (1ull << kHighBits) - 1;
// Shifts of each field in a key, and of the prefixes the traversal groups by.
constexpr int kInnerLowShift = kSurfaceBits;
constexpr int kOuterLowShift = kInnerLowShift + kBlockBits;
constexpr int kInnerHighShift = kOuterLowShift + kBlockBits;
constexpr int kOuterHighShift = kInnerHighShift + kHighBits;

// The in-plane axes of each plane orientation: (outer, inner).
constexpr int kOuterAxis[3] = {2, 2, 1};  // X planes: z then y; Y planes: z then x; Z planes: y then x
constexpr int kInnerAxis[3] = {1, 0, 0};

inline uint32_t outer_of_key(uint64_t k) {
  return uint32_t(((k >> kOuterHighShift) << kBlockBits) | ((k >> kOuterLowShift) & kBlockMask));
}
inline uint32_t inner_of_key(uint64_t k) {
  return uint32_t((((k >> kInnerHighShift) & kHighMask) << kBlockBits) | ((k >> kInnerLowShift) & kBlockMask));
}

// Calls f(begin, end) for each run of keys with equal key >> shift in [begin, end), the runs in
// key order or in reverse.
template <typename F>
inline void for_each_run(const uint64_t* keys, size_t begin, size_t end, int shift, bool forward, F&& f) {
  if (forward) {
    for (size_t i = begin; i < end;) {
      const uint64_t prefix = keys[i] >> shift;
      size_t j = i + 1;
      while (j < end && (keys[j] >> shift) == prefix) ++j;
      f(i, j);
      i = j;
    }
  } else {
    for (size_t j = end; j > begin;) {
      const uint64_t prefix = keys[j - 1] >> shift;
      size_t i = j - 1;
      while (i > begin && (keys[i - 1] >> shift) == prefix) --i;
      f(i, j);
      j = i;
    }
  }
}
}  // namespace

MatryoshkaLayers::MatryoshkaLayers(const Dims& cells) : cells_(cells) {
  for (int a = 0; a < 3; ++a)
    if (cells[a] >= kMaxCellsPerAxis) throw Error("volume too large for the layer keys (2^27 cells per axis)");
  const uint64_t m = std::min({cells[0], cells[1], cells[2]});
  layers_ = (m + 1) / 2;
  planes_.resize(layers_ * 6);
}

uint64_t MatryoshkaLayers::layer_of(const ActiveCell& c, const Dims& n) {
  const uint64_t low = std::min({uint64_t(c.x), uint64_t(c.y), uint64_t(c.z)});
  const uint64_t high = std::min({n[0] - 1 - c.x, n[1] - 1 - c.y, n[2] - 1 - c.z});
  return std::min(low, high);
}

int MatryoshkaLayers::plane_of(const ActiveCell& c, const Dims& n, uint64_t l) {
  if (c.x == l) return kPlaneXLow;
  if (c.x == n[0] - 1 - l) return kPlaneXHigh;
  if (c.y == l) return kPlaneYLow;
  if (c.y == n[1] - 1 - l) return kPlaneYHigh;
  if (c.z == l) return kPlaneZLow;
  return kPlaneZHigh;
}

uint64_t MatryoshkaLayers::key(const ActiveCell& c, int plane, uint32_t surface) const {
  const uint32_t v[3] = {c.x, c.y, c.z};
  const int orientation = plane / 2;
  const uint64_t outer = v[kOuterAxis[orientation]], inner = v[kInnerAxis[orientation]];
  return (outer >> kBlockBits) << kOuterHighShift | (inner >> kBlockBits) << kInnerHighShift |
         (outer & kBlockMask) << kOuterLowShift | (inner & kBlockMask) << kInnerLowShift | surface;
}

void MatryoshkaLayers::insert(const ActiveCell& c, uint32_t surface) {
  const uint64_t l = layer_of(c, cells_);
  const int plane = plane_of(c, cells_, l);
  planes_[l * 6 + plane].push_back(key(c, plane, surface));
  finished_ = false;
}

void MatryoshkaLayers::insert(std::span<const ActiveCell> cells, uint32_t surface) {
  if (surface >= kMaxSurfaces) throw Error("at most 32 isosurfaces per scene");
  for (const ActiveCell& c : cells) insert(c, surface);
}

void MatryoshkaLayers::prepare_slots(uint32_t slots) {
  if (slots > 1 && slot_planes_.size() < slots - 1) slot_planes_.resize(slots - 1);
  for (auto& s : slot_planes_)
    if (s.size() != planes_.size()) s.resize(planes_.size());
  finished_ = false;
}

void MatryoshkaLayers::insert(std::span<const ActiveCell> cells, uint32_t surface, uint32_t slot) {
  if (surface >= kMaxSurfaces) throw Error("at most 32 isosurfaces per scene");
  if (slot > 0 && (slot > slot_planes_.size() || slot_planes_[slot - 1].size() != planes_.size()))
    throw Error("MatryoshkaLayers: insert into slot " + std::to_string(slot) + " without prepare_slots");
  auto& planes = slot == 0 ? planes_ : slot_planes_[slot - 1];
  for (const ActiveCell& c : cells) {
    const uint64_t l = layer_of(c, cells_);
    const int plane = plane_of(c, cells_, l);
    planes[l * 6 + plane].push_back(key(c, plane, surface));
  }
}

void MatryoshkaLayers::finish() {
  tbb::parallel_for(size_t(0), planes_.size(), [&](size_t i) {
    auto& p = planes_[i];
    for (auto& slot : slot_planes_) {
      p.insert(p.end(), slot[i].begin(), slot[i].end());
      std::vector<uint64_t>().swap(slot[i]);
    }
    std::sort(p.begin(), p.end());
    p.erase(std::unique(p.begin(), p.end()), p.end());
    p.shrink_to_fit();
  });
  // Bounding boxes of each plane's cells, then of each layer, then of every layer from l inwards:
  // what the renderer's layer-level occlusion test projects (far tighter than the layer's box
  // when the surface does not fill the volume).
  std::vector<CellBox> plane_boxes(planes_.size());
  tbb::parallel_for(size_t(0), planes_.size(), [&](size_t i) {
    const auto& keys = planes_[i];
    if (keys.empty()) return;
    const uint64_t l = i / 6;
    const int plane = int(i % 6), orientation = plane / 2;
    const int outer_axis = kOuterAxis[orientation], inner_axis = kInnerAxis[orientation];
    CellBox& b = plane_boxes[i];
    const uint32_t fixed = (plane & 1) ? uint32_t(cells_[orientation] - 1 - l) : uint32_t(l);
    b.low[orientation] = b.high[orientation] = fixed;
    uint32_t outer_lo = UINT32_MAX, outer_hi = 0, inner_lo = UINT32_MAX, inner_hi = 0;
    for (uint64_t k : keys) {
      const uint32_t outer = outer_of_key(k), inner = inner_of_key(k);
      outer_lo = std::min(outer_lo, outer), outer_hi = std::max(outer_hi, outer);
      inner_lo = std::min(inner_lo, inner), inner_hi = std::max(inner_hi, inner);
    }
    b.low[outer_axis] = outer_lo;
    b.high[outer_axis] = outer_hi;
    b.low[inner_axis] = inner_lo;
    b.high[inner_axis] = inner_hi;
  });
  inner_boxes_.assign(layers_ + 1, CellBox{});
  inner_entries_.assign(layers_ + 1, 0);
  for (uint64_t l = layers_; l-- > 0;) {
    CellBox b = inner_boxes_[l + 1];
    uint64_t n = inner_entries_[l + 1];
    for (int p = 0; p < 6; ++p) b.merge(plane_boxes[l * 6 + p]), n += planes_[l * 6 + p].size();
    inner_boxes_[l] = b;
    inner_entries_[l] = n;
  }
  finished_ = true;
}

uint64_t MatryoshkaLayers::entries() const {
  uint64_t n = 0;
  for (const auto& p : planes_) n += p.size();
  return n;
}

uint64_t MatryoshkaLayers::bytes() const {
  uint64_t n = planes_.capacity() * sizeof(std::vector<uint64_t>);
  for (const auto& p : planes_) n += p.capacity() * sizeof(uint64_t);
  return n;
}

uint64_t MatryoshkaLayers::visit_plane(uint64_t l, int plane, Vec3 d, VisitList& out,
                                       const BlockFilter& keep_block, bool far) const {
  const auto& list = planes_[l * 6 + plane];
  if (list.empty()) return 0;
  const uint64_t* keys = list.data();
  const int orientation = plane / 2;
  const int outer_axis = kOuterAxis[orientation], inner_axis = kInnerAxis[orientation];
  const bool outer_forward = d[outer_axis] >= 0, inner_forward = d[inner_axis] >= 0;
  // With both in-plane directions of one sign the visit order is the key order or its reverse at
  // every level, so blocks are runs of one prefix and a block's keys are walked straight through.
  const bool same_sign = outer_forward == inner_forward;
  const uint32_t fixed = (plane & 1) ? uint32_t(cells_[orientation] - 1 - l) : uint32_t(l);
  uint64_t skipped = 0;
  // Appends the cells of keys [begin, end) walked forwards or backwards; keys of one position
  // (several surfaces) are neighbours and make one visit. `out` grows once per plane.
  const size_t base = out.size();
  out.resize(base + list.size());
  CellVisit* v = out.data() + base;
  size_t n = 0;
  static_assert(kOuterAxis[0] == 2 && kInnerAxis[0] == 1 && kOuterAxis[1] == 2 && kInnerAxis[1] == 0 &&
                kOuterAxis[2] == 1 && kInnerAxis[2] == 0, "emit's selects follow the planes' axes");
  auto emit = [&](size_t begin, size_t end, bool forward) {
    // The output and its count in locals: stores through the output could alias the captured
    // ones, which the compiler then reloaded at every key. The coordinates are picked by the
    // plane's orientation (kOuterAxis, kInnerAxis) with selects, not written to an array indexed
    // by axis and read back.
    CellVisit* const visits = v;
    size_t count = n;
    uint64_t last_position = ~0ull;
    uint32_t surfaces = 0;  // the last visit's, kept in a register
    for (size_t m = 0; m < end - begin; ++m) {
      const uint64_t k = keys[forward ? begin + m : end - 1 - m];
      // Another surface of the last position rewrites that visit (the same coordinates) with
      // both surfaces, without a branch: where several surfaces are drawn, which positions have
      // more than one is random. (Reading the surfaces back from the visit stalled on its store.)
      const bool same = (k >> kSurfaceBits) == last_position;
      count -= same;
      surfaces = (same ? surfaces : 0u) | 1u << (k & ((1u << kSurfaceBits) - 1));
      last_position = k >> kSurfaceBits;
      const uint32_t outer = outer_of_key(k), inner = inner_of_key(k);
      visits[count++] = {orientation == 0 ? fixed : inner, orientation == 0 ? inner : orientation == 1 ? fixed : outer,
                         orientation == 2 ? fixed : outer, surfaces};
    }
    n = count;
  };
  auto visit_block = [&](size_t begin, size_t end) {
    if (keep_block) {
      // The block's box: its rows are sorted, so the outer range is the first and last key's;
      // along the inner axis the block's full width (a looser box only tests more pixels).
      CellBox box;
      box.low[orientation] = box.high[orientation] = fixed;
      box.low[outer_axis] = outer_of_key(keys[begin]);
      box.high[outer_axis] = outer_of_key(keys[end - 1]);
      box.low[inner_axis] = inner_of_key(keys[begin]) & ~uint32_t(kBlockMask);
      box.high[inner_axis] = std::min<uint64_t>(box.low[inner_axis] + kBlockMask, cells_[inner_axis] - 1);
      if (!keep_block(box, far)) {
        skipped += end - begin;
        return;
      }
    }
    if (same_sign) {
      emit(begin, end, outer_forward);
      return;
    }
    for_each_run(keys, begin, end, kOuterLowShift, outer_forward,
                 [&](size_t row_begin, size_t row_end) { emit(row_begin, row_end, inner_forward); });
  };
  if (same_sign) {
    for_each_run(keys, 0, list.size(), kInnerHighShift, outer_forward, visit_block);
  } else {
    for_each_run(keys, 0, list.size(), kOuterHighShift, outer_forward, [&](size_t row_begin, size_t row_end) {
      for_each_run(keys, row_begin, row_end, kInnerHighShift, inner_forward, visit_block);
    });
  }
  out.resize(base + n);
  return skipped;
}

uint64_t MatryoshkaLayers::entries_from(uint64_t first) const {
  return inner_entries_[std::min(first, layers_)];
}

uint64_t MatryoshkaLayers::traverse(Vec3 d, VisitList& out, const std::function<void(bool far_next)>& progress,
                                    const std::function<bool(uint64_t layer)>& enter, const BlockFilter& keep_block) const {
  if (!finished_) throw Error("internal: layers traversed before finish()");
  const int near_x = d.x >= 0 ? kPlaneXLow : kPlaneXHigh, far_x = near_x ^ 1;
  const int near_y = d.y >= 0 ? kPlaneYLow : kPlaneYHigh, far_y = near_y ^ 1;
  const int near_z = d.z >= 0 ? kPlaneZLow : kPlaneZHigh, far_z = near_z ^ 1;
  uint64_t inner_end = layers_, skipped = 0;
  for (uint64_t l = 0; l < layers_; ++l) {
    if (enter && !enter(l)) {
      inner_end = l;
      break;
    }
    skipped += visit_plane(l, near_x, d, out, keep_block, false);
    skipped += visit_plane(l, near_y, d, out, keep_block, false);
    skipped += visit_plane(l, near_z, d, out, keep_block, false);
    progress(false);
  }
  progress(true);
  for (uint64_t l = inner_end; l-- > 0;) {
    skipped += visit_plane(l, far_z, d, out, keep_block, true);
    skipped += visit_plane(l, far_y, d, out, keep_block, true);
    skipped += visit_plane(l, far_x, d, out, keep_block, true);
    progress(false);
  }
  return skipped;
}

uint64_t MatryoshkaLayers::traverse(Vec3 d, const std::function<void(std::span<const CellVisit>)>& visit,
                                    const std::function<bool(uint64_t layer)>& enter, const BlockFilter& keep_block) const {
  VisitList batch;
  auto flush = [&] {
    if (!batch.empty()) visit(std::span<const CellVisit>(batch.data(), batch.size()));
    batch.clear();
  };
  std::function<bool(uint64_t)> enter_delivered;
  if (enter) enter_delivered = [&](uint64_t l) {
    flush();  // every earlier visit is delivered before enter(l)
    return enter(l);
  };
  const uint64_t skipped = traverse(
      d, batch, [&](bool far_next) {
        // Everything before the far planes is delivered before the first far block is tested.
        if (far_next || batch.size() > 8192) flush();
      },
      enter_delivered, keep_block);
  flush();
  return skipped;
}

}  // namespace matryoshka
