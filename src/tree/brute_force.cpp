// Brute-force scans. The table scan tests 64 cells at a time into a bit mask (which the compiler
// vectorises), then walks the set bits, so the cost per inactive cell is a compare or two.
#include "tree/brute_force.h"

#include <tbb/parallel_for.h>

#include <emmintrin.h>

#include <bit>
#include <cmath>
#include <cstring>

#include "tree/cell_range.h"

namespace matryoshka {

uint64_t scan_volume_for_active_cells(const Volume& volume, double q, const ActiveCellSink& sink) {
  const Dims cells = volume.cell_dims();
  const BrickGrid& grid = volume.grid();
  uint64_t total = 0;
  std::vector<ActiveCell> batch;
  batch.reserve(4096);
  auto flush = [&] {
    if (!batch.empty()) {
      total += batch.size();
      sink(std::span<const ActiveCell>(batch.data(), batch.size()));
      batch.clear();
    }
  };
  dispatch_voxel_type(volume.type(), [&](auto tag) {
    using T = decltype(tag);
    for (uint64_t b = 0; b < grid.brick_count(); ++b)
      for_each_owned_cell<T>(volume.brick(b), grid.edge, cells, [&](uint64_t x, uint64_t y, uint64_t z, CellRange<T> r) {
        if (double(r.min) <= q && q <= double(r.max)) {
          batch.push_back({uint32_t(x), uint32_t(y), uint32_t(z)});
          if (batch.size() == 4096) flush();
        }
      });
  });
  flush();
  return total;
}

CellRangeTable::CellRangeTable(const Volume& volume) : type_(volume.type()), cells_(volume.cell_dims()) {
  const uint64_t n = cells_[0] * cells_[1] * cells_[2];
  const uint32_t vs = voxel_size(type_);
  minimum_.resize(n * vs);
  maximum_.resize(n * vs);
  const BrickGrid& grid = volume.grid();
  dispatch_voxel_type(type_, [&](auto tag) {
    using T = decltype(tag);
    T* mn = reinterpret_cast<T*>(minimum_.data());
    T* mx = reinterpret_cast<T*>(maximum_.data());
    tbb::parallel_for(uint64_t(0), grid.brick_count(), [&](uint64_t b) {
      for_each_owned_cell<T>(volume.brick(b), grid.edge, cells_, [&](uint64_t x, uint64_t y, uint64_t z, CellRange<T> r) {
        const uint64_t i = (z * cells_[1] + y) * cells_[0] + x;
        mn[i] = r.min;
        mx[i] = r.max;
      });
    });
  });
}

namespace {

// The test as the type sees it: integer volumes compare against floor/ceil of q, exactly.
template <typename T>
void bounds(double q, T& low_bound, T& high_bound, bool& possible) {
  possible = true;
  if constexpr (std::is_integral_v<T>) {
    const double lo = std::floor(q), hi = std::ceil(q);
    if (lo < double(std::numeric_limits<T>::lowest()) || hi > double(std::numeric_limits<T>::max())) {
      possible = false;
      return;
    }
    low_bound = T(lo);   // active: min <= floor(q)
    high_bound = T(hi);  // and max >= ceil(q)
  } else {
    low_bound = T(q);
    high_bound = T(q);
    if (double(low_bound) != q) possible = false;  // q not representable: compare in double instead
  }
}

// Active-cell mask of 16 cells at a time with SSE2 (part of every x86-64), for u8 tables.
inline uint32_t active_mask16(const uint8_t* mn, const uint8_t* mx, __m128i lo, __m128i hi) {
  const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(mn));
  const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i*>(mx));
  const __m128i min_ok = _mm_cmpeq_epi8(_mm_min_epu8(a, lo), a);  // a <= lo
  const __m128i max_ok = _mm_cmpeq_epi8(_mm_max_epu8(b, hi), b);  // b >= hi
  return uint32_t(_mm_movemask_epi8(_mm_and_si128(min_ok, max_ok)));
}

// Scans rows of `row` cells; emit(row_index, x) for each active cell.
template <typename T, typename Emit>
uint64_t scan_typed(const T* mn, const T* mx, uint64_t n, uint64_t row, double q, Emit&& emit) {
  T lo{}, hi{};
  bool possible;
  bounds<T>(q, lo, hi, possible);
  uint64_t count = 0;
  const uint64_t rows = row ? n / row : 0;
  for (uint64_t r = 0; r < rows; ++r) {
    const T* a = mn + r * row;
    const T* b = mx + r * row;
    uint64_t x = 0;
    if constexpr (std::is_same_v<T, uint8_t>) {
      if (possible) {
        const __m128i vlo = _mm_set1_epi8(char(lo)), vhi = _mm_set1_epi8(char(hi));
        for (; x + 64 <= row; x += 64) {
          uint64_t mask = uint64_t(active_mask16(a + x, b + x, vlo, vhi)) |
                          uint64_t(active_mask16(a + x + 16, b + x + 16, vlo, vhi)) << 16 |
                          uint64_t(active_mask16(a + x + 32, b + x + 32, vlo, vhi)) << 32 |
                          uint64_t(active_mask16(a + x + 48, b + x + 48, vlo, vhi)) << 48;
          while (mask) {
            const int k = std::countr_zero(mask);
            mask &= mask - 1;
            ++count;
            emit(r, x + uint64_t(k));
          }
        }
      }
    }
    if (possible) {
      for (; x + 64 <= row; x += 64) {
        uint64_t mask = 0;
        for (int k = 0; k < 64; ++k) mask |= uint64_t((a[x + k] <= lo) & (b[x + k] >= hi)) << k;
        while (mask) {
          const int k = std::countr_zero(mask);
          mask &= mask - 1;
          ++count;
          emit(r, x + uint64_t(k));
        }
      }
      for (; x < row; ++x)
        if (a[x] <= lo && b[x] >= hi) ++count, emit(r, x);
    } else {
      for (; x < row; ++x)
        if (double(a[x]) <= q && q <= double(b[x])) ++count, emit(r, x);
    }
  }
  return count;
}

}  // namespace

uint64_t CellRangeTable::scan(double q, const ActiveCellSink& sink) const {
  const uint64_t n = cells_[0] * cells_[1] * cells_[2];
  std::vector<ActiveCell> batch;
  batch.reserve(4096);
  // Row r of the table is (y, z) = (r % cells_y, r / cells_y); track it incrementally.
  uint64_t last_row = ~0ull;
  uint32_t row_y = 0, row_z = 0;
  auto emit = [&](uint64_t r, uint64_t x) {
    if (r != last_row) {
      last_row = r;
      row_y = uint32_t(r % cells_[1]);
      row_z = uint32_t(r / cells_[1]);
    }
    batch.push_back({uint32_t(x), row_y, row_z});
    if (batch.size() == 4096) {
      sink(std::span<const ActiveCell>(batch.data(), batch.size()));
      batch.clear();
    }
  };
  const uint64_t total = dispatch_voxel_type(type_, [&](auto tag) {
    using T = decltype(tag);
    return scan_typed<T>(reinterpret_cast<const T*>(minimum_.data()), reinterpret_cast<const T*>(maximum_.data()), n,
                         cells_[0], q, emit);
  });
  if (!batch.empty()) sink(std::span<const ActiveCell>(batch.data(), batch.size()));
  return total;
}

uint64_t CellRangeTable::count(double q) const {
  const uint64_t n = cells_[0] * cells_[1] * cells_[2];
  return dispatch_voxel_type(type_, [&](auto tag) {
    using T = decltype(tag);
    return scan_typed<T>(reinterpret_cast<const T*>(minimum_.data()), reinterpret_cast<const T*>(maximum_.data()), n,
                         cells_[0], q, [](uint64_t, uint64_t) {});
  });
}

}  // namespace matryoshka
