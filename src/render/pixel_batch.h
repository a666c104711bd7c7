// The front half of the per-pixel work of a run of cells, for many (pixel, cell) pairs at once:
// the clip of each pixel's ray to its cell, and for every surface the cell spans the cubic along
// the ray with a proof of "no root" (cubic_has_no_root). Most rays that enter an active cell miss
// its surface, so most pairs end here; the rest (the survivors) have their simple crossings
// solved together too (RootBatch, below) before they are shaded.
//
// Under a parallel projection all rays share one direction, so every pair runs the same
// straight-line code: written over arrays, the loop vectorises (an AVX-512 or AVX2 build of it is
// picked at run time where the CPU has it). Pairs come from several cells, because at the sizes that matter a
// cell covers only 2-3 pixels. The arithmetic is the scalar path's (CellShader::shade_pixel),
// operation for operation and without fused multiply-adds, so segments and survivors are bit for
// bit the same; the clip is the exact test of whether a ray meets a cell, so pixels need only lie
// in their cell's projected bounding box.
#pragma once
#include <cstdint>

#include "render/camera.h"
#include "render/cubic.h"
#include "volume/volume.h"

namespace matryoshka {

struct PixelBatch {
  static constexpr int kCapacity = 64;
  int count = 0;
  // In, per pair: the pixel; its cell's lowest corner; which of the cell's far faces are the
  // grid's last (bit a for axis a: the half-open cell is closed there); the surfaces the cell
  // spans; the cell's trilinear coefficients; and the caller's tag for the cell.
  int32_t i[kCapacity], j[kCapacity];
  double x[kCapacity], y[kCapacity], z[kCapacity];
  uint64_t last[kCapacity];
  uint64_t surfaces[kCapacity];
  double c[8][kCapacity];
  uint32_t tag[kCapacity];
  // Out: the ray segment inside the cell (its t, length and entry in cell-local coordinates) and
  // the surfaces whose crossing is not ruled out (0 when the ray misses the cell or all of them).
  double t0[kCapacity], length[kCapacity], ex[kCapacity], ey[kCapacity], ez[kCapacity];
  uint64_t candidates[kCapacity];
  // The exact method's cubic along each pair's segment for the first kCubicSurfaces surfaces
  // (Trilinear::along's bits; set where the surface is a candidate), which the survivors' solve
  // then need not form again. Slot kCubicSurfaces takes the other surfaces' and is never read.
  static constexpr int kCubicSurfaces = 2;
  double fa[kCubicSurfaces + 1][kCapacity], fb[kCubicSurfaces + 1][kCapacity], fc[kCubicSurfaces + 1][kCapacity],
      fd[kCubicSurfaces + 1][kCapacity];

  bool full() const { return count == kCapacity; }
  void add(int32_t pi, int32_t pj, const uint32_t cell[3], uint64_t last_faces, uint32_t cell_surfaces,
           const Trilinear& field, uint32_t cell_tag) {
    const int k = count++;
    i[k] = pi, j[k] = pj;
    x[k] = cell[0], y[k] = cell[1], z[k] = cell[2];
    last[k] = last_faces;
    surfaces[k] = cell_surfaces;
    for (int m = 0; m < 8; ++m) c[m][k] = field.c[m];
    tag[k] = cell_tag;
  }
};

// What stays the same for every cell of a frame.
struct PixelBatchFrame {
  const Camera* camera = nullptr;
  Vec3 inverse_dir;
  Dims cells{};
  double isovalues[32] = {};
  bool prove_no_root = true;  // the exact method; the others solve every surface the ray meets
  PixelBatchFrame(const Camera& camera, const Dims& cells, const double* isovalues, int surfaces, bool exact);
  // Bit a set when cell coordinate v on axis a is the grid's last.
  uint64_t last_faces(const uint32_t cell[3]) const {
    return uint64_t(uint64_t(cell[0]) + 1 == cells[0]) | uint64_t(uint64_t(cell[1]) + 1 == cells[1]) << 1 |
           uint64_t(uint64_t(cell[2]) + 1 == cells[2]) << 2;
  }
};

// Fills the outputs of every pair. Returns how many pairs' rays meet their cell. Runs the AVX-512
// build of the loop where the CPU has AVX-512 (F, DQ, VL), else the AVX2 build where it has AVX2,
// else the baseline build; all are exported so tests can hold each to the scalar reference.
int test_pixel_batch(const PixelBatchFrame& frame, PixelBatch& batch);
int test_pixel_batch_baseline(const PixelBatchFrame& frame, PixelBatch& batch);
int test_pixel_batch_avx2(const PixelBatchFrame& frame, PixelBatch& batch);  // only where pixel_batch_has_avx2()
int test_pixel_batch_avx512(const PixelBatchFrame& frame, PixelBatch& batch);  // only where pixel_batch_has_avx512()
bool pixel_batch_has_avx2();
bool pixel_batch_has_avx512();

// The target of every AVX-512 build picked by pixel_batch_has_avx512 (here and in
// cell_projection.cpp): 512-bit lanes, which GCC would otherwise keep to 256 bits (clang has no
// such option and picks its own width).
#if defined(__clang__)
#define MATRYOSHKA_TARGET_AVX512 __attribute__((target("avx512f,avx512dq,avx512vl")))
#else
#define MATRYOSHKA_TARGET_AVX512 __attribute__((target("avx512f,avx512dq,avx512vl,prefer-vector-width=512")))
#endif

// The same, one pair at a time in plain scalar code (clip_to_cell, Trilinear::along,
// cubic_has_no_root): the reference the batch is tested against.
int test_pixel_batch_scalar(const PixelBatchFrame& frame, PixelBatch& batch);

// The back half's common case, for many survivors at once: the one root of each simple crossing
// (simple_crossing in cubic.h), by bracketed_root's own steps run in lanes. One root at a time,
// each step waits on the last (a division and a Horner chain) and its branches go either way at
// random; in lanes the steps of many roots run together and the branches become selections.
struct RootBatch {
  static constexpr int kCapacity = 128;
  int count = 0;
  // In: the cubic, the segment [0, length] and f at its ends (of opposite signs).
  double a[kCapacity], b[kCapacity], c[kCapacity], d[kCapacity], length[kCapacity], v0[kCapacity], v1[kCapacity];
  // Out: bracketed_root(f, 0, length, v0, v1), bit for bit.
  double root[kCapacity];

  int add(const Cubic& f, double segment, double f0, double f1) {
    const int k = count++;
    a[k] = f.a, b[k] = f.b, c[k] = f.c, d[k] = f.d;
    length[k] = segment, v0[k] = f0, v1[k] = f1;
    return k;
  }
};

// Fills `root` for every entry, in the widest build the CPU runs (as test_pixel_batch picks). The
// arrays past `count` are padded to a whole vector (kCapacity is a multiple of eight).
void solve_root_batch(RootBatch& batch);
void solve_root_batch_baseline(RootBatch& batch);
void solve_root_batch_avx2(RootBatch& batch);    // only where pixel_batch_has_avx2()
void solve_root_batch_avx512(RootBatch& batch);  // only where pixel_batch_has_avx512()

}  // namespace matryoshka
