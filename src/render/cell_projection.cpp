// Cells' pixel boxes for binning, many at once (see cell_projection.h).
#include "render/cell_projection.h"

#include <algorithm>
#include <cmath>

#include "render/pixel_batch.h"  // the same run-time choice of build (pixel_batch_has_avx2 / avx512)

namespace matryoshka {

CellProjection::CellProjection(const Camera& camera, const CubeHull& hull) {
  const Vec3 zero{0, 0, 0};
  a0 = camera.screen_a(zero), b0 = camera.screen_b(zero);
  ax = camera.screen_x.x, ay = camera.screen_x.y, az = camera.screen_x.z;
  bx = camera.screen_y.x, by = camera.screen_y.y, bz = camera.screen_y.z;
  min_a = hull.min_a, max_a = hull.max_a, min_b = hull.min_b, max_b = hull.max_b;
  width = double(camera.width), height = double(camera.height);
}

namespace {

// Onto [lo, hi] as the instructions maxpd then minpd do it: a NaN becomes lo.
inline double clamp(double v, double lo, double hi) {
  const double above = v > lo ? v : lo;
  return above < hi ? above : hi;
}

// Straight-line code over the cells, in blocks small enough for the intermediate arrays to stay
// in registers or L1. Clamped onto [0, size] and [-1, size - 1] before the integer conversion:
// empty exactly when the rectangle covers no pixel centre on screen, and in range whatever the
// camera (a NaN clamps to the bound that empties the box).
__attribute__((always_inline)) inline uint64_t kernel(const CellProjection& p, const CellVisit* cells, size_t n,
                                                      std::array<int32_t, 4>* out) {
  constexpr double eps = 1e-9;
  constexpr size_t kBlock = 64;
  uint64_t empty_count = 0;
  for (size_t start = 0; start < n; start += kBlock) {
    const size_t m = std::min(kBlock, n - start);
    const CellVisit* c = cells + start;
    int32_t l0[kBlock], h0[kBlock], l1[kBlock], h1[kBlock];
    for (size_t k = 0; k < m; ++k) {
      const double x = double(c[k].x), y = double(c[k].y), z = double(c[k].z);
      const double a = p.a0 + p.ax * x + p.ay * y + p.az * z;
      const double b = p.b0 + p.bx * x + p.by * y + p.bz * z;
      const double la = std::ceil(a + p.min_a - 0.5 - eps), ha = std::floor(a + p.max_a - 0.5 + eps);
      const double lb = std::ceil(b + p.min_b - 0.5 - eps), hb = std::floor(b + p.max_b - 0.5 + eps);
      l0[k] = int32_t(clamp(la, 0.0, p.width));
      h0[k] = int32_t(clamp(ha, -1.0, p.width - 1));
      l1[k] = int32_t(clamp(lb, 0.0, p.height));
      h1[k] = int32_t(clamp(hb, -1.0, p.height - 1));
    }
    for (size_t k = 0; k < m; ++k) {
      const int32_t empty = int32_t(l0[k] > h0[k]) | int32_t(l1[k] > h1[k]);
      const int32_t keep = empty - 1;  // all ones when the box is kept
      out[start + k] = {(l0[k] & keep) | (1 & ~keep), h0[k] & keep, (l1[k] & keep) | (1 & ~keep), h1[k] & keep};
      empty_count += uint64_t(empty);
    }
  }
  return empty_count;
}

}  // namespace

uint64_t project_cells_baseline(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out) {
  return kernel(p, cells, n, out);
}
__attribute__((target("avx2"))) uint64_t project_cells_avx2(const CellProjection& p, const CellVisit* cells, size_t n,
                                                            std::array<int32_t, 4>* out) {
  return kernel(p, cells, n, out);
}
MATRYOSHKA_TARGET_AVX512 uint64_t project_cells_avx512(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out) {
  return kernel(p, cells, n, out);
}

uint64_t project_cells(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out) {
  if (pixel_batch_has_avx512()) return project_cells_avx512(p, cells, n, out);
  return pixel_batch_has_avx2() ? project_cells_avx2(p, cells, n, out) : project_cells_baseline(p, cells, n, out);
}

}  // namespace matryoshka
