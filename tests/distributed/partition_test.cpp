// The k-d partition (src/distributed/partition.*) against brute force: every brick in exactly one
// block, balanced blocks, a visibility order that no ray contradicts, ghost parts that hold every
// voxel a block's gradients read from other bricks, and partition.json checked as specified.
#include <gtest/gtest.h>

#include <random>

#include "core/error.h"
#include "distributed/partition.h"

namespace matryoshka {
namespace {

bool in_block(const Partition& p, uint32_t r, const Vec3& x) {
  const auto lo = p.cell_low(r), hi = p.cell_high(r);
  for (int a = 0; a < 3; ++a)
    if (!(x[a] >= double(lo[a]) && x[a] < double(hi[a]))) return false;
  return true;
}

TEST(Partition, EveryBrickInExactlyOneBlockForAnyRankCount) {
  for (const Dims dims : {Dims{65, 65, 65}, Dims{200, 90, 33}, Dims{17, 300, 129}, Dims{2, 2, 600}}) {
    const BrickGrid grid(dims, 16);
    for (uint32_t n = 1; n <= 9 && n <= grid.brick_count(); ++n) {
      const Partition p = split_bricks(grid, n);
      std::vector<int> owners(grid.brick_count(), 0);
      for (uint32_t r = 0; r < n; ++r)
        for (uint64_t b = 0; b < grid.brick_count(); ++b) owners[b] += p.brick_flags(grid, r)[b];
      for (uint64_t b = 0; b < grid.brick_count(); ++b) ASSERT_EQ(owners[b], 1) << "brick " << b << " n " << n;
      uint64_t cells = 0, most = 0;
      for (uint32_t r = 0; r < n; ++r) cells += p.cell_count(r), most = std::max(most, p.cell_count(r));
      EXPECT_EQ(cells, (dims[0] - 1) * (dims[1] - 1) * (dims[2] - 1));
      // Balanced on cells up to the brick granularity: no block above twice the mean on these grids.
      if (grid.brick_count() >= 4 * n) {
        EXPECT_LE(double(most), 2.0 * double(cells) / n) << "n " << n;
      }
      // The JSON form parses back to the same blocks (from_json checks coverage on its own).
      const Partition q = Partition::from_json(p.to_json(), "partition.json");
      for (uint32_t r = 0; r < n; ++r) {
        EXPECT_EQ(q.blocks[r].low, p.blocks[r].low);
        EXPECT_EQ(q.blocks[r].high, p.blocks[r].high);
      }
    }
  }
}

TEST(Partition, TooFewBricksIsAClearError) {
  const BrickGrid grid(Dims{34, 34, 34}, 32);  // 33 cells per axis: 2x2x2 bricks
  EXPECT_NO_THROW(split_bricks(grid, 8));
  try {
    split_bricks(grid, 9);
    FAIL() << "9 ranks on 8 bricks";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("fewer than the 9 ranks"), std::string::npos) << e.what();
  }
}

// Brute force: walking backwards along the view direction from any point of a block never enters
// a block that the order puts later (that block would hide it, yet be composited behind it).
TEST(Partition, VisibilityOrderAgreesWithRaysAlongAnyDirection) {
  const BrickGrid grid(Dims{97, 81, 65}, 16);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Vec3> dirs = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}, {1, 1, 1}, {-1, 1, -1}, {0, 1, -1}};
  for (int i = 0; i < 12; ++i) dirs.push_back({u(rng), u(rng), u(rng)});
  for (uint32_t n : {2u, 3u, 5u, 7u, 8u}) {
    const Partition p = split_bricks(grid, n);
    for (const Vec3& d : dirs) {
      const std::vector<uint32_t> order = p.order(d);
      ASSERT_EQ(order.size(), n);
      std::vector<uint32_t> position(n);
      for (uint32_t k = 0; k < n; ++k) position[order[k]] = k;
      std::uniform_real_distribution<double> x(0, 96), y(0, 80), z(0, 64), step(0.5, 150);
      for (int s = 0; s < 3000; ++s) {
        const Vec3 q{x(rng), y(rng), z(rng)};
        uint32_t home = n;
        for (uint32_t r = 0; r < n; ++r)
          if (in_block(p, r, q)) home = r;
        ASSERT_LT(home, n);
        const Vec3 back = q - d * step(rng);
        for (uint32_t r = 0; r < n; ++r)
          if (in_block(p, r, back)) {
            EXPECT_LE(position[r], position[home]) << "n " << n << " block " << r << " vs " << home;
          }
      }
    }
  }
}

// Brute force: every voxel a block's cells read for central differences (the cells' corners and
// one voxel beyond, clamped to the volume) that the reader would fetch from another rank's brick
// (BrickGrid::brick_of, as CellShader does) lies in that brick's ghost part.
TEST(Partition, GhostPartsHoldEveryVoxelReadFromAnotherBrick) {
  const Dims dims{70, 49, 35};
  const BrickGrid grid(dims, 16);
  for (uint32_t n : {2u, 3u, 4u, 7u}) {
    const Partition p = split_bricks(grid, n);
    for (uint32_t r = 0; r < n; ++r) {
      const std::vector<GhostPart> parts = ghost_parts(grid, p.blocks[r]);
      const auto lo = p.cell_low(r), hi = p.cell_high(r);
      uint64_t needed = 0;
      for (int64_t z = int64_t(lo[2]) - 1; z <= int64_t(hi[2]) + 1; ++z)
        for (int64_t y = int64_t(lo[1]) - 1; y <= int64_t(hi[1]) + 1; ++y)
          for (int64_t x = int64_t(lo[0]) - 1; x <= int64_t(hi[0]) + 1; ++x) {
            const int64_t v[3] = {std::clamp<int64_t>(x, 0, dims[0] - 1), std::clamp<int64_t>(y, 0, dims[1] - 1),
                                  std::clamp<int64_t>(z, 0, dims[2] - 1)};
            const uint64_t b[3] = {grid.brick_of(0, v[0]), grid.brick_of(1, v[1]), grid.brick_of(2, v[2])};
            if (p.blocks[r].contains(b[0], b[1], b[2])) continue;
            ++needed;
            bool found = false;
            for (const GhostPart& g : parts)
              if (g.brick == grid.index(b[0], b[1], b[2]) && uint64_t(v[0]) - g.origin[0] < g.extent[0] &&
                  uint64_t(v[1]) - g.origin[1] < g.extent[1] && uint64_t(v[2]) - g.origin[2] < g.extent[2])
                found = true;
            ASSERT_TRUE(found) << "block " << r << " voxel " << v[0] << "," << v[1] << "," << v[2];
          }
      if (n > 1) {
        EXPECT_GT(needed, 0u);
      }
      // Parts are thin: at most two voxel planes deep across the face they sit on.
      for (const GhostPart& g : parts) EXPECT_LE(std::min({g.extent[0], g.extent[1], g.extent[2]}), 2u);
    }
  }
}

TEST(Partition, JsonIsCheckedAsTheFormatSays) {
  const BrickGrid grid(Dims{65, 65, 65}, 16);
  const nlohmann::json good = split_bricks(grid, 3).to_json();
  auto expect_error = [&](nlohmann::json j, const std::string& mention) {
    try {
      Partition::from_json(j, "P.json");
      ADD_FAILURE() << "accepted; expected an error mentioning " << mention;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(mention), std::string::npos) << e.what();
      EXPECT_EQ(std::string(e.what()).rfind("P.json: ", 0), 0u) << e.what();
    }
  };
  nlohmann::json j = good;
  j["format"] = "other";
  expect_error(j, "format");
  j = good;
  j["blocks"][1]["brick_low"] = good["blocks"][0]["brick_low"];
  j["blocks"][1]["brick_high"] = good["blocks"][0]["brick_high"];
  expect_error(j, "in two blocks");
  j = good;
  j["blocks"][2]["brick_high"][0] = j["blocks"][2]["brick_low"][0];
  expect_error(j, "non-empty box");
  j = good;
  j["ranks"] = 4;
  expect_error(j, "blocks");
  j = good;
  j["nodes"][0]["low"] = 0;
  expect_error(j, "nodes[0].low");
  j = good;
  j["volume"]["brick_edge"] = 12;
  expect_error(j, "brick_edge");
}

}  // namespace
}  // namespace matryoshka
