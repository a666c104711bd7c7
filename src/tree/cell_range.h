// Value ranges of cells and 2x2x2 groups read from a brick: the one definition of "a cell's min
// and max" (over its 8 corner voxels) that trees, queries and brute force all share.
#pragma once
#include <algorithm>
#include <cstdint>

#include "volume/volume.h"

namespace matryoshka {

template <typename T>
struct CellRange {
  T min, max;
};

// Cells of one brick, addressed in brick-local voxel coordinates.
template <typename T>
struct BrickCells {
  const T* voxels;
  uint64_t row, slice;  // strides in voxels

  explicit BrickCells(const BrickView& view)
      : voxels(reinterpret_cast<const T*>(view.data)),
        row(view.extent[0]),
        slice(uint64_t(view.extent[0]) * view.extent[1]) {}

  CellRange<T> cell(uint64_t lx, uint64_t ly, uint64_t lz) const {
    const T* p = voxels + lz * slice + ly * row + lx;
    const T a = p[0], b = p[1], c = p[row], d = p[row + 1];
    const T e = p[slice], f = p[slice + 1], g = p[slice + row], h = p[slice + row + 1];
    const T mn = std::min(std::min(std::min(a, b), std::min(c, d)), std::min(std::min(e, f), std::min(g, h)));
    const T mx = std::max(std::max(std::max(a, b), std::max(c, d)), std::max(std::max(e, f), std::max(g, h)));
    return {mn, mx};
  }
};

// Calls f(x, y, z, range) for every cell a brick owns (cells [b*E, b*E+E) per axis, clipped to
// the volume's `cells`), in z, y, x order.
template <typename T, typename F>
inline void for_each_owned_cell(const BrickView& view, uint32_t edge, const Dims& cells, F&& f) {
  const BrickCells<T> bc(view);
  const auto o = view.origin;
  const uint64_t x1 = std::min<uint64_t>(o[0] + edge, cells[0]);
  const uint64_t y1 = std::min<uint64_t>(o[1] + edge, cells[1]);
  const uint64_t z1 = std::min<uint64_t>(o[2] + edge, cells[2]);
  for (uint64_t z = o[2]; z < z1; ++z)
    for (uint64_t y = o[1]; y < y1; ++y)
      for (uint64_t x = o[0]; x < x1; ++x) f(x, y, z, bc.cell(x - o[0], y - o[1], z - o[2]));
}

// The (up to) eight cells of group (gx, gy, gz) from the 3x3x3 voxel block they share.
// Cell k of a group is (2gx + (k & 1), 2gy + ((k >> 1) & 1), 2gz + (k >> 2)); `valid` has bit k set
// when that cell exists (groups at the far faces may be partial).
template <typename T>
struct GroupCells {
  CellRange<T> cells[8];
  uint8_t valid = 0;
};

template <typename T>
inline void read_group(const BrickView& view, uint64_t lx, uint64_t ly, uint64_t lz, bool has_x1, bool has_y1,
                       bool has_z1, GroupCells<T>& out) {
  const BrickCells<T> cells(view);
  out.valid = 0;
  for (int k = 0; k < 8; ++k) {
    const bool dx = k & 1, dy = (k >> 1) & 1, dz = k >> 2;
    if ((dx && !has_x1) || (dy && !has_y1) || (dz && !has_z1)) continue;
    out.cells[k] = cells.cell(lx + dx, ly + dy, lz + dz);
    out.valid |= uint8_t(1u << k);
  }
}

}  // namespace matryoshka
