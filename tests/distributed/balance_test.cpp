// The split balanced on per-brick weights against brute force (every brick in one block, each
// node's plane as close to the ranks' ratio as any plane of any axis allows, block weights the
// sums of their bricks), and the active-cell weights against a voxel-by-voxel count.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <random>

#include "core/error.h"
#include "distributed/balance.h"
#include "distributed/partition.h"
#include "generate/procedural.h"
#include "test_support.h"

namespace matryoshka {
namespace {

// Weight of the bricks of `box` whose coordinate on `axis` is below `plane` (brute force).
uint64_t low_weight(const BrickGrid& grid, const std::vector<uint64_t>& w, const BrickBox& box, int axis, uint64_t plane) {
  uint64_t sum = 0;
  for (uint64_t z = box.low[2]; z < box.high[2]; ++z)
    for (uint64_t y = box.low[1]; y < box.high[1]; ++y)
      for (uint64_t x = box.low[0]; x < box.high[0]; ++x) {
        const uint64_t c[3] = {x, y, z};
        if (c[axis] < plane) sum += w[grid.index(x, y, z)];
      }
  return sum;
}

// Checks every node of `p` against all planes of all axes of its box: none is closer to the
// ranks' ratio than the chosen one by more than the tolerance the split allows itself.
void check_nodes(const BrickGrid& grid, const std::vector<uint64_t>& weights, const Partition& p) {
  std::vector<uint64_t> cells(grid.brick_count());
  for (uint64_t i = 0; i < cells.size(); ++i) {
    const auto c = grid.coords(i);
    cells[i] = owned_cell_count(grid, c[0], c[1], c[2]);
  }
  // Returns the ranks under `child`.
  std::function<uint32_t(int64_t, const BrickBox&)> walk = [&](int64_t child, const BrickBox& box) -> uint32_t {
    if (child < 0) {
      const uint32_t r = uint32_t(-child - 1);
      EXPECT_EQ(p.blocks[r].low, box.low);
      EXPECT_EQ(p.blocks[r].high, box.high);
      return 1;
    }
    const KdNode& node = p.nodes[size_t(child)];
    BrickBox low = box, high = box;
    low.high[node.axis] = node.plane_brick;
    high.low[node.axis] = node.plane_brick;
    const uint32_t n_low = walk(node.low, low), n_high = walk(node.high, high), n = n_low + n_high;
    EXPECT_EQ(n_low, n / 2);
    uint64_t total = low_weight(grid, weights, box, 0, box.high[0]);
    const std::vector<uint64_t>& w = total > 0 ? weights : cells;
    if (total == 0) total = low_weight(grid, cells, box, 0, box.high[0]);
    const double want = double(n / 2) / n;
    double best = 2;
    for (int a = 0; a < 3; ++a) {
      const uint64_t span = box.high[a] - box.low[a], cross = box.brick_count() / std::max<uint64_t>(1, span);
      for (uint64_t q = box.low[a] + 1; q < box.high[a]; ++q)
        if ((q - box.low[a]) * cross >= n / 2 && (box.high[a] - q) * cross >= n - n / 2)
          best = std::min(best, std::fabs(double(low_weight(grid, w, box, a, q)) / double(total) - want));
    }
    const double chosen = std::fabs(double(low_weight(grid, w, box, node.axis, node.plane_brick)) / double(total) - want);
    EXPECT_LE(chosen, best + kAxisTolerance + 1e-12) << "node " << child;
    return n;
  };
  BrickBox all;
  all.high = {grid.counts[0], grid.counts[1], grid.counts[2]};
  if (p.ranks > 1) {
    EXPECT_EQ(walk(0, all), p.ranks);
  }
}

TEST(Balance, WeightedSplitAgainstBruteForce) {
  std::mt19937 rng(11);
  for (const Dims dims : {Dims{129, 97, 65}, Dims{200, 90, 33}, Dims{2, 2, 600}}) {
    const BrickGrid grid(dims, 16);
    // Weights: uniform noise; all in one corner (an off-centre object); none at all.
    std::vector<std::vector<uint64_t>> cases(3, std::vector<uint64_t>(grid.brick_count(), 0));
    std::uniform_int_distribution<uint64_t> u(0, 5000);
    for (uint64_t b = 0; b < grid.brick_count(); ++b) {
      const auto c = grid.coords(b);
      cases[0][b] = u(rng);
      if (c[0] * 3 < grid.counts[0] && c[1] * 2 < grid.counts[1]) cases[1][b] = 1 + u(rng);
    }
    for (const auto& weights : cases)
      for (uint32_t n = 1; n <= 9 && n <= grid.brick_count(); ++n) {
        const Partition p = split_bricks_weighted(grid, n, weights);
        std::vector<int> owners(grid.brick_count(), 0);
        std::vector<uint64_t> sums(n, 0);
        for (uint32_t r = 0; r < n; ++r) {
          const auto flags = p.brick_flags(grid, r);
          for (uint64_t b = 0; b < grid.brick_count(); ++b)
            if (flags[b]) ++owners[b], sums[r] += weights[b];
        }
        for (uint64_t b = 0; b < grid.brick_count(); ++b) ASSERT_EQ(owners[b], 1) << "brick " << b << " n " << n;
        ASSERT_EQ(p.block_weights.size(), n);
        for (uint32_t r = 0; r < n; ++r) EXPECT_EQ(p.block_weights[r], sums[r]);
        check_nodes(grid, weights, p);
        // The JSON form carries the weights and parses back.
        const Partition q = Partition::from_json(p.to_json(), "partition.json");
        EXPECT_EQ(q.block_weights, p.block_weights);
      }
  }
}

// On uniform weights the weighted split is as balanced as the cell split; on weights in one
// corner it is far better balanced in weight than the cell split.
TEST(Balance, WeightedSplitBalancesWhatTheCellSplitDoesNot) {
  const BrickGrid grid(Dims{257, 257, 257}, 16);
  std::vector<uint64_t> corner(grid.brick_count(), 0);
  for (uint64_t b = 0; b < grid.brick_count(); ++b) {
    const auto c = grid.coords(b);
    if (c[0] < 5 && c[1] < 6 && c[2] < 7) corner[b] = 100 + (b * 7919) % 300;
  }
  for (uint32_t n : {2u, 4u, 7u, 8u}) {
    auto imbalance = [&](const Partition& p) {
      uint64_t total = 0, most = 0;
      for (uint32_t r = 0; r < n; ++r) {
        uint64_t s = 0;
        const auto flags = p.brick_flags(grid, r);
        for (uint64_t b = 0; b < grid.brick_count(); ++b) s += flags[b] * corner[b];
        total += s, most = std::max(most, s);
      }
      return double(most) / (double(total) / n);
    };
    const double cells = imbalance(split_bricks(grid, n)), weighted = imbalance(split_bricks_weighted(grid, n, corner));
    EXPECT_GT(cells, 0.8 * n) << n;  // the corner lies (mostly) in one cell-balanced block
    EXPECT_LT(weighted, 1.35) << n;
  }
}

TEST(Balance, ActiveCellWeightsEqualAVoxelByVoxelCount) {
  testing::ScratchDirectory dir;
  for (const VoxelType type : {VoxelType::u8, VoxelType::f32}) {
    GenerateOptions g;
    g.field = Field::torus;
    g.dims = {45, 38, 29};
    g.type = type;
    g.brick_edge = 8;
    const std::string path = dir.path("t.vol");
    generate_volume(path, g);
    const Volume v(path);
    const double scale = type == VoxelType::u8 ? 255 : 1;
    const std::vector<double> isos{0.5 * scale, 0.8 * scale, 0.5 * scale + 0.25, 2 * scale};
    const BrickGrid& grid = v.grid();
    std::vector<uint64_t> active(grid.brick_count(), 0), ranges(grid.brick_count(), 0);
    // Cells from their eight corners; bricks' ranges from every voxel they store.
    for (uint64_t z = 0; z + 1 < g.dims[2]; ++z)
      for (uint64_t y = 0; y + 1 < g.dims[1]; ++y)
        for (uint64_t x = 0; x + 1 < g.dims[0]; ++x) {
          double lo = INFINITY, hi = -INFINITY;
          for (int k = 0; k < 8; ++k) {
            const double s = v.voxel(x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2));
            lo = std::min(lo, s), hi = std::max(hi, s);
          }
          for (double q : isos) active[grid.index(x / 8, y / 8, z / 8)] += lo <= q && q <= hi;
        }
    for (uint64_t b = 0; b < grid.brick_count(); ++b) {
      const auto c = grid.coords(b);
      const auto o = grid.origin(c[0], c[1], c[2]);
      const auto e = grid.extent(c[0], c[1], c[2]);
      double lo = INFINITY, hi = -INFINITY;
      for (uint64_t z = o[2]; z < o[2] + e[2]; ++z)
        for (uint64_t y = o[1]; y < o[1] + e[1]; ++y)
          for (uint64_t x = o[0]; x < o[0] + e[0]; ++x) lo = std::min(lo, v.voxel(x, y, z)), hi = std::max(hi, v.voxel(x, y, z));
      for (double q : isos) ranges[b] += (lo <= q && q <= hi) * owned_cell_count(grid, c[0], c[1], c[2]);
    }
    EXPECT_EQ(active_weights(v, isos), active);
    EXPECT_EQ(range_weights(v, isos), ranges);
    uint64_t total = 0;
    for (uint64_t a : active) total += a;
    EXPECT_GT(total, 0u);
    // Only bricks that can hold an active cell are read.
    for (uint64_t b = 0; b < grid.brick_count(); ++b)
      if (active[b] > 0) {
        const auto m = bricks_meeting(v, isos);
        EXPECT_TRUE(std::binary_search(m.begin(), m.end(), b)) << b;
      }
  }
}

// Partitions written before the split could balance anything but cells have no balance fields.
TEST(Balance, OldPartitionsWithoutBalanceFieldsAreRead) {
  const BrickGrid grid(Dims{65, 65, 65}, 16);
  nlohmann::json j = split_bricks(grid, 3).to_json();
  EXPECT_EQ(j["balance"], "cells");
  EXPECT_FALSE(j.contains("balance_isovalues"));
  j.erase("balance");
  const Partition p = Partition::from_json(j, "old.json");
  EXPECT_EQ(p.balance, "cells");
  EXPECT_TRUE(p.block_weights.empty());
  std::vector<uint64_t> w(grid.brick_count(), 1);
  nlohmann::json k = split_bricks_weighted(grid, 3, w).to_json();
  k["blocks"][1].erase("weight");
  EXPECT_THROW(Partition::from_json(k, "P.json"), Error);
}

TEST(Balance, ModeNames) {
  for (const char* name : {"cells", "active", "ranges"}) {
    BalanceMode m;
    ASSERT_TRUE(parse_balance_mode(name, m));
    EXPECT_STREQ(balance_mode_name(m), name);
  }
  BalanceMode m;
  EXPECT_FALSE(parse_balance_mode("voxels", m));
}

}  // namespace
}  // namespace matryoshka
