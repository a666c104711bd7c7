// The k-d partition of a volume's brick grid into one axis-aligned block per rank, and the
// front-to-back order of the blocks for a parallel view (formats/partition.md). No MPI here.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/vec3.h"
#include "volume/volume.h"

namespace matryoshka {

// Bricks [low, high) per axis.
struct BrickBox {
  std::array<uint64_t, 3> low{0, 0, 0}, high{0, 0, 0};
  uint64_t brick_count() const { return (high[0] - low[0]) * (high[1] - low[1]) * (high[2] - low[2]); }
  bool contains(uint64_t bx, uint64_t by, uint64_t bz) const {
    return bx >= low[0] && bx < high[0] && by >= low[1] && by < high[1] && bz >= low[2] && bz < high[2];
  }
};

// An inner node of the k-d tree: cells with coordinate < plane (in cells) on `axis` go to `low`.
// A child >= 0 is a node index, a child < 0 is block -(child + 1).
struct KdNode {
  int axis = 0;
  uint64_t plane_brick = 0;  // the split, in bricks: bricks < plane_brick are on the low side
  int64_t low = 0, high = 0;
};

struct Partition {
  uint32_t ranks = 0;
  std::vector<BrickBox> blocks;  // block r belongs to rank r
  std::vector<KdNode> nodes;     // nodes[0] is the root (none for one rank)
  // The volume it was built from (checked before rendering) and the trees' variant.
  std::string volume_name, tree_variant;
  uint64_t volume_fingerprint = 0;
  Dims dims{0, 0, 0};
  uint32_t brick_edge = 0;
  // What the split balanced (formats/partition.md): "cells", or "active" / "ranges" over the
  // isovalues, with each block's weight (empty for "cells"). Informative for readers.
  std::string balance = "cells";
  std::vector<double> balance_isovalues;
  std::vector<uint64_t> block_weights;

  // Blocks front to back for rays along `dir` (voxel-index coordinates): at every split the side
  // the rays enter first. Rays parallel to a split plane never cross it; its low side goes first.
  std::vector<uint32_t> order(const Vec3& dir) const;
  // Cells [low, high) of block r, and the per-brick flags of its bricks.
  std::array<uint64_t, 3> cell_low(uint32_t r) const;
  std::array<uint64_t, 3> cell_high(uint32_t r) const;
  std::vector<uint8_t> brick_flags(const BrickGrid& grid, uint32_t r) const;
  uint64_t cell_count(uint32_t r) const;

  nlohmann::json to_json() const;
  // Parses and checks a partition (every cell in exactly one block, the tree well formed);
  // throws Error naming `path` and the field.
  static Partition from_json(const nlohmann::json& j, const std::string& path);
};

// Cells brick (x, y, z) owns (volume.md "Brick grid").
uint64_t owned_cell_count(const BrickGrid& grid, uint64_t x, uint64_t y, uint64_t z);

// Splits the brick grid into `ranks` blocks: at each node the longest axis (in cells) that can be
// cut so both sides get at least as many bricks as ranks, at the brick plane that divides the cells
// closest to the ranks' ratio (floor(n/2) : ceil(n/2)). Throws Error when the grid has fewer
// bricks than ranks.
Partition split_bricks(const BrickGrid& grid, uint32_t ranks);

// The same split balanced on per-brick weights (brick index order; e.g. active-cell counts from
// distributed/balance.h) instead of cells. At each node the axis whose best plane comes closest to
// the ranks' ratio of the node's weight, the longest among those within kAxisTolerance of the
// closest; a node whose bricks weigh nothing is split on cells. Block weights are filled in.
constexpr double kAxisTolerance = 0.02;
Partition split_bricks_weighted(const BrickGrid& grid, uint32_t ranks, const std::vector<uint64_t>& brick_weights);

// The voxels next to a block that its cells' central differences read but its bricks do not hold:
// for each brick outside the block that meets the block's voxel box grown by one voxel (clipped to
// the volume), the part of that brick's stored voxels inside the grown box.
struct GhostPart {
  uint64_t brick = 0;
  std::array<uint64_t, 3> origin{0, 0, 0};  // first voxel (volume coordinates)
  std::array<uint32_t, 3> extent{0, 0, 0};
  uint64_t voxels() const { return uint64_t(extent[0]) * extent[1] * extent[2]; }
};
std::vector<GhostPart> ghost_parts(const BrickGrid& grid, const BrickBox& block);

// Names of the files of block r inside a partition directory.
std::string block_tree_name(uint32_t r);
std::string block_ghost_name(uint32_t r);
constexpr const char* kPartitionFileName = "partition.json";

}  // namespace matryoshka
