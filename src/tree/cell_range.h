// Value ranges of cells and 2x2x2 groups read from a brick: the one definition of "a cell's min
// and max" (over its 8 corner voxels) that trees, queries and brute force all share.
#pragma once
#include <emmintrin.h>

#include <algorithm>
#include <cstdint>
#include <cstring>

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
  // The 3x3x3 voxels the eight cells share (the far plane repeats the near one where a partial
  // group has no second cell), reduced pairwise along x, then y, then z: 27 loads, not 64.
  const T* base = reinterpret_cast<const T*>(view.data);
  const uint64_t row = view.extent[0], slice = uint64_t(view.extent[0]) * view.extent[1];
  const uint64_t xs[3] = {lx, lx + 1, lx + (has_x1 ? 2 : 1)};
  const uint64_t ys[3] = {ly, ly + 1, ly + (has_y1 ? 2 : 1)};
  const uint64_t zs[3] = {lz, lz + 1, lz + (has_z1 ? 2 : 1)};
  T lo_x[3][3][2], hi_x[3][3][2];
  for (int k = 0; k < 3; ++k)
    for (int j = 0; j < 3; ++j) {
      const T* p = base + zs[k] * slice + ys[j] * row;
      const T a = p[xs[0]], b = p[xs[1]], c = p[xs[2]];
      lo_x[k][j][0] = std::min(a, b), hi_x[k][j][0] = std::max(a, b);
      lo_x[k][j][1] = std::min(b, c), hi_x[k][j][1] = std::max(b, c);
    }
  T lo_y[3][2][2], hi_y[3][2][2];
  for (int k = 0; k < 3; ++k)
    for (int j = 0; j < 2; ++j)
      for (int i = 0; i < 2; ++i) {
        lo_y[k][j][i] = std::min(lo_x[k][j][i], lo_x[k][j + 1][i]);
        hi_y[k][j][i] = std::max(hi_x[k][j][i], hi_x[k][j + 1][i]);
      }
  out.valid = 0;
  for (int c = 0; c < 8; ++c) {
    const int dx = c & 1, dy = (c >> 1) & 1, dz = c >> 2;
    if ((dx && !has_x1) || (dy && !has_y1) || (dz && !has_z1)) continue;
    out.cells[c] = {std::min(lo_y[dz][dy][dx], lo_y[dz + 1][dy][dx]), std::max(hi_y[dz][dy][dx], hi_y[dz + 1][dy][dx])};
    out.valid |= uint8_t(1u << c);
  }
}

// u8 groups of 8 whole cells, vectorised: bit k of the result is set when cell k (k = dx + 2 dy +
// 4 dz) has min <= low and max >= high. `p` is the group's first voxel; the 3x3x3 voxels are read
// as nine 3-byte rows, one row per 32-bit lane, and reduced with byte-wise min/max along x, y and
// then z for both cell layers at once, so the test and the mask are one compare and one movemask
// for all eight cells: what makes the grouped trees' per-entry test cheap for 8-bit volumes.
// `FourByteRows`: each row may be read as 4 bytes (the fourth lies inside the brick).
template <bool FourByteRows>
inline uint32_t full_group_active_mask_u8(const uint8_t* p, uint64_t row, uint64_t slice, __m128i q_low,
                                          __m128i q_high) {
  auto load_row = [&](const uint8_t* r) -> int {
    uint32_t v;
    if constexpr (FourByteRows) {
      std::memcpy(&v, r, 4);
    } else {
      uint16_t two;
      std::memcpy(&two, r, 2);
      v = uint32_t(two) | uint32_t(r[2]) << 16;
    }
    return int(v);
  };
  __m128i lo_y[3], hi_y[3];
  for (int z = 0; z < 3; ++z) {
    const uint8_t* s = p + z * slice;
    // Lanes are the three rows of slice z; bytes 0, 1 of a lane become the x-pairs (0,1), (1,2).
    const __m128i r = _mm_setr_epi32(load_row(s), load_row(s + row), load_row(s + 2 * row), 0);
    const __m128i shifted = _mm_srli_epi32(r, 8);
    const __m128i lo_x = _mm_min_epu8(r, shifted), hi_x = _mm_max_epu8(r, shifted);
    // Lanes 0 and 1 become the row pairs (0,1) and (1,2).
    lo_y[z] = _mm_min_epu8(lo_x, _mm_srli_si128(lo_x, 4));
    hi_y[z] = _mm_max_epu8(hi_x, _mm_srli_si128(hi_x, 4));
  }
  // Lanes dy + 2 dz: layer dz of cells from slices dz and dz + 1.
  const __m128i mn = _mm_min_epu8(_mm_unpacklo_epi64(lo_y[0], lo_y[1]), _mm_unpacklo_epi64(lo_y[1], lo_y[2]));
  const __m128i mx = _mm_max_epu8(_mm_unpacklo_epi64(hi_y[0], hi_y[1]), _mm_unpacklo_epi64(hi_y[1], hi_y[2]));
  // min <= low and max >= high  <=>  both saturating differences (min - low, high - max) are 0.
  const __m128i off = _mm_or_si128(_mm_subs_epu8(mn, q_low), _mm_subs_epu8(q_high, mx));
  uint32_t m = uint32_t(_mm_movemask_epi8(_mm_cmpeq_epi8(off, _mm_setzero_si128()))) & 0x3333u;  // bit 4 lane + dx
  m = (m | (m >> 2)) & 0x0F0Fu;
  return (m | (m >> 4)) & 0xFFu;
}

}  // namespace matryoshka
