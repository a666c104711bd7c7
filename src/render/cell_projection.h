// Binning's first step for many cells at once: each cell's projected bounding box as the pixel
// centres it covers. The same arithmetic for every cell, so written over arrays for the
// vectoriser, with an AVX-512 and an AVX2 build picked at run time (as pixel_batch.h).
#pragma once
#include <array>
#include <cstddef>
#include <cstdint>

#include "layers/matryoshka_layers.h"
#include "render/camera.h"
#include "render/cube_hull.h"

namespace matryoshka {

// What stays the same for every cell of a frame: the screen position of corner (0, 0, 0) of the
// grid, the screen axes per unit step along x, y and z, the unit cube's hull and the image size.
struct CellProjection {
  double a0 = 0, b0 = 0;
  double ax = 0, ay = 0, az = 0, bx = 0, by = 0, bz = 0;
  double min_a = 0, max_a = 0, min_b = 0, max_b = 0;
  double width = 0, height = 0;
  CellProjection(const Camera& camera, const CubeHull& hull);
};

// For cells[0, n): the pixel centres i + 0.5 in [a + min_a, a + max_a] (a the cell corner's
// screen position), and the same for j, widened by 1e-9 of a pixel, clamped onto the image:
// out[k] = {i0, i1, j0, j1}, or {1, 0, 1, 0} when the box covers no pixel centre on the image.
// Returns how many covered none. Every build gives the same boxes as the baseline one.
uint64_t project_cells(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out);
uint64_t project_cells_baseline(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out);
uint64_t project_cells_avx2(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out);
uint64_t project_cells_avx512(const CellProjection& p, const CellVisit* cells, size_t n, std::array<int32_t, 4>* out);

}  // namespace matryoshka
