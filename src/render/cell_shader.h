// The per-cell work every renderer shares (paper, section 3): clip a pixel's ray to the cell,
// intersect it with each active isosurface (the cubic along the ray), shade the hits with
// interpolated central-difference gradients, and composite them front to back into the pixel.
// Matryoshka, reference and ray-casting renderers differ only in which cells they hand to it.
#pragma once
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

#if defined(__SSE4_1__)
#include <immintrin.h>
#endif

#include "render/camera.h"
#include "render/cubic.h"
#include "render/intersect.h"
#include "render/scene.h"
#include "volume/brick_accessor.h"

namespace matryoshka {

struct FrameStats {
  uint64_t cells_visited = 0;        // handed to the per-cell pipeline
  uint64_t cells_culled = 0;         // rejected: bounding box already opaque
  uint64_t cells_no_pixel = 0;       // rejected: covers no pixel centre
  uint64_t pixels_intersected = 0;   // ray-cell intersections solved
  uint64_t hits = 0;                 // isosurface crossings composited
  uint64_t layers_skipped = 0;       // inner layers left out whole: their box was already opaque
  uint64_t entries_skipped = 0;      // (cell, surface) entries in those layers, never projected
  uint64_t blocks_skipped = 0;       // blocks of a plane left out: their box was already opaque
  uint64_t blocks_tested = 0;        // blocks whose box was tested (not while block tests rest)
  uint64_t block_entries_skipped = 0;  // (cell, surface) entries in those blocks, never projected
  uint64_t early_draws = 0;          // layer tests that drew what was pending to test again
  bool prefetched = false;           // the frame requested its bricks ahead (madvise WILLNEED)
  void add(const FrameStats& o) {
    layers_skipped += o.layers_skipped;
    entries_skipped += o.entries_skipped;
    blocks_skipped += o.blocks_skipped;
    blocks_tested += o.blocks_tested;
    block_entries_skipped += o.block_entries_skipped;
    cells_visited += o.cells_visited;
    cells_culled += o.cells_culled;
    cells_no_pixel += o.cells_no_pixel;
    pixels_intersected += o.pixels_intersected;
    hits += o.hits;
  }
};

// Parameter interval of ray o + t d inside cell (x, y, z), treating cells as half-open boxes
// [x, x+1) (closed at the grid's far faces) so every ray point belongs to exactly one cell.
inline bool clip_to_cell(Vec3 o, Vec3 d, Vec3 inverse_d, const uint32_t cell[3], const Dims& cells, double& t0, double& t1) {
  t0 = -std::numeric_limits<double>::infinity();
  t1 = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    const double lo = cell[a], hi = double(cell[a]) + 1;
    if (d[a] == 0) {
      const bool last = uint64_t(cell[a]) + 1 == cells[a];
      if (!(o[a] >= lo && (o[a] < hi || (last && o[a] == hi)))) return false;
      continue;
    }
    double ta = (lo - o[a]) * inverse_d[a], tb = (hi - o[a]) * inverse_d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return t0 < t1;
}

// A crossing of a ray segment with a surface, at s along the segment.
struct SegmentHit {
  double s;
  int surface;
};
// Into ray order (every renderer sorts a segment's crossings this one way, so ties between
// surfaces come out the same in all of them).
inline void sort_hits(SegmentHit* hits, int n) {
  if (n > 1) std::sort(hits, hits + n, [](const SegmentHit& a, const SegmentHit& b) { return a.s < b.s; });
}

template <typename T>
class CellShader {
 public:
  CellShader(const Volume& volume, const Camera& camera, const Scene& scene)
      : accessor_(volume), camera_(camera), scene_(scene), dims_(volume.dims()), cells_(volume.cell_dims()) {
    inverse_dir_ = {camera.dir.x != 0 ? 1 / camera.dir.x : 0, camera.dir.y != 0 ? 1 / camera.dir.y : 0,
                    camera.dir.z != 0 ? 1 / camera.dir.z : 0};
    const auto& s = volume.header().spacing;
    inverse_spacing_ = {1 / s[0], 1 / s[1], 1 / s[2]};
    light_ = -camera.world_dir;
    // The march step is given in cell widths; convert to ray-parameter units.
    march_step_ = scene.march_step / std::max(1e-300, length(camera.dir));
    const double n = scene.shading.shininess;
    whole_shininess_ = n >= 0 && n <= 1024 && n == std::floor(n);
  }

  // What load() computes for a cell, kept so the cell can be made current again without reading
  // its voxels (pixel batches shade cells after the next ones were loaded).
  struct LoadedCell {
    uint32_t cell[3];
    Trilinear field;
  };

  // Reads the cell's corners; returns the surfaces of `candidates` whose isovalue the cell spans.
  uint32_t load(uint32_t x, uint32_t y, uint32_t z, uint32_t candidates) {
    LoadedCell c;
    const uint32_t active = load_into(c, x, y, z, candidates);
    restore(c);
    return active;
  }
  // The same into `out`, leaving the current cell as it was (restore() makes it current).
  uint32_t load_into(LoadedCell& out, uint32_t x, uint32_t y, uint32_t z, uint32_t candidates) {
    out.cell[0] = x;
    out.cell[1] = y;
    out.cell[2] = z;
    const BrickView& b = accessor_.brick_of_cell(x, y, z);
    const uint64_t row = b.extent[0], slice = uint64_t(b.extent[0]) * b.extent[1];
    const T* p = reinterpret_cast<const T*>(b.data) + (z - b.origin[2]) * slice + (y - b.origin[1]) * row + (x - b.origin[0]);
    double mn = std::numeric_limits<double>::infinity(), mx = -mn;
    double corner[8];
#if defined(__SSE4_1__)
    if constexpr (std::is_same_v<T, uint8_t>) {
      // The four corner pairs (2 bytes each) into one register, widened and converted two at a
      // time: the same doubles as the scalar loop, a fifth of its instructions.
      uint16_t pair[4];
      for (int r = 0; r < 4; ++r) std::memcpy(&pair[r], p + (r & 1) * row + (r >> 1) * slice, 2);
      uint64_t packed;
      std::memcpy(&packed, pair, 8);
      const __m128i bytes = _mm_cvtsi64_si128(int64_t(packed));
      const __m128i low = _mm_cvtepu8_epi32(bytes), high = _mm_cvtepu8_epi32(_mm_srli_si128(bytes, 4));
      _mm_storeu_pd(corner + 0, _mm_cvtepi32_pd(low));
      _mm_storeu_pd(corner + 2, _mm_cvtepi32_pd(_mm_srli_si128(low, 8)));
      _mm_storeu_pd(corner + 4, _mm_cvtepi32_pd(high));
      _mm_storeu_pd(corner + 6, _mm_cvtepi32_pd(_mm_srli_si128(high, 8)));
      // The range on the bytes themselves: three 1-cycle steps, not a chain of eight double
      // min/max (where cells are smaller than pixels, the cell's first use of its loads).
      __m128i lo = _mm_min_epu8(bytes, _mm_srli_epi64(bytes, 32)), hi = _mm_max_epu8(bytes, _mm_srli_epi64(bytes, 32));
      lo = _mm_min_epu8(lo, _mm_srli_epi64(lo, 16)), hi = _mm_max_epu8(hi, _mm_srli_epi64(hi, 16));
      lo = _mm_min_epu8(lo, _mm_srli_epi64(lo, 8)), hi = _mm_max_epu8(hi, _mm_srli_epi64(hi, 8));
      mn = double(_mm_cvtsi128_si32(lo) & 0xff);
      mx = double(_mm_cvtsi128_si32(hi) & 0xff);
    } else
#endif
    {
      for (int r = 0; r < 4; ++r) {  // the corner pairs along x, one load each
        T v[2];
        std::memcpy(v, p + (r & 1) * row + (r >> 1) * slice, sizeof v);
        corner[2 * r] = double(v[0]);
        corner[2 * r + 1] = double(v[1]);
      }
      for (int k = 0; k < 8; ++k) {
        mn = std::min(mn, corner[k]);
        mx = std::max(mx, corner[k]);
      }
    }
    out.field = Trilinear::from_corners(corner);
    uint32_t active = 0;
    for (uint32_t m = candidates; m; m &= m - 1) {
      const int s = __builtin_ctz(m);
      const double q = scene_.surfaces[s].isovalue;
      if (mn <= q && q <= mx) active |= 1u << s;
    }
    return active;
  }
  void restore(const LoadedCell& in) {
    std::copy(in.cell, in.cell + 3, cell_);
    trilinear_ = in.field;
    gradients_ready_ = false;
  }

  // Intersects the current cell with the ray of pixel (i, j) for `surfaces`, compositing into
  // `rgba` (premultiplied) and recording the first hit's t in `depth`.
  void shade_pixel(uint32_t surfaces, uint32_t i, uint32_t j, float* rgba, double* depth, FrameStats& stats) {
    const Vec3 o = camera_.ray_origin(i, j);
    double t0, t1;
    if (!clip_to_cell(o, camera_.dir, inverse_dir_, cell_, cells_, t0, t1)) return;
    ++stats.pixels_intersected;
    const Vec3 entry{o.x + t0 * camera_.dir.x - cell_[0], o.y + t0 * camera_.dir.y - cell_[1],
                     o.z + t0 * camera_.dir.z - cell_[2]};
    shade_segment(surfaces, t0, entry, t1 - t0, rgba, depth, stats);
  }

  // The same for a ray already clipped to the cell: it enters at t0, at `entry` in cell-local
  // coordinates, and runs `length` inside (pixel_batch.h computes these for many pixels at once).
  // `unproved`: the caller has already failed the no-root proof for every surface in `surfaces`
  // with this arithmetic (a pixel batch's candidates), so it is not tried again.
  void shade_segment(uint32_t surfaces, double t0, Vec3 entry, double length, float* rgba, double* depth,
                     FrameStats& stats, bool unproved = false) {
    SegmentHit hits[3 * 32];
    int n = 0;
    for (uint32_t m = surfaces; m; m &= m - 1) {
      const int s = __builtin_ctz(m);
      const Cubic f = trilinear_.along(entry, camera_.dir, scene_.surfaces[s].isovalue);
      double roots[3];
      int r;
      if (scene_.method == IntersectionMethod::exact) {
        // The other methods are kept as published (their float rounding included), so only the
        // exact one takes the proof of no root first.
        if (!unproved && cubic_has_no_root(f, length)) continue;
        r = intersect_exact(f, length, roots);
      } else {
        r = intersect(scene_.method, f, length, march_step_, roots);
      }
      for (int k = 0; k < r; ++k) hits[n++] = {roots[k], s};
    }
    if (n == 0) return;
    sort_hits(hits, n);
    for (int h = 0; h < n; ++h) {
      if (rgba[3] >= scene_.opaque_threshold) break;
      float shade, specular;
      shading_terms(entry + camera_.dir * hits[h].s, shade, specular);
      composite_hit(scene_.surfaces[hits[h].surface], shade, specular, t0 + hits[h].s, rgba, depth);
      ++stats.hits;
    }
  }

  // The light a hit of the current cell at `local` (cell-local coordinates) reflects: the
  // ambient-plus-diffuse factor and the specular term (1 and 0 without shading).
  void shading_terms(Vec3 local, float& shade, float& specular) {
    shade = 1.0f, specular = 0.0f;
    if (!scene_.shading.enabled) return;
    const Vec3 g = gradient(local);
    // cos^2 = (n . l)^2 for the world-space normal n = g' / |g'|, g' = g / spacing, as
    // (g' . l)^2 / |g'|^2: no normalised vector, and the specular power starts from the square
    // while the square root for the diffuse term runs beside it.
    const Vec3 world = multiply(g, inverse_spacing_);
    const double norm2 = dot(world, world), d = dot(world, light_);
    const double cos2 = norm2 >= 1e-200 && norm2 <= 1e200 ? std::min(1.0, d * d / norm2) : rescaled_cos2(g);
    const double ndotl = std::sqrt(cos2);
    shade = float(scene_.shading.ambient + scene_.shading.diffuse * ndotl);
    specular = float(scene_.shading.specular * specular_power(ndotl, cos2));
  }

  // Composites a shaded hit at ray parameter t behind what `rgba` (premultiplied) holds, and
  // records t in `depth` when it is the pixel's first.
  static void composite_hit(const Surface& surface, float shade, float specular, double t, float* rgba, double* depth) {
    const float alpha = surface.opacity * (1 - rgba[3]);
    for (int c = 0; c < 3; ++c) rgba[c] += alpha * std::min(1.0f, surface.color[c] * shade + specular);
    rgba[3] += alpha;
    if (*depth == std::numeric_limits<double>::infinity()) *depth = t;
  }

  // shading_terms()'s cos^2 where |g'|^2 leaves [1e-200, 1e200] (or g is zero: cos^2 = 0), from g
  // and the inverse spacing each divided by its largest component: one of g's is then 1 and the
  // spacing's lie in [1e-6, 1] (formats/volume.md bounds the spacing ratio), so nothing can
  // overflow or vanish.
  double rescaled_cos2(Vec3 g) const {
    const double m = std::max({std::fabs(g.x), std::fabs(g.y), std::fabs(g.z)});
    if (!(m > 0) || !std::isfinite(m)) return 0.0;
    const Vec3& s = inverse_spacing_;
    const Vec3 shape = s * (1 / std::max({s.x, s.y, s.z}));
    const Vec3 unit = multiply({g.x / m, g.y / m, g.z / m}, shape);  // / m: 1 / m may overflow
    const double d = dot(unit, light_);
    return std::min(1.0, d * d / dot(unit, unit));
  }

  // x^shininess given x and x^2; a whole exponent (the default 40) by squaring from x^2, a tenth
  // of pow's time and within a few ulps of it, far below the float the shade is stored in.
  double specular_power(double x, double x2) const {
    if (!whole_shininess_) return std::pow(x, scene_.shading.shininess);
    const uint32_t e = uint32_t(scene_.shading.shininess);
    double result = e & 1 ? x : 1.0;
    for (uint32_t h = e >> 1; h; h >>= 1, x2 *= x2)
      if (h & 1) result *= x2;
    return result;
  }

  // The central differences at the current cell's 8 corners, in index units (what gradient()
  // interpolates); public so tests can hold them to a plain loop over Volume::voxel.
  const Vec3* corner_gradients() {
    if (!gradients_ready_) compute_gradients();
    return corner_gradient_;
  }

  const Dims& cells() const { return cells_; }
  const Trilinear& field() const { return trilinear_; }
  const uint32_t* cell() const { return cell_; }

 private:
  // Central differences at the 8 corners (one-sided at the volume's faces), in index units, from
  // the 4x4x4 voxels around the cell: one brick lookup when the block lies in one brick.
  void compute_gradients() {
    // Integer voxels are differenced as integers (exact, as the doubles' difference is) and only
    // the 24 differences are converted: a quarter of the conversions, and the loads vectorise.
    using Value = std::conditional_t<std::is_integral_v<T>, int32_t, double>;
    const int64_t c[3] = {int64_t(cell_[0]), int64_t(cell_[1]), int64_t(cell_[2])};
    const int64_t n[3] = {int64_t(dims_[0]), int64_t(dims_[1]), int64_t(dims_[2])};
    const bool interior = c[0] >= 1 && c[1] >= 1 && c[2] >= 1 && c[0] + 2 < n[0] && c[1] + 2 < n[1] && c[2] + 2 < n[2];
    // No corner on a face (nearly every cell): plain central differences of the 4x4x4 block
    // around the cell, block(i, j, k) the voxel at (x0 + i, y0 + j, z0 + k).
    auto central = [&](auto&& block) {
      for (int k = 0; k < 8; ++k) {
        const int bx = (k & 1) + 1, by = ((k >> 1) & 1) + 1, bz = (k >> 2) + 1;
        corner_gradient_[k] = {double(Value(block(bx + 1, by, bz)) - Value(block(bx - 1, by, bz))) / 2.0,
                               double(Value(block(bx, by + 1, bz)) - Value(block(bx, by - 1, bz))) / 2.0,
                               double(Value(block(bx, by, bz + 1)) - Value(block(bx, by, bz - 1))) / 2.0};
      }
      gradients_ready_ = true;
    };
    Value block[4][4][4];
    const int64_t x0 = int64_t(cell_[0]) - 1, y0 = int64_t(cell_[1]) - 1, z0 = int64_t(cell_[2]) - 1;
    const BrickView& b = accessor_.brick_of_cell(cell_[0], cell_[1], cell_[2]);
    const int64_t lx = x0 - int64_t(b.origin[0]), ly = y0 - int64_t(b.origin[1]), lz = z0 - int64_t(b.origin[2]);
    if (lx >= 0 && ly >= 0 && lz >= 0 && lx + 3 < int64_t(b.extent[0]) && ly + 3 < int64_t(b.extent[1]) &&
        lz + 3 < int64_t(b.extent[2])) {
      const uint64_t row = b.extent[0], slice = uint64_t(b.extent[0]) * b.extent[1];
      const T* p = reinterpret_cast<const T*>(b.data) + uint64_t(lz) * slice + uint64_t(ly) * row + uint64_t(lx);
      if (interior) {
#if defined(__SSE4_1__)
        if constexpr (std::is_same_v<T, uint8_t>) {
          central_u8(p, row, slice);
          return;
        }
#endif
        // Straight from the brick: the 24 differences read 48 voxels, no copy of the block.
        const T* rows[4][4];
        for (int k = 0; k < 4; ++k)
          for (int j = 0; j < 4; ++j) rows[k][j] = p + uint64_t(k) * slice + uint64_t(j) * row;
        central([&](int i, int j, int k) { return rows[k][j][i]; });
        return;
      }
      for (int k = 0; k < 4; ++k)
        for (int j = 0; j < 4; ++j) {
          T v[4];  // one load per row (the compiler widens the 4 values together)
          std::memcpy(v, p + k * slice + j * row, sizeof v);
          for (int i = 0; i < 4; ++i) block[k][j][i] = Value(v[i]);
        }
    } else {
      // The block straddles bricks (a sixth of the cells, with 32-voxel bricks) or the volume's
      // faces: per axis, each of the 4 coordinates (clamped onto the volume) has its brick and
      // its offset in it; the block is then copied in runs that lie in one brick per axis (at
      // most 2 x 2 x 2 of them with bricks of 4 voxels or more), one brick lookup each.
      const BrickGrid& g = accessor_.volume().grid();
      const int64_t start[3] = {x0, y0, z0};
      uint64_t brick[3][4], local[3][4];
      int cut[3][5], runs[3];  // axis a's runs: coordinates [cut[a][r], cut[a][r + 1])
      for (int a = 0; a < 3; ++a) {
        runs[a] = 0;
        cut[a][0] = 0;
        for (int m = 0; m < 4; ++m) {
          const uint64_t v = uint64_t(std::clamp<int64_t>(start[a] + m, 0, int64_t(dims_[a]) - 1));
          brick[a][m] = g.brick_of(a, v);
          local[a][m] = v - (brick[a][m] << g.shift);
          if (m > 0 && brick[a][m] != brick[a][m - 1]) cut[a][++runs[a]] = m;
        }
        cut[a][++runs[a]] = 4;
      }
      for (int rz = 0; rz < runs[2]; ++rz)
        for (int ry = 0; ry < runs[1]; ++ry)
          for (int rx = 0; rx < runs[0]; ++rx) {
            const int i0 = cut[0][rx], i1 = cut[0][rx + 1], j0 = cut[1][ry], j1 = cut[1][ry + 1];
            const int k0 = cut[2][rz], k1 = cut[2][rz + 1];
            const BrickView& view = accessor_.get(g.index(brick[0][i0], brick[1][j0], brick[2][k0]));
            const T* data = reinterpret_cast<const T*>(view.data);
            const uint64_t row = view.extent[0], slice = uint64_t(view.extent[0]) * view.extent[1];
            for (int k = k0; k < k1; ++k)
              for (int j = j0; j < j1; ++j) {
                const T* r = data + local[2][k] * slice + local[1][j] * row;
                for (int i = i0; i < i1; ++i) block[k][j][i] = Value(r[local[0][i]]);
              }
          }
    }
    if (interior) {  // the general case's arithmetic with span 2
      central([&](int i, int j, int k) { return block[k][j][i]; });
      return;
    }
    // At a face the outer neighbour is clamped onto the face voxel: difference over one step.
    for (int k = 0; k < 8; ++k) {
      const int dx = k & 1, dy = (k >> 1) & 1, dz = k >> 2;
      const int d[3] = {dx, dy, dz};
      double span[3];
      int lo[3], hi[3];
      for (int a = 0; a < 3; ++a) {
        const int64_t v = c[a] + d[a];
        const bool at_low = v == 0, at_high = v == n[a] - 1;
        lo[a] = at_low ? d[a] + 1 : d[a];
        hi[a] = at_high ? d[a] + 1 : d[a] + 2;
        span[a] = double(hi[a] - lo[a]);
      }
      const int bx = dx + 1, by = dy + 1, bz = dz + 1;
      corner_gradient_[k] = {span[0] > 0 ? double(block[bz][by][hi[0]] - block[bz][by][lo[0]]) / span[0] : 0.0,
                             span[1] > 0 ? double(block[bz][hi[1]][bx] - block[bz][lo[1]][bx]) / span[1] : 0.0,
                             span[2] > 0 ? double(block[hi[2]][by][bx] - block[lo[2]][by][bx]) / span[2] : 0.0};
    }
    gradients_ready_ = true;
  }

#if defined(__SSE4_1__)
  // The central differences of a byte block that lies in one brick, 8 corners per instruction:
  // 12 rows of 4 voxels (the block's 16 but its 4 corner rows, which no difference reads) loaded
  // once each, the differences taken as 16-bit integers (exact) and converted two at a time. The
  // same doubles as the scalar loop.
  void central_u8(const uint8_t* p, uint64_t row, uint64_t slice) {
    // R(j, k): the 4 voxels at y0 + j, z0 + k, as one 32-bit lane.
    auto R = [&](int j, int k) {
      int32_t v;
      std::memcpy(&v, p + uint64_t(k) * slice + uint64_t(j) * row, 4);
      return v;
    };
    const int32_t r01 = R(0, 1), r02 = R(0, 2), r10 = R(1, 0), r11 = R(1, 1), r12 = R(1, 2), r13 = R(1, 3);
    const int32_t r20 = R(2, 0), r21 = R(2, 1), r22 = R(2, 2), r23 = R(2, 3), r31 = R(3, 1), r32 = R(3, 2);
    // Lane r = dy + 2 dz of each vector holds the row that corner (dx, dy, dz)'s difference
    // reads, so corner k = dx + 2 dy + 4 dz takes byte 4 (k >> 1) + offset + (k & 1).
    const __m128i x = _mm_setr_epi32(r11, r21, r12, r22);
    const __m128i y_plus = _mm_setr_epi32(r21, r31, r22, r32), y_minus = _mm_setr_epi32(r01, r11, r02, r12);
    const __m128i z_plus = _mm_setr_epi32(r12, r22, r13, r23), z_minus = _mm_setr_epi32(r10, r20, r11, r21);
    const char z = char(0x80);  // a zero byte: the picked bytes widen to 16 bits
    const __m128i pick0 = _mm_setr_epi8(0, z, 1, z, 4, z, 5, z, 8, z, 9, z, 12, z, 13, z);
    const __m128i pick1 = _mm_setr_epi8(1, z, 2, z, 5, z, 6, z, 9, z, 10, z, 13, z, 14, z);
    const __m128i pick2 = _mm_setr_epi8(2, z, 3, z, 6, z, 7, z, 10, z, 11, z, 14, z, 15, z);
    const __m128i d[3] = {_mm_sub_epi16(_mm_shuffle_epi8(x, pick2), _mm_shuffle_epi8(x, pick0)),
                          _mm_sub_epi16(_mm_shuffle_epi8(y_plus, pick1), _mm_shuffle_epi8(y_minus, pick1)),
                          _mm_sub_epi16(_mm_shuffle_epi8(z_plus, pick1), _mm_shuffle_epi8(z_minus, pick1))};
    const __m128d half = _mm_set1_pd(0.5);  // exact, as the scalar loop's / 2.0
    double* out = &corner_gradient_[0].x;
    static_assert(sizeof(Vec3) == 3 * sizeof(double), "corner gradients are stored as 24 doubles");
    for (int quad = 0; quad < 2; ++quad) {
      __m128d v[3][2];  // component, corner pair of the quad
      for (int a = 0; a < 3; ++a) {
        const __m128i wide = _mm_cvtepi16_epi32(quad ? _mm_srli_si128(d[a], 8) : d[a]);
        v[a][0] = _mm_mul_pd(_mm_cvtepi32_pd(wide), half);
        v[a][1] = _mm_mul_pd(_mm_cvtepi32_pd(_mm_srli_si128(wide, 8)), half);
      }
      for (int pair = 0; pair < 2; ++pair) {  // corners c, c + 1 as x y z x y z
        double* o = out + 6 * (2 * quad + pair);
        _mm_storeu_pd(o, _mm_unpacklo_pd(v[0][pair], v[1][pair]));
        _mm_storeu_pd(o + 2, _mm_shuffle_pd(v[2][pair], v[0][pair], 2));
        _mm_storeu_pd(o + 4, _mm_unpackhi_pd(v[1][pair], v[2][pair]));
      }
    }
    gradients_ready_ = true;
  }
#endif

  Vec3 gradient(Vec3 local) {
    if (!gradients_ready_) compute_gradients();
    const double u = std::clamp(local.x, 0.0, 1.0), v = std::clamp(local.y, 0.0, 1.0), w = std::clamp(local.z, 0.0, 1.0);
    const double U[2] = {1 - u, u}, V[2] = {1 - v, v}, W[2] = {1 - w, w};
    const double uv[4] = {U[0] * V[0], U[1] * V[0], U[0] * V[1], U[1] * V[1]};
    Vec3 part[4];
    for (int k = 0; k < 4; ++k) part[k] = corner_gradient_[k] * (uv[k] * W[0]) + corner_gradient_[k + 4] * (uv[k] * W[1]);
    Vec3 g = (part[0] + part[1]) + (part[2] + part[3]);
    if (g.x == 0 && g.y == 0 && g.z == 0) {  // (not dot(g, g) == 0, which a tiny gradient underflows to)
      // Flat gradient field: fall back to the trilinear field's own derivative, from its
      // coefficients (f = c0 + c1 x + c2 y + c3 z + c4 xy + c5 yz + c6 xz + c7 xyz).
      const double* c = trilinear_.c;
      g = {c[1] + c[4] * v + c[6] * w + c[7] * v * w, c[2] + c[4] * u + c[5] * w + c[7] * u * w,
           c[3] + c[5] * v + c[6] * u + c[7] * u * v};
    }
    return g;
  }

  BrickAccessor accessor_;
  const Camera& camera_;
  const Scene& scene_;
  Dims dims_, cells_;
  Vec3 inverse_dir_, inverse_spacing_, light_;
  uint32_t cell_[3] = {0, 0, 0};
  Trilinear trilinear_{};
  double march_step_ = 0.25;
  Vec3 corner_gradient_[8];
  bool gradients_ready_ = false;
  bool whole_shininess_ = false;
};

}  // namespace matryoshka
