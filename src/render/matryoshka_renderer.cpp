// Matryoshka frame: traversal order -> projection -> binning into screen tiles -> per tile, the
// cells in order: occlusion test of the bounding box, then the box's (pixel, cell) pairs clipped
// and tested for a root in batches (pixel_batch.h), and the survivors solved and shaded.
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_group.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <limits>

#include "render/renderers.h"

#include "core/huge_pages.h"
#include "core/resource_usage.h"
#include "render/cell_projection.h"
#include "render/cube_hull.h"
#include "render/pixel_batch.h"

namespace matryoshka {

namespace {

constexpr uint32_t kTile = 32;  // pixels per tile side; also the width of an opaque-bits row
static_assert(kTile == 32);  // and <= 256, so that ProjectedCell holds a box in a tile in bytes
// Pending visits drawn before a layer-culling test, so the test sees a current opacity buffer
// (a smaller value tests more often and costs a tile pass each time).
constexpr size_t kCullingFlushVisits = size_t(1) << 13;
constexpr uint64_t kCullingMinimumEntries = 2048;
// Room for what a chunk's traversal list takes past its limit before it is handed on (the
// traversal hands chunks on between layers, so a layer's planes; a larger layer grows the list).
constexpr size_t kPlaneRoom = 16384;
constexpr uint32_t kEarlyDrawRest = 7;  // frames without early drawing after one where it saved nothing
constexpr uint64_t kBlockTestPassRate = 8;  // block tests rest where fewer than 1 in this many pass
constexpr uint32_t kBlockTestRest = 7;      // frames they then rest
// Crossings of a batch's survivors handled in one round: three per surface of every pair, for
// two surfaces (more take several rounds).
constexpr int kSurvivorHits = 3 * 2 * PixelBatch::kCapacity;

// Whether bits `span` are set in every one of rows[j0..j1] (j0 <= j1): the occlusion test of a
// cell's box on a tile's opaque bits. Up to four rows without a branch (the last row read again
// in place of those past it), since whether a box is covered, and after how many rows it shows
// it is not, goes either way at random.
inline bool rows_cover(const uint32_t* rows, int32_t j0, int32_t j1, uint32_t span) {
  if (j1 - j0 >= 4) {
    for (int32_t j = j0; j <= j1; ++j)
      if ((rows[j] & span) != span) return false;
    return true;
  }
  uint32_t all = rows[j0];
  for (int32_t k = 1; k < 4; ++k) all &= rows[std::min(j0 + k, j1)];
  return (all & span) == span;
}

}  // namespace

void reset_image(Image& image, uint32_t width, uint32_t height) {
  if (image.width != width || image.height != height) {
    // Smaller than the storage held, down to a 32nd of it (the viewer's half- and quarter-size
    // drag frames between full-size ones, a 16th of them with room for rounding): reused, rather
    // than a fresh image's memory mapped each time the size changes back and forth. Much smaller
    // (a window made smaller for good): a fresh image, so that the old one's memory is given back.
    const uint64_t n = uint64_t(width) * height;
    const uint64_t held = std::min<uint64_t>(image.rgba.capacity() / 4, image.depth.capacity());
    if (held < n || held > 32 * n) {
      image = Image(width, height);
      return;
    }
    image.width = width, image.height = height;
    image.rgba.resize(4 * n);
    image.depth.resize(n);
  }
  // 24 bytes a pixel (6 MB at 512²): in parallel, by bands of rows.
  const uint64_t pixels = uint64_t(width) * height, band = uint64_t(width) * 64;
  tbb::parallel_for(uint64_t(0), (pixels + band - 1) / band, [&](uint64_t k) {
    const uint64_t begin = k * band, end = std::min(pixels, begin + band);
    std::fill(image.rgba.begin() + 4 * begin, image.rgba.begin() + 4 * end, 0.0f);
    std::fill(image.depth.begin() + begin, image.depth.begin() + end, std::numeric_limits<double>::infinity());
  });
}

void render_matryoshka_frame(const Volume& volume, const MatryoshkaLayers& layers, const Camera& camera,
                             const Scene& scene, Image& image, FrameStats& stats, MatryoshkaWorkspace& workspace) {
  reset_image(image, camera.width, camera.height);
  const CubeHull hull = project_unit_cube(camera);
  // The screen's linear forms, which binning projects cells with and the layer and block tests
  // project boxes with: one source, so a box's rectangle holds its cells' exactly.
  const CellProjection projection(camera, hull);
  const double a0 = projection.a0, b0 = projection.b0;
  const Vec3 sx{projection.ax, projection.ay, projection.az}, sy{projection.bx, projection.by, projection.bz};
  const uint32_t tiles_x = (camera.width + kTile - 1) / kTile, tiles_y = (camera.height + kTile - 1) / kTile;
  // Opaque pixels per tile, carried from chunk to chunk.
  std::vector<uint32_t>& opaque_pixels = workspace.opaque;
  opaque_pixels.assign(uint64_t(tiles_x) * tiles_y, 0);
  // The same as bits, a 32-bit row per tile row (kTile = 32), for the per-cell occlusion test.
  std::vector<uint32_t>& opaque_rows = workspace.opaque_rows;
  opaque_rows.assign(opaque_pixels.size() * kTile, 0);
  std::vector<double> isovalues;
  for (const Surface& surface : scene.surfaces) isovalues.push_back(surface.isovalue);
  const bool exact = scene.method == IntersectionMethod::exact;
  std::array<bool, 32> stops_every_ray{};  // surfaces whose first hit makes any pixel opaque
  for (size_t s = 0; s < scene.surfaces.size() && s < 32; ++s)
    stops_every_ray[s] = scene.surfaces[s].opacity == 1.0f && scene.opaque_threshold <= 1.0f;
  const PixelBatchFrame batch_frame(camera, volume.cell_dims(), isovalues.data(), int(isovalues.size()), exact);
  VisitList& order = workspace.order;
  VisitList& ready = workspace.ready;
  order.clear();
  ready.clear();
  // At their full size at once: growing by doubling would touch (and fault in) twice the memory.
  const size_t chunk_room = std::max<size_t>(1, workspace.chunk_visits) + kPlaneRoom;
  reserve_in_huge_pages(order, chunk_room);
  reserve_in_huge_pages(ready, chunk_room);
  // The binning buffers at the size of the largest chunk this frame can have (no regrowth as the
  // chunks grow), a cell mostly in one tile.
  const uint64_t binning_room = std::min<uint64_t>(chunk_room, layers.entries_from(0) + kPlaneRoom);
  // Prefetching (madvise WILLNEED on the bricks of the next chunk while this one is drawn) pays
  // when the volume is not in memory; it costs a system call per brick when it is. The query that
  // filled the layers has just read those bricks, so it starts off and runs only after a frame
  // that took major page faults (the volume did not stay in memory), for as long as they recur.
  const bool prefetch = workspace.prefetch_next_frame;
  const uint64_t faults_before = major_page_faults();
  if (prefetch) workspace.brick_requested.assign(volume.grid().brick_count(), 0);
  FrameStats total;
  tbb::enumerable_thread_specific<FrameStats> local_stats;
  // Pixel bounds [x0, x1] x [y0, y1] of tile t, and whether every pixel of a rectangle is opaque:
  // shared by the per-cell occlusion test and the layer-level one.
  struct TileRect {
    int32_t x0, y0, x1, y1;
    uint32_t pixels() const { return uint32_t((x1 - x0 + 1) * (y1 - y0 + 1)); }
  };
  auto tile_rect = [&](uint64_t t) {
    const int32_t x0 = int32_t(t % tiles_x) * kTile, y0 = int32_t(t / tiles_x) * kTile;
    return TileRect{x0, y0, std::min<int32_t>(x0 + kTile, camera.width) - 1, std::min<int32_t>(y0 + kTile, camera.height) - 1};
  };
  // On the tiles' opaque bits, which a chunk being drawn meanwhile sets (relaxed atomics: a bit
  // read before it is set only makes the caller more conservative).
  auto all_opaque = [&](uint64_t t, const TileRect& r, int32_t i0, int32_t i1, int32_t j0, int32_t j1) {
    const uint32_t width = uint32_t(i1 - i0 + 1);
    const uint32_t span = (width >= 32 ? ~0u : ((1u << width) - 1)) << (i0 - r.x0);
    for (int32_t j = j0; j <= j1; ++j)
      if ((std::atomic_ref<uint32_t>(opaque_rows[t * kTile + uint32_t(j - r.y0)]).load(std::memory_order_relaxed) & span) != span)
        return false;
    return true;
  };
  // The traversal is rendered a chunk at a time: each tile takes the chunk's cells in order, so
  // every tile (and pixel) sees the same front-to-back sequence as with the whole order at once,
  // while the order and the tile lists stay bounded by the chunk, not the active cell count.
  auto draw = [&](VisitList& chunk) {
    if (chunk.empty()) return;
    // Binning, a counting sort in parallel parts: part k projects its share of the chunk and
    // counts its cells per tile; then each part writes its cells into one array where a tile's
    // cells lie together, the parts in part order, which is the chunk's order. One array reserved
    // at full size, rather than a growing list per tile, costs no reallocation or page faults.
    //
    // Parts of 4096 cells or more, many more than threads: the traversal's thread joins a chunk's
    // binning (as it joins the tile drawing) when it has traversed the next chunk, and a part per
    // thread was already taken by then, which left the binning (a third of a drawing's time
    // where cells are smaller than pixels) to one thread. (1024^3 sphere at level 1, 512^2: 0.97x.)
    const uint32_t parts = uint32_t(std::clamp<uint64_t>(chunk.size() / 4096, 1, 64));
    const uint64_t tile_count = uint64_t(tiles_x) * tiles_y;
    auto& binned = workspace.binned;
    std::vector<uint64_t>& tile_start = workspace.tile_start;
    std::vector<uint64_t>& cursor = workspace.part_cursor;  // counts first, then write positions
    auto& bounds = workspace.bounds;  // resized without zeroing: every slot a chunk reads it writes first
    reserve_in_huge_pages(bounds, binning_room);
    bounds.resize(chunk.size());
    // Each buffer's pages mapped before they are written (a fault each otherwise), as far as this
    // chunk writes: a frame that fills more of them than any before, such as the first after an
    // isovalue with more active cells, took one per 4 KiB (aneurism q=56 after q=120: 300, its
    // first frame 6.8-7.8 ms against 5.8-5.9 now).
    fault_in_ahead(bounds, chunk.size(), workspace.bounds_room);
    // Per part, a count (then write position) per tile and one more slot, where cells that cover
    // no pixel centre go: binning has no branch on it, which would mispredict where cells are
    // smaller than pixels.
    const uint64_t stride = tile_count + 1;
    cursor.assign(uint64_t(parts) * stride, 0);
    auto part_range = [&](uint32_t part) {
      return std::pair<size_t, size_t>{chunk.size() * part / parts, chunk.size() * (part + 1) / parts};
    };
    auto for_each_part = [&](auto&& f) {  // one part a task, so that a thread arriving late finds some
      tbb::parallel_for(uint32_t(0), parts, f, tbb::simple_partitioner());
    };
    for_each_part([&](uint32_t part) {
      uint64_t* counts = cursor.data() + uint64_t(part) * stride;
      const auto [begin, end] = part_range(part);
      const uint64_t no_pixel = project_cells(projection, chunk.data() + begin, end - begin, bounds.data() + begin);
      for (size_t v = begin; v < end; ++v) {
        const std::array<int32_t, 4>& box = bounds[v];
        const bool empty = box[0] > box[1];  // {1, 0, 1, 0}
        const uint32_t tx0 = uint32_t(box[0]) / kTile, tx1 = uint32_t(box[1]) / kTile;
        const uint32_t ty0 = uint32_t(box[2]) / kTile, ty1 = uint32_t(box[3]) / kTile;
        if (tx0 == tx1 && ty0 == ty1) {  // most cells: a few pixels, one tile (or none)
          ++counts[empty ? tile_count : uint64_t(ty0) * tiles_x + tx0];
          continue;
        }
        for (uint32_t ty = ty0; ty <= ty1; ++ty)
          for (uint32_t tx = tx0; tx <= tx1; ++tx) ++counts[uint64_t(ty) * tiles_x + tx];
      }
      local_stats.local().cells_no_pixel += no_pixel;
    });
    tile_start.resize(tile_count + 1);
    uint64_t total_entries = 0;
    for (uint64_t t = 0; t < tile_count; ++t) {
      tile_start[t] = total_entries;
      for (uint32_t part = 0; part < parts; ++part) {
        uint64_t& slot = cursor[uint64_t(part) * stride + t];
        const uint64_t n = slot;
        slot = total_entries;
        total_entries += n;
      }
    }
    tile_start[tile_count] = total_entries;
    // Each part's cells without a pixel are all written to one slot of its own past the end.
    for (uint32_t part = 0; part < parts; ++part) cursor[uint64_t(part) * stride + tile_count] = total_entries + part;
    if (binned.capacity() < total_entries + parts) {
      binned = {};  // no copy of the old contents
      workspace.binned_room = {};
      reserve_in_huge_pages(binned, std::max<uint64_t>(total_entries + parts, binning_room + binning_room / 4));
    }
    binned.resize(total_entries + parts);  // not zeroed, as `bounds`
    fault_in_ahead(binned, total_entries + parts, workspace.binned_room);
    for_each_part([&](uint32_t part) {
      uint64_t* next = cursor.data() + uint64_t(part) * stride;
      const auto [begin, end] = part_range(part);
      for (size_t v = begin; v < end; ++v) {
        const std::array<int32_t, 4>& box = bounds[v];
        const uint32_t tx0 = uint32_t(box[0]) / kTile, tx1 = uint32_t(box[1]) / kTile;
        const uint32_t ty0 = uint32_t(box[2]) / kTile, ty1 = uint32_t(box[3]) / kTile;
        if (tx0 == tx1 && ty0 == ty1) {
          const bool empty = box[0] > box[1];  // {1, 0, 1, 0}, in tile 0: never read
          uint64_t& slot = next[empty ? tile_count : uint64_t(ty0) * tiles_x + tx0];
          const int32_t ox = int32_t(tx0 * kTile), oy = int32_t(ty0 * kTile);
          binned[slot] = {chunk[v], uint8_t(box[0] - ox), uint8_t(box[1] - ox), uint8_t(box[2] - oy), uint8_t(box[3] - oy)};
          slot += !empty;
          continue;
        }
        for (uint32_t ty = ty0; ty <= ty1; ++ty)
          for (uint32_t tx = tx0; tx <= tx1; ++tx) {
            const int32_t ox = int32_t(tx * kTile), oy = int32_t(ty * kTile);
            binned[next[uint64_t(ty) * tiles_x + tx]++] = {
                chunk[v], uint8_t(std::max(box[0], ox) - ox), uint8_t(std::min<int32_t>(box[1], ox + kTile - 1) - ox),
                uint8_t(std::max(box[2], oy) - oy), uint8_t(std::min<int32_t>(box[3], oy + kTile - 1) - oy)};
          }
      }
    });
    // Tiles with the most cells first, each thread taking the next one left: a chunk ends when
    // its last tile does, and a split of the tile range into fixed halves or blocks left one
    // thread drawing a busy tile while the other waited.
    std::vector<uint32_t>& tiles = workspace.tile_order;
    tiles.clear();
    tiles.reserve(tile_count);
    for (uint64_t t = 0; t < tile_count; ++t)
      if (tile_start[t] != tile_start[t + 1]) tiles.push_back(uint32_t(t));
    std::sort(tiles.begin(), tiles.end(), [&](uint32_t a, uint32_t b) {
      const uint64_t na = tile_start[a + 1] - tile_start[a], nb = tile_start[b + 1] - tile_start[b];
      return na != nb ? na > nb : a < b;
    });
    dispatch_voxel_type(volume.type(), [&](auto tag) {
      using T = decltype(tag);
      // One shader per thread, not per tile: its brick cache stays warm and is set up once.
      tbb::enumerable_thread_specific<CellShader<T>> shaders([&] { return CellShader<T>(volume, camera, scene); });
      auto draw_tile = [&](uint64_t t) {
        FrameStats& st = local_stats.local();
        CellShader<T>& shader = shaders.local();
        const TileRect r = tile_rect(t);
        uint32_t opaque = opaque_pixels[t];
        uint32_t* rows = opaque_rows.data() + t * kTile;  // bit i of row j: pixel (x0 + i, y0 + j) is opaque
        const uint32_t tile_pixels = r.pixels();
        // (pixel, cell) pairs of consecutive cells, tested together, then solved and shaded in
        // traversal order: every pixel still sees its cells front to back, and one made opaque
        // by an earlier pair of the batch takes no later ones. (Culling sees the opacity of the
        // last flush, which only makes it more conservative.)
        PixelBatch batch;
        // The cells with pairs in the batch, by tag (at most one per pair).
        std::array<typename CellShader<T>::LoadedCell, PixelBatch::kCapacity> loaded_cells;
        // The survivors' crossings (shade_survivors): each one's root awaited in `roots` (-1:
        // found already) and its shading; per survivor, its pair and where its crossings begin and
        // end.
        RootBatch roots;
        SegmentHit hit[kSurvivorHits];
        int hit_root[kSurvivorHits];
        float hit_shade[kSurvivorHits], hit_specular[kSurvivorHits];
        int survivor[PixelBatch::kCapacity], hit_begin[PixelBatch::kCapacity + 1], hit_end[PixelBatch::kCapacity];
        int live[PixelBatch::kCapacity];
        uint32_t batch_cells = 0;
        auto opaque_at = [&](int32_t i, int32_t j) { return (rows[j - r.y0] >> (i - r.x0)) & 1; };
        auto set_opaque = [&](int32_t i, int32_t j) {
          std::atomic_ref<uint32_t>(rows[j - r.y0]).store(rows[j - r.y0] | 1u << (i - r.x0), std::memory_order_relaxed);
          ++opaque;
        };
        // The exact method's survivors, in passes over many of them at once where shade_segment
        // takes one at a time (each step of that waits on the last): every crossing found (the
        // simple ones solved together in lanes), then each crossing's shading, then the
        // compositing in pair order, which is all that depends on what lies in front. The same
        // arithmetic as shade_segment, so the same pixels.
        auto shade_survivors = [&] {
          // The pairs with candidates, listed without a branch on each (which of a batch's pairs
          // meet a surface is random, and a branch on it mispredicted at every survivor).
          int live_count = 0;
          for (int k = 0; k < batch.count; ++k) {
            live[live_count] = k;
            live_count += batch.candidates[k] != 0;
          }
          int next_live = 0;
          while (next_live < live_count) {
            // The pairs with candidates (still not opaque), as many as fit: survivor n is pair
            // survivor[n], its crossings hit[hit_begin[n], hit_begin[n + 1]). Later passes go
            // over this list, not over the batch, with no branch on pairs that have nothing.
            int survivors = 0, hit_count = 0;
            roots.count = 0;
            for (; next_live < live_count; ++next_live) {
              const int k = live[next_live];
              const uint32_t candidates = uint32_t(batch.candidates[k]);
              if (opaque_at(batch.i[k], batch.j[k])) continue;
              const int surfaces = __builtin_popcount(candidates);
              if (hit_count + 3 * surfaces > kSurvivorHits || roots.count + surfaces > RootBatch::kCapacity) break;
              survivor[survivors] = k;
              hit_begin[survivors++] = hit_count;
              // The pixel is read when it is composited, passes from now.
              __builtin_prefetch(image.pixel(batch.i[k], batch.j[k]), 1);
              __builtin_prefetch(image.depth.data() + uint64_t(batch.j[k]) * camera.width + batch.i[k], 1);
              const Trilinear& field = loaded_cells[batch.tag[k]].field;
              const Vec3 entry{batch.ex[k], batch.ey[k], batch.ez[k]};
              const double length = batch.length[k];
              for (uint32_t m = candidates; m; m &= m - 1) {
                const int s = __builtin_ctz(m);
                const Cubic f = s < PixelBatch::kCubicSurfaces
                                    ? Cubic{batch.fa[s][k], batch.fb[s][k], batch.fc[s][k], batch.fd[s][k]}
                                    : field.along(entry, camera.dir, isovalues[s]);
                double v0, v1;
                if (simple_crossing(f, length, v0, v1)) {
                  hit[hit_count] = {0, s};
                  hit_root[hit_count++] = roots.add(f, length, v0, v1);
                  continue;
                }
                double found[3];
                const int n = cubic_roots_general(f, length, found);
                for (int q = 0; q < n; ++q) {
                  hit[hit_count] = {found[q], s};
                  hit_root[hit_count++] = -1;
                }
              }
            }
            hit_begin[survivors] = hit_count;
            solve_root_batch(roots);
            // Each survivor's crossings on [0, length) (a simple solve may round onto the far
            // end) in ray order, cut after the first of a surface of opacity 1: compositing one
            // gives alpha exactly 1 whatever lies in front (1 - a is exact for a >= 1/2, and
            // rounds back onto 1 - a within half an ulp of 1 below), so nothing behind it shows.
            for (int n = 0; n < survivors; ++n) {
              const int p = survivor[n], begin = hit_begin[n];
              int kept = 0;
              for (int h = begin; h < hit_begin[n + 1]; ++h) {
                SegmentHit c = hit[h];
                if (hit_root[h] >= 0) {
                  c.s = roots.root[hit_root[h]];
                  if (!(c.s < batch.length[p])) continue;
                }
                hit[begin + kept++] = c;
              }
              sort_hits(hit + begin, kept);
              for (int h = 0; h < kept; ++h)
                if (stops_every_ray[hit[begin + h].surface]) {
                  kept = h + 1;
                  break;
                }
              hit_end[n] = begin + kept;
            }
            // The shading of every crossing kept.
            uint32_t loaded = ~0u;
            for (int n = 0; n < survivors; ++n) {
              const int p = survivor[n];
              if (batch.tag[p] != loaded) {
                loaded = batch.tag[p];
                shader.restore(loaded_cells[loaded]);
              }
              const Vec3 entry{batch.ex[p], batch.ey[p], batch.ez[p]};
              for (int h = hit_begin[n]; h < hit_end[n]; ++h)
                shader.shading_terms(entry + camera.dir * hit[h].s, hit_shade[h], hit_specular[h]);
            }
            // Compositing, in traversal order.
            for (int n = 0; n < survivors; ++n) {
              const int p = survivor[n];
              const int32_t i = batch.i[p], j = batch.j[p];
              if (opaque_at(i, j)) continue;  // since an earlier pair of the batch
              float* rgba = image.pixel(i, j);
              double* depth = image.depth.data() + uint64_t(j) * camera.width + i;
              for (int h = hit_begin[n]; h < hit_end[n]; ++h) {
                if (rgba[3] >= scene.opaque_threshold) break;
                CellShader<T>::composite_hit(scene.surfaces[hit[h].surface], hit_shade[h], hit_specular[h],
                                             batch.t0[p] + hit[h].s, rgba, depth);
                ++st.hits;
              }
              if (rgba[3] >= scene.opaque_threshold) set_opaque(i, j);
            }
          }
        };
        auto flush = [&] {
          if (batch.count == 0) return;
          const int meeting = test_pixel_batch(batch_frame, batch);
          st.pixels_intersected += meeting;
          if (meeting && exact) {
            shade_survivors();
            batch.count = 0;
            batch_cells = 0;
            return;
          }
          uint32_t loaded = ~0u;
          for (int k = 0; meeting && k < batch.count; ++k) {
            if (!batch.candidates[k]) continue;
            const int32_t i = batch.i[k], j = batch.j[k];
            // Opaque since the pair was added (an earlier pair of the batch): the tile's bits say
            // so exactly as the pixel's alpha would, without a trip to the frame buffer.
            if ((rows[j - r.y0] >> (i - r.x0)) & 1) continue;
            float* rgba = image.pixel(i, j);
            if (batch.tag[k] != loaded) {
              loaded = batch.tag[k];
              shader.restore(loaded_cells[loaded]);
            }
            double* depth = image.depth.data() + uint64_t(j) * camera.width + i;
            shader.shade_segment(uint32_t(batch.candidates[k]), batch.t0[k], {batch.ex[k], batch.ey[k], batch.ez[k]},
                                 batch.length[k], rgba, depth, st, /*unproved=*/true);
            if (rgba[3] >= scene.opaque_threshold) set_opaque(i, j);
          }
          batch.count = 0;
          batch_cells = 0;
        };
        // No software prefetch of the cells' voxels: measured, requesting each cell's corner rows
        // 16 cells ahead and each survivor's gradient block cost more than the misses it hid
        // (aneurism 512^2: 17-25% more instructions, frames 3-7% slower); the corner rows alone,
        // 4 or 8 cells ahead in the tile's list, changed nothing.
        const uint64_t list_end = tile_start[t + 1];
        for (uint64_t n = tile_start[t]; n < list_end; ++n) {
          const ProjectedCell& p = binned[n];
          if (opaque == tile_pixels) {
            ++st.cells_culled;
            continue;
          }
          const int32_t i0 = r.x0 + p.i0, i1 = r.x0 + p.i1, j0 = r.y0 + p.j0, j1 = r.y0 + p.j1;
          // Occlusion test over the bounding box, on the tile's opaque bits.
          const uint32_t width = uint32_t(i1 - i0 + 1);
          const uint32_t span = (width >= 32 ? ~0u : ((1u << width) - 1)) << (i0 - r.x0);
          if (rows_cover(rows, p.j0, p.j1, span)) {
            ++st.cells_culled;
            continue;
          }
          const CellVisit& c = p.cell;
          ++st.cells_visited;
          // The cell takes the next slot, kept only once it has a pair in the batch.
          const uint32_t active = shader.load_into(loaded_cells[batch_cells], c.x, c.y, c.z, c.surfaces);
          if (!active) continue;
          const uint32_t cell[3] = {c.x, c.y, c.z};
          const uint64_t last = batch_frame.last_faces(cell);
          uint32_t tag = ~0u;
          for (int32_t j = j0; j <= j1; ++j)
            for (int32_t i = i0; i <= i1; ++i) {
              if ((rows[j - r.y0] >> (i - r.x0)) & 1) continue;
              if (tag == ~0u) tag = batch_cells++;
              // Where a survivor will composite (the exact method's survivors prefetch their own).
              if (!exact) __builtin_prefetch(image.pixel(i, j), 1);
              batch.add(i, j, cell, last, active, loaded_cells[tag].field, tag);
              if (batch.full()) {
                flush();  // empties the batch; the cell moves to slot 0 for its remaining pairs
                if (tag != 0) loaded_cells[0] = loaded_cells[tag];
                tag = ~0u;
              }
            }
        }
        flush();
        std::atomic_ref<uint32_t>(opaque_pixels[t]).store(opaque, std::memory_order_relaxed);
      };
      std::atomic<size_t> next{0};
      const int workers = int(std::min<size_t>(tiles.size(), size_t(std::max(1, tbb::this_task_arena::max_concurrency()))));
      tbb::parallel_for(tbb::blocked_range<int>(0, workers, 1), [&](const tbb::blocked_range<int>&) {
        for (size_t k; (k = next.fetch_add(1, std::memory_order_relaxed)) < tiles.size();) draw_tile(tiles[k]);
      }, tbb::simple_partitioner());
    });
    chunk.clear();
  };
  uint64_t drawn = 0;  // visits rendered so far this frame
  // The traversal is serial: without prefetching, a full chunk is drawn by a task while this
  // thread traverses the next one (which the tile loop cannot start before), and the first
  // chunks are small so that little of the traversal runs with nothing drawn beside it.
  tbb::task_group drawing;
  bool drawing_ready = false;  // a task is drawing `ready`
  struct WaitOnExit {          // an exception from the traversal must not leave the task running
    tbb::task_group& group;
    bool& active;
    ~WaitOnExit() {
      if (!active) return;
      try {
        group.wait();
      } catch (...) {
      }
    }
  } wait_on_exit{drawing, drawing_ready};
  auto finish_drawing = [&] {
    if (!drawing_ready) return;
    drawing_ready = false;
    drawing.wait();  // rethrows what the draw threw
  };
  const size_t full_chunk = std::max<size_t>(1, workspace.chunk_visits);
  size_t chunk_limit = prefetch ? full_chunk : std::min<size_t>(full_chunk, 4096);
  // The traversal's next chunk goes into `order`: its pages mapped as far as the chunk mostly
  // reaches (its limit and kPlaneRoom more; pages past that take their faults). The two lists
  // trade places, and their mapped rooms with them, as chunks are handed on.
  auto map_order_ahead = [&] { fault_in_ahead(order, chunk_limit + kPlaneRoom, workspace.order_room); };
  auto swap_lists = [&] {
    std::swap(ready, order);
    std::swap(workspace.ready_room, workspace.order_room);
  };
  map_order_ahead();
  // Draws everything pending, in traversal order.
  auto draw_pending = [&] {
    finish_drawing();
    drawn += ready.size() + order.size();
    draw(ready);
    draw(order);
  };
  // A full chunk: without prefetching it is drawn by a task; with it, its bricks are requested
  // and the previous chunk is drawn while the kernel reads them.
  auto chunk_full = [&] {
    if (!prefetch) {
      finish_drawing();  // the task has drawn and emptied `ready`
      drawn += order.size();
      swap_lists();
      drawing_ready = true;
      drawing.run([&] { draw(ready); });
      chunk_limit = std::min(full_chunk, 2 * chunk_limit);
      map_order_ahead();
      return;
    }
    uint64_t last = ~0ull;
    const BrickGrid& grid = volume.grid();
    for (const CellVisit& c : order) {
      const uint64_t b = grid.index(grid.brick_of(0, c.x), grid.brick_of(1, c.y), grid.brick_of(2, c.z));
      if (b == last || workspace.brick_requested[b]) continue;
      workspace.brick_requested[b] = 1;
      last = b;
      volume.prefetch_brick(b);
    }
    drawn += ready.size();
    draw(ready);
    swap_lists();
    map_order_ahead();
  };
  // Layer-level occlusion: before layer l, test the pixels under the bounding rectangle of all
  // cells from layer l inwards; a stale buffer (cells still pending) only makes the test more
  // conservative, never wrong. True when every pixel centre under the rectangle is opaque.
  auto box_is_covered = [&](const CellBox& box) {
    // The box's screen rectangle from the same linear forms binning projects cells with, widened
    // by a millionth of a pixel so that rounding can never leave out a pixel centre a cell of the
    // box is binned to.
    double a_min = a0, a_max = a0, b_min = b0, b_max = b0;
    for (int k = 0; k < 3; ++k) {
      const double lo = box.low[k], hi = double(box.high[k]) + 1;
      const double al = sx[k] * lo, ah = sx[k] * hi, bl = sy[k] * lo, bh = sy[k] * hi;
      a_min += std::min(al, ah), a_max += std::max(al, ah);
      b_min += std::min(bl, bh), b_max += std::max(bl, bh);
    }
    const double widen = 1e-6;
    const double i_lo = std::max(0.0, std::ceil(a_min - 0.5 - widen)), i_hi = std::min(double(camera.width) - 1, std::floor(a_max - 0.5 + widen));
    const double j_lo = std::max(0.0, std::ceil(b_min - 0.5 - widen)), j_hi = std::min(double(camera.height) - 1, std::floor(b_max - 0.5 + widen));
    if (i_lo > i_hi || j_lo > j_hi) return true;  // covers no pixel centre: nothing inside can show
    const int32_t i0 = int32_t(i_lo), i1 = int32_t(i_hi), j0 = int32_t(j_lo), j1 = int32_t(j_hi);
    {
      // Most rectangles that are not covered show it at their centre: one bit decides them.
      const uint32_t ci = uint32_t(i0 + i1) / 2, cj = uint32_t(j0 + j1) / 2;
      const uint64_t t = uint64_t(cj / kTile) * tiles_x + ci / kTile;
      const uint32_t row = std::atomic_ref<uint32_t>(opaque_rows[t * kTile + cj % kTile]).load(std::memory_order_relaxed);
      if (!((row >> (ci % kTile)) & 1)) return false;
    }
    for (uint32_t ty = uint32_t(j0) / kTile; ty <= uint32_t(j1) / kTile; ++ty)
      for (uint32_t tx = uint32_t(i0) / kTile; tx <= uint32_t(i1) / kTile; ++tx) {
        const uint64_t t = uint64_t(ty) * tiles_x + tx;
        const TileRect r = tile_rect(t);
        if (std::atomic_ref<uint32_t>(opaque_pixels[t]).load(std::memory_order_relaxed) == r.pixels()) continue;
        if (!all_opaque(t, r, std::max(i0, r.x0), std::min(i1, r.x1), std::max(j0, r.y0), std::min(j1, r.y1))) return false;
      }
    return true;
  };
  // Drawing early for a layer test pays only where a test then passes. Where none did last frame
  // (aneurism's open vessels: every test fails, and the early drawing cost 5-8% of its frames), the
  // next kEarlyDrawRest frames test against the buffer as it is; then they try again.
  const bool early_draws = workspace.early_draw_rest == 0;
  if (!early_draws) --workspace.early_draw_rest;
  uint32_t early_drawn = 0;
  auto enter_layer = [&](uint64_t l) -> bool {
    if (!scene.layer_culling || l == 0) return true;
    const uint64_t inside = layers.entries_from(l);
    if (inside < kCullingMinimumEntries) return true;  // too little to save to pay for the test
    const CellBox& box = layers.inner_box(l);
    // First against the buffer as it is (pending cells only make it more conservative); if that
    // fails and enough is pending, draw it and test again. Drawing early costs a tile pass, so
    // the pending amount that justifies it grows with what has been drawn (a few passes a frame).
    bool covered = box_is_covered(box);
    const size_t pending = order.size() + (drawing_ready ? 0 : ready.size());  // a drawing task owns `ready`
    if (!covered && early_draws && pending >= std::max<uint64_t>(kCullingFlushVisits, drawn / 4)) {
      draw_pending();
      ++early_drawn;
      covered = box_is_covered(box);
    }
    if (!covered) return true;
    total.layers_skipped = layers.layer_count() - l;
    total.entries_skipped = inside;
    return false;
  };
  // Block-level occlusion: a block of a plane whose box covers only opaque pixel centres cannot
  // show (every cell's pixels lie in it). Near blocks are tested against the buffer as it is;
  // before the first far block everything pending is drawn, since the far planes lie behind all
  // of it and are where most of a closed surface hides.
  //
  // A test costs about what drawing one cell it might leave out does, so where few pass (open
  // surfaces such as aneurism's vessels: 1 test in 20, with blocks of a few cells) they cost more
  // than they save: after a frame where fewer than 1 in kBlockTestPassRate of the near (or far)
  // planes' tests passed, the next kBlockTestRest frames do not test those, then try again.
  uint64_t tested[2] = {0, 0}, passed[2] = {0, 0};  // near, far
  const bool block_tests[2] = {workspace.block_test_rest[0] == 0, workspace.block_test_rest[1] == 0};
  for (uint32_t& rest : workspace.block_test_rest)
    if (rest > 0) --rest;
  auto keep_block = [&](const CellBox& box, bool far) -> bool {
    if (!scene.layer_culling || !block_tests[far]) return true;
    ++tested[far];
    if (!box_is_covered(box)) return true;
    ++passed[far];
    return false;
  };
  // The traversal appends to `order` itself (never touched while a plane is being appended); a
  // full chunk is handed on between layers, and everything is drawn before the far planes when
  // their blocks are tested this frame. (When the far tests rest, that drawing would only stop
  // the traversal from running beside it: aneurism, where they rest 7 frames in 8, 0.97-0.98x.)
  const uint64_t block_entries_skipped = layers.traverse(
      camera.dir, order,
      [&](bool far_next) {
        if (far_next && scene.layer_culling && block_tests[1]) {
          draw_pending();
          // Nothing is left to draw beside the far planes' traversal: start again with a small
          // chunk, or the other threads wait for a whole doubled one. (Not after a layer test's
          // drawing: that one needs a large pending amount to be worth its tile pass.)
          if (!prefetch) chunk_limit = std::min<size_t>(full_chunk, 4096);
        } else if (order.size() >= chunk_limit) {
          chunk_full();
        }
      },
      enter_layer, keep_block);
  draw_pending();
  for (int far = 0; far < 2; ++far)
    if (tested[far] > 0 && passed[far] * kBlockTestPassRate < tested[far]) workspace.block_test_rest[far] = kBlockTestRest;
  total.blocks_skipped = passed[0] + passed[1];
  total.blocks_tested = tested[0] + tested[1];
  total.block_entries_skipped = block_entries_skipped;
  total.early_draws = early_drawn;
  for (const FrameStats& s : local_stats) total.add(s);
  stats = total;
  stats.prefetched = prefetch;
  workspace.prefetch_next_frame = major_page_faults() > faults_before;
  if (early_drawn > 0 && total.layers_skipped == 0) workspace.early_draw_rest = kEarlyDrawRest;
}

}  // namespace matryoshka
