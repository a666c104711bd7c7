// Layer insertion and traversal. A plane's key packs (outer, inner, surface) so an integer sort
// gives lexicographic in-plane order; the traversal walks runs of equal `outer` forwards or
// backwards and each run forwards or backwards, which serves all four direction-sign cases
// without re-sorting.
#include "layers/matryoshka_layers.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <string>

#include "core/error.h"

namespace matryoshka {

namespace {
constexpr int kSurfaceBits = 5;  // 32 surfaces
constexpr int kInnerBits = 27;
constexpr uint64_t kInnerMask = (1ull << kInnerBits) - 1;

// The in-plane axes of each plane orientation: (outer, inner).
constexpr int kOuterAxis[3] = {2, 2, 1};  // X planes: z then y; Y planes: z then x; Z planes: y then x
constexpr int kInnerAxis[3] = {1, 0, 0};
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
  return ((uint64_t(v[kOuterAxis[orientation]]) << kInnerBits | v[kInnerAxis[orientation]]) << kSurfaceBits) | surface;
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
    b.low[outer_axis] = uint32_t(keys.front() >> (kSurfaceBits + kInnerBits));
    b.high[outer_axis] = uint32_t(keys.back() >> (kSurfaceBits + kInnerBits));
    uint32_t lo = UINT32_MAX, hi = 0;
    for (uint64_t k : keys) {
      const uint32_t inner = uint32_t((k >> kSurfaceBits) & kInnerMask);
      lo = std::min(lo, inner), hi = std::max(hi, inner);
    }
    b.low[inner_axis] = lo;
    b.high[inner_axis] = hi;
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

void MatryoshkaLayers::visit_plane(uint64_t l, int plane, Vec3 d, std::vector<CellVisit>& out) const {
  const auto& keys = planes_[l * 6 + plane];
  if (keys.empty()) return;
  const int orientation = plane / 2;
  const int outer_axis = kOuterAxis[orientation], inner_axis = kInnerAxis[orientation];
  const bool outer_forward = d[outer_axis] >= 0, inner_forward = d[inner_axis] >= 0;
  const uint32_t fixed = (plane & 1) ? uint32_t(cells_[orientation] - 1 - l) : uint32_t(l);
  auto emit_range = [&](size_t begin, size_t end) {
    // [begin, end): one run of equal outer coordinate; within it, positions in inner order.
    auto visit_position = [&](size_t first, size_t last) {  // same position, several surfaces
      CellVisit v;
      const uint64_t position = keys[first] >> kSurfaceBits;
      uint32_t c[3];
      c[orientation] = fixed;
      c[outer_axis] = uint32_t(position >> kInnerBits);
      c[inner_axis] = uint32_t(position & kInnerMask);
      v.x = c[0];
      v.y = c[1];
      v.z = c[2];
      v.surfaces = 0;
      for (size_t k = first; k < last; ++k) v.surfaces |= 1u << (keys[k] & ((1u << kSurfaceBits) - 1));
      out.push_back(v);
    };
    if (inner_forward) {
      for (size_t i = begin; i < end;) {
        size_t j = i + 1;
        while (j < end && (keys[j] >> kSurfaceBits) == (keys[i] >> kSurfaceBits)) ++j;
        visit_position(i, j);
        i = j;
      }
    } else {
      for (size_t j = end; j > begin;) {
        size_t i = j - 1;
        while (i > begin && (keys[i - 1] >> kSurfaceBits) == (keys[j - 1] >> kSurfaceBits)) --i;
        visit_position(i, j);
        j = i;
      }
    }
  };
  auto outer_of = [&](size_t i) { return keys[i] >> (kSurfaceBits + kInnerBits); };
  if (outer_forward) {
    for (size_t i = 0; i < keys.size();) {
      size_t j = i + 1;
      while (j < keys.size() && outer_of(j) == outer_of(i)) ++j;
      emit_range(i, j);
      i = j;
    }
  } else {
    for (size_t j = keys.size(); j > 0;) {
      size_t i = j - 1;
      while (i > 0 && outer_of(i - 1) == outer_of(j - 1)) --i;
      emit_range(i, j);
      j = i;
    }
  }
}

uint64_t MatryoshkaLayers::entries_from(uint64_t first) const {
  return inner_entries_[std::min(first, layers_)];
}

void MatryoshkaLayers::traverse(Vec3 d, const std::function<void(std::span<const CellVisit>)>& visit,
                                const std::function<bool(uint64_t layer)>& enter) const {
  if (!finished_) throw Error("internal: layers traversed before finish()");
  const int near_x = d.x >= 0 ? kPlaneXLow : kPlaneXHigh, far_x = near_x ^ 1;
  const int near_y = d.y >= 0 ? kPlaneYLow : kPlaneYHigh, far_y = near_y ^ 1;
  const int near_z = d.z >= 0 ? kPlaneZLow : kPlaneZHigh, far_z = near_z ^ 1;
  std::vector<CellVisit> batch;
  auto flush = [&] {
    if (!batch.empty()) visit(std::span<const CellVisit>(batch.data(), batch.size()));
    batch.clear();
  };
  uint64_t inner_end = layers_;
  for (uint64_t l = 0; l < layers_; ++l) {
    if (enter) {
      flush();
      if (!enter(l)) {
        inner_end = l;
        break;
      }
    }
    visit_plane(l, near_x, d, batch);
    visit_plane(l, near_y, d, batch);
    visit_plane(l, near_z, d, batch);
    if (batch.size() > 8192) flush();
  }
  for (uint64_t l = inner_end; l-- > 0;) {
    visit_plane(l, far_z, d, batch);
    visit_plane(l, far_y, d, batch);
    visit_plane(l, far_x, d, batch);
    if (batch.size() > 8192) flush();
  }
  flush();
}

}  // namespace matryoshka
