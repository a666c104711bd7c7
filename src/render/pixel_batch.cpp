// Batched clip and no-root proof for (pixel, cell) pairs (see pixel_batch.h).
#include "render/pixel_batch.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "render/cell_shader.h"

namespace matryoshka {

PixelBatchFrame::PixelBatchFrame(const Camera& c, const Dims& cell_dims, const double* values, int surfaces, bool exact)
    : camera(&c), cells(cell_dims), prove_no_root(exact) {
  inverse_dir = {c.dir.x != 0 ? 1 / c.dir.x : 0, c.dir.y != 0 ? 1 / c.dir.y : 0, c.dir.z != 0 ? 1 / c.dir.z : 0};
  for (int s = 0; s < surfaces && s < 32; ++s) isovalues[s] = values[s];
}

namespace {

// cubic_has_no_root without branches: the same comparisons, combined; 1 when proved.
inline uint64_t no_root(double fa, double fb, double fc, double fd, double length) {
  const double l2 = length * length, l3 = l2 * length;
  const double b0 = fd, b1 = fd + fc * length * (1.0 / 3), b2 = b1 + (fc * length + fb * l2) * (1.0 / 3),
               b3 = fd + fc * length + fb * l2 + fa * l3;
  const double margin = 1e-9 * (std::fabs(fa) * l3 + std::fabs(fb) * l2 + std::fabs(fc) * length + std::fabs(fd) +
                                std::fabs(fa) + std::fabs(fb) + std::fabs(fc));
  const uint64_t positive = uint64_t(b0 > margin) & uint64_t(b1 > margin) & uint64_t(b2 > margin) & uint64_t(b3 > margin);
  const uint64_t negative =
      uint64_t(b0 < -margin) & uint64_t(b1 < -margin) & uint64_t(b2 < -margin) & uint64_t(b3 < -margin);
  return positive | negative;
}

}  // namespace

namespace {

// Two kinds of pass over the pairs (the segment, then each surface's cubic), each a loop of
// straight-line code over arrays with 8-byte lanes throughout, which is what the vectoriser needs.
// Compiled three times, for SSE (the build's baseline), AVX2 and AVX-512.
__attribute__((always_inline)) inline int batch_kernel(const PixelBatchFrame& frame, PixelBatch& batch) {
  const Camera& cam = *frame.camera;
  const int n = batch.count;
  const double d[3] = {cam.dir.x, cam.dir.y, cam.dir.z};
  const double inv[3] = {frame.inverse_dir.x, frame.inverse_dir.y, frame.inverse_dir.z};
  const uint64_t zero[3] = {d[0] == 0, d[1] == 0, d[2] == 0};
  const double o0[3] = {cam.origin.x, cam.origin.y, cam.origin.z};
  const double du[3] = {cam.du.x, cam.du.y, cam.du.z}, dv[3] = {cam.dv.x, cam.dv.y, cam.dv.z};
  uint64_t valid[PixelBatch::kCapacity];  // 0 or 1
  uint64_t any_surface = 0;
  for (int k = 0; k < n; ++k) {
    const double px = double(batch.i[k]) + 0.5, py = double(batch.j[k]) + 0.5;
    const double lo[3] = {batch.x[k], batch.y[k], batch.z[k]};
    double t0 = -std::numeric_limits<double>::infinity(), t1 = std::numeric_limits<double>::infinity();
    double o[3];
    uint64_t in_slab = 1;
#pragma GCC unroll 3
    for (int ax = 0; ax < 3; ++ax) {
      o[ax] = o0[ax] + du[ax] * px + dv[ax] * py;  // Camera::ray_origin
      const double hi = lo[ax] + 1;
      const double ta = (lo[ax] - o[ax]) * inv[ax], tb = (hi - o[ax]) * inv[ax];
      const double near = ta > tb ? tb : ta, far = ta > tb ? ta : tb;
      t0 = zero[ax] ? t0 : (t0 < near ? near : t0);
      t1 = zero[ax] ? t1 : (far < t1 ? far : t1);
      // clip_to_cell along an axis the rays do not move on: inside the half-open slab.
      const uint64_t last = (batch.last[k] >> ax) & 1;
      in_slab &= (zero[ax] ^ 1) | (uint64_t(o[ax] >= lo[ax]) & (uint64_t(o[ax] < hi) | (last & uint64_t(o[ax] == hi))));
    }
    valid[k] = in_slab & uint64_t(t0 < t1);
    batch.t0[k] = t0;
    batch.length[k] = t1 - t0;
    batch.ex[k] = o[0] + t0 * d[0] - lo[0];
    batch.ey[k] = o[1] + t0 * d[1] - lo[1];
    batch.ez[k] = o[2] + t0 * d[2] - lo[2];
    batch.candidates[k] = 0;
    any_surface |= batch.surfaces[k];
  }
  int meeting = 0;
  for (int k = 0; k < n; ++k) meeting += int(valid[k]);
  if (meeting == 0) return 0;
  const double dx = d[0], dy = d[1], dz = d[2];
  for (uint64_t m = any_surface; m; m &= m - 1) {
    const int s = __builtin_ctzll(m);
    const double q = frame.isovalues[s];
    if (!frame.prove_no_root) {
      for (int k = 0; k < n; ++k) batch.candidates[k] |= (valid[k] & (batch.surfaces[k] >> s)) << s;
      continue;
    }
    const int slot = std::min(s, PixelBatch::kCubicSurfaces);
    double* out_a = batch.fa[slot];
    double* out_b = batch.fb[slot];
    double* out_c = batch.fc[slot];
    double* out_d = batch.fd[slot];
    for (int k = 0; k < n; ++k) {
      const double c[8] = {batch.c[0][k], batch.c[1][k], batch.c[2][k], batch.c[3][k],
                           batch.c[4][k], batch.c[5][k], batch.c[6][k], batch.c[7][k]};
      double fa, fb, fc, fd;
      Trilinear::cubic_along(c, batch.ex[k], batch.ey[k], batch.ez[k], dx, dy, dz, q, fa, fb, fc, fd);
      out_a[k] = fa, out_b[k] = fb, out_c[k] = fc, out_d[k] = fd;
      const uint64_t maybe = valid[k] & (batch.surfaces[k] >> s) & (no_root(fa, fb, fc, fd, batch.length[k]) ^ 1);
      batch.candidates[k] |= maybe << s;
    }
  }
  return meeting;
}

}  // namespace

int test_pixel_batch_baseline(const PixelBatchFrame& frame, PixelBatch& batch) { return batch_kernel(frame, batch); }

__attribute__((target("avx2"))) int test_pixel_batch_avx2(const PixelBatchFrame& frame, PixelBatch& batch) {
  return batch_kernel(frame, batch);
}

// 512-bit lanes, eight pairs per instruction (MATRYOSHKA_TARGET_AVX512). Measured on AMD Zen 5:
// aneurism frames 4-5% faster than with the AVX2 build, the images byte-identical.
MATRYOSHKA_TARGET_AVX512 int test_pixel_batch_avx512(const PixelBatchFrame& frame, PixelBatch& batch) {
  return batch_kernel(frame, batch);
}

namespace {

// The root batch is padded to a whole number of the widest vectors, eight lanes of 8 bytes.
constexpr int kRootPadding = 8;
static_assert(RootBatch::kCapacity % kRootPadding == 0);

}  // namespace

namespace baseline_build {
#define MATRYOSHKA_ROOT_TARGET
#define MATRYOSHKA_ROOT_BYTES 16
#include "render/root_kernel.inc"
#undef MATRYOSHKA_ROOT_TARGET
#undef MATRYOSHKA_ROOT_BYTES
}  // namespace baseline_build
namespace avx2_build {
#define MATRYOSHKA_ROOT_TARGET __attribute__((target("avx2")))
#define MATRYOSHKA_ROOT_BYTES 32
#include "render/root_kernel.inc"
#undef MATRYOSHKA_ROOT_TARGET
#undef MATRYOSHKA_ROOT_BYTES
}  // namespace avx2_build
namespace avx512_build {
#define MATRYOSHKA_ROOT_TARGET MATRYOSHKA_TARGET_AVX512
#define MATRYOSHKA_ROOT_BYTES 64
#include "render/root_kernel.inc"
#undef MATRYOSHKA_ROOT_TARGET
#undef MATRYOSHKA_ROOT_BYTES
}  // namespace avx512_build

void solve_root_batch_baseline(RootBatch& batch) { baseline_build::root_kernel(batch); }
__attribute__((target("avx2"))) void solve_root_batch_avx2(RootBatch& batch) { avx2_build::root_kernel(batch); }
MATRYOSHKA_TARGET_AVX512 void solve_root_batch_avx512(RootBatch& batch) { avx512_build::root_kernel(batch); }

void solve_root_batch(RootBatch& batch) {
  if (batch.count == 0) return;
  if (pixel_batch_has_avx512()) return solve_root_batch_avx512(batch);
  return pixel_batch_has_avx2() ? solve_root_batch_avx2(batch) : solve_root_batch_baseline(batch);
}

bool pixel_batch_has_avx512() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
                          __builtin_cpu_supports("avx512vl");
  return has;
}

bool pixel_batch_has_avx2() {
  static const bool has = __builtin_cpu_supports("avx2");
  return has;
}

int test_pixel_batch(const PixelBatchFrame& frame, PixelBatch& batch) {
  if (pixel_batch_has_avx512()) return test_pixel_batch_avx512(frame, batch);
  return pixel_batch_has_avx2() ? test_pixel_batch_avx2(frame, batch) : test_pixel_batch_baseline(frame, batch);
}

int test_pixel_batch_scalar(const PixelBatchFrame& frame, PixelBatch& batch) {
  const Camera& cam = *frame.camera;
  int meeting = 0;
  for (int k = 0; k < batch.count; ++k) {
    batch.candidates[k] = 0;
    const uint32_t cell[3] = {uint32_t(batch.x[k]), uint32_t(batch.y[k]), uint32_t(batch.z[k])};
    const Vec3 o = cam.ray_origin(uint32_t(batch.i[k]), uint32_t(batch.j[k]));
    double t0, t1;
    if (!clip_to_cell(o, cam.dir, frame.inverse_dir, cell, frame.cells, t0, t1)) continue;
    ++meeting;
    const Vec3 entry{o.x + t0 * cam.dir.x - cell[0], o.y + t0 * cam.dir.y - cell[1], o.z + t0 * cam.dir.z - cell[2]};
    batch.t0[k] = t0;
    batch.length[k] = t1 - t0;
    batch.ex[k] = entry.x, batch.ey[k] = entry.y, batch.ez[k] = entry.z;
    Trilinear field;
    for (int m = 0; m < 8; ++m) field.c[m] = batch.c[m][k];
    for (uint64_t m = batch.surfaces[k]; m; m &= m - 1) {
      const int s = __builtin_ctzll(m);
      const Cubic f = field.along(entry, cam.dir, frame.isovalues[s]);
      if (frame.prove_no_root && s < PixelBatch::kCubicSurfaces) {
        batch.fa[s][k] = f.a, batch.fb[s][k] = f.b, batch.fc[s][k] = f.c, batch.fd[s][k] = f.d;
      }
      if (!frame.prove_no_root || !cubic_has_no_root(f, t1 - t0)) batch.candidates[k] |= uint64_t(1) << s;
    }
  }
  return meeting;
}

}  // namespace matryoshka
