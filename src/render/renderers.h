// The three frame renderers. All write premultiplied RGBA and first-hit depth into an Image, run
// in parallel over screen tiles, and give the same image for any thread count.
#pragma once
#include <cstdint>
#include <array>
#include <vector>

#include "core/huge_pages.h"
#include "core/uninitialised_allocator.h"
#include "layers/matryoshka_layers.h"
#include "render/camera.h"
#include "render/cell_shader.h"
#include "render/image_io.h"
#include "render/scene.h"
#include "volume/volume.h"

namespace matryoshka {

// Matryoshka: the layers' front-to-back cell order, each cell projected (one hull per frame),
// culled against the opacity buffer, rasterised and intersected.
struct ProjectedCell {
  CellVisit cell;          // a copy, so a tile reads its list front to back and not the chunk at random
  uint8_t i0, i1, j0, j1;  // pixel centres of the cell's projected bounding box in this tile (inclusive,
                           // from the tile's corner): 20 bytes a copy, not 32, and no clipping per tile
};
// Buffers a session keeps between frames so a frame allocates nothing.
struct MatryoshkaWorkspace {
  VisitList order;                                // one chunk of the traversal
  UninitialisedVector<ProjectedCell> binned;      // that chunk's cells by screen tile (a counting sort)
  std::vector<uint64_t> tile_start;               // tile t's cells: binned[tile_start[t], tile_start[t + 1])
  std::vector<uint64_t> part_cursor;              // per (binning part, tile): the next slot of binned
  std::vector<uint32_t> tile_order;               // the chunk's tiles with cells, the busiest first
  UninitialisedVector<std::array<int32_t, 4>> bounds;  // per visit of the chunk: its pixel box (i0 > i1: none)
  std::vector<uint32_t> opaque;                   // opaque pixels per tile so far
  std::vector<uint32_t> opaque_rows;              // the same pixels as bits, one word per tile row
  VisitList ready;                                // the previous chunk, drawn while `order`'s bricks load
  std::vector<uint8_t> brick_requested;           // bricks prefetched this frame
  bool prefetch_next_frame = false;               // set after a frame that took major page faults
  uint32_t early_draw_rest = 0;                   // frames left whose layer tests do not draw early
  uint32_t block_test_rest[2] = {0, 0};           // frames left without block tests, near and far planes
  size_t chunk_visits = size_t(1) << 16;          // traversal visits drawn per chunk (16 bytes each)
  // How much of order, ready, bounds and binned has had its pages mapped ahead (fault_in_ahead).
  MappedRoom order_room, ready_room, bounds_room, binned_room;
};
void render_matryoshka_frame(const Volume& volume, const MatryoshkaLayers& layers, const Camera& camera,
                             const Scene& scene, Image& image, FrameStats& stats, MatryoshkaWorkspace& workspace);
// Clears `image` to the camera's size, reusing its memory.
void reset_image(Image& image, uint32_t width, uint32_t height);

// Min and max of the voxels of each block of `size`^3 cells: the empty-space skipping structure
// of the classic ray caster (Parker et al.). Built by reading the whole volume once.
class MacrocellGrid {
 public:
  MacrocellGrid(const Volume& volume, uint32_t size = 8);
  uint32_t size() const { return size_; }
  const Dims& counts() const { return counts_; }
  bool spans(uint64_t mx, uint64_t my, uint64_t mz, double q) const {
    const uint64_t i = (mz * counts_[1] + my) * counts_[0] + mx;
    return minimum_[i] <= q && q <= maximum_[i];
  }
  uint64_t bytes() const { return (minimum_.size() + maximum_.size()) * sizeof(double); }

 private:
  uint32_t size_;
  Dims counts_;
  std::vector<double> minimum_, maximum_;
};

// Ray casting: a 3D DDA along every pixel's ray. With `macrocells` null it visits every cell (the
// reference renderer, ground truth for ordering); with a grid it skips blocks that hold no
// isovalue (the ray-casting baseline).
void render_raycast_frame(const Volume& volume, const MacrocellGrid* macrocells, const Camera& camera,
                          const Scene& scene, Image& image, FrameStats& stats);

}  // namespace matryoshka
