// Matryoshka layers: the paper's layer index and tie rule, each cell stored once, and a traversal
// that is front to back: no cell comes after a cell it can occlude.
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <set>
#include <thread>
#include <tuple>

#include "core/error.h"
#include "layers/matryoshka_layers.h"

namespace matryoshka {
namespace {

TEST(MatryoshkaLayers, LayerIndexAndTieRuleFollowThePaper) {
  const Dims cells{10, 8, 6};
  EXPECT_EQ(MatryoshkaLayers::layer_of({0, 4, 3}, cells), 0u);
  EXPECT_EQ(MatryoshkaLayers::layer_of({9, 4, 3}, cells), 0u);
  EXPECT_EQ(MatryoshkaLayers::layer_of({4, 4, 2}, cells), 2u);
  EXPECT_EQ(MatryoshkaLayers::layer_of({4, 3, 3}, cells), 2u);  // 6 - 1 - 3 = 2
  // Ties: X before Y before Z.
  EXPECT_EQ(MatryoshkaLayers::plane_of({1, 1, 1}, cells, 1), kPlaneXLow);
  EXPECT_EQ(MatryoshkaLayers::plane_of({8, 1, 4}, cells, 1), kPlaneXHigh);
  EXPECT_EQ(MatryoshkaLayers::plane_of({4, 1, 1}, cells, 1), kPlaneYLow);
  EXPECT_EQ(MatryoshkaLayers::plane_of({4, 6, 1}, cells, 1), kPlaneYHigh);
  EXPECT_EQ(MatryoshkaLayers::plane_of({4, 3, 1}, cells, 1), kPlaneZLow);
  EXPECT_EQ(MatryoshkaLayers::plane_of({4, 3, 4}, cells, 1), kPlaneZHigh);
  MatryoshkaLayers layers(cells);
  EXPECT_EQ(layers.layer_count(), 3u);  // ceil(6 / 2)
}

std::vector<CellVisit> order_of(const MatryoshkaLayers& layers, Vec3 d) {
  std::vector<CellVisit> out;
  layers.traverse(d, [&](std::span<const CellVisit> b) { out.insert(out.end(), b.begin(), b.end()); });
  return out;
}

// A can occlude B (for rays along d) only if B is on or beyond A along every axis; the independent
// check: no cell may come after a cell that lies beyond it on every axis (strictly on one).
void expect_front_to_back(const std::vector<CellVisit>& order, Vec3 d, const std::string& label) {
  for (size_t i = 0; i < order.size(); ++i)
    for (size_t j = i + 1; j < order.size(); ++j) {
      const CellVisit &a = order[i], &b = order[j];
      const int64_t ac[3] = {a.x, a.y, a.z}, bc[3] = {b.x, b.y, b.z};
      bool b_before_a = true, strict = false;
      for (int k = 0; k < 3; ++k) {
        const int64_t delta = (bc[k] - ac[k]) * (d[k] > 0 ? 1 : (d[k] < 0 ? -1 : 0));
        if (d[k] == 0) {
          if (bc[k] != ac[k]) b_before_a = false;  // different columns never occlude along this axis
          continue;
        }
        if (delta > 0) b_before_a = false;
        if (delta < 0) strict = true;
      }
      ASSERT_FALSE(b_before_a && strict) << label << ": (" << b.x << "," << b.y << "," << b.z << ") comes after ("
                                         << a.x << "," << a.y << "," << a.z << ") but lies in front of it";
    }
}

// Every direction-sign case: f(sx, sy, sz) for each of -1, 0, 1 per axis but (0, 0, 0).
template <typename F>
void for_each_direction_sign(F&& f) {
  for (int sx = -1; sx <= 1; ++sx)
    for (int sy = -1; sy <= 1; ++sy)
      for (int sz = -1; sz <= 1; ++sz)
        if (sx || sy || sz) f(sx, sy, sz);
}

TEST(MatryoshkaLayers, EveryCellOnceAndFrontToBackForAllDirections) {
  for (Dims cells : std::vector<Dims>{{5, 4, 3}, {6, 6, 6}, {7, 2, 5}, {1, 4, 4}, {3, 1, 3}, {2, 2, 2}, {1, 1, 1}, {9, 3, 1}}) {
    MatryoshkaLayers layers(cells);
    std::vector<ActiveCell> all;
    for (uint32_t z = 0; z < cells[2]; ++z)
      for (uint32_t y = 0; y < cells[1]; ++y)
        for (uint32_t x = 0; x < cells[0]; ++x) all.push_back({x, y, z});
    std::shuffle(all.begin(), all.end(), std::mt19937(7));
    layers.insert(all, 0);
    layers.finish();
    EXPECT_EQ(layers.entries(), all.size());
    for_each_direction_sign([&](int sx, int sy, int sz) {
      const Vec3 d{sx * 0.7, sy * 0.4, sz * 0.6};
      const auto order = order_of(layers, d);
      ASSERT_EQ(order.size(), all.size());
      std::set<std::tuple<uint32_t, uint32_t, uint32_t>> seen;
      for (const auto& v : order) seen.insert({v.x, v.y, v.z});
      EXPECT_EQ(seen.size(), all.size());
      expect_front_to_back(order, d, std::to_string(cells[0]) + "x" + std::to_string(cells[1]) + "x" +
                                         std::to_string(cells[2]));
    });
  }
}

// Planes several blocks wide (blocks are 8 x 8 cells), sparse, with several surfaces per cell:
// every (cell, surface) once, one visit per cell, front to back for every direction sign.
TEST(MatryoshkaLayers, BlockMajorOrderIsFrontToBackAcrossBlocks) {
  const Dims cells{27, 19, 22};
  MatryoshkaLayers layers(cells);
  std::mt19937 rng(11);
  std::map<std::tuple<uint32_t, uint32_t, uint32_t>, uint32_t> expected;
  for (uint32_t z = 0; z < cells[2]; ++z)
    for (uint32_t y = 0; y < cells[1]; ++y)
      for (uint32_t x = 0; x < cells[0]; ++x) {
        if (rng() % 7) continue;
        const uint32_t surfaces = 1 + rng() % 7;  // 1..3 of surfaces 0, 1, 2
        for (uint32_t s = 0; s < 3; ++s)
          if (surfaces >> s & 1) layers.insert(ActiveCell{x, y, z}, s);
        expected[{x, y, z}] = surfaces;
      }
  layers.finish();
  for_each_direction_sign([&](int sx, int sy, int sz) {
    const Vec3 d{sx * 0.3, sy * 0.8, sz * 0.5};
    const auto order = order_of(layers, d);
    ASSERT_EQ(order.size(), expected.size());
    std::map<std::tuple<uint32_t, uint32_t, uint32_t>, uint32_t> seen;
    for (const auto& v : order) seen[{v.x, v.y, v.z}] = v.surfaces;
    EXPECT_EQ(seen, expected);
    expect_front_to_back(order, d, "27x19x22 sparse, direction " + std::to_string(sx) + "," + std::to_string(sy) + "," + std::to_string(sz));
  });
}

// The block filter: a block is offered with a box holding all its cells, before any of them is
// delivered; a refused block's cells are left out and counted, the others come in the same order
// as without the filter; far blocks come only after every near-plane cell.
TEST(MatryoshkaLayers, RefusedBlocksLeaveOutExactlyTheirCells) {
  const Dims cells{30, 26, 21};
  MatryoshkaLayers layers(cells);
  std::mt19937 rng(5);
  std::vector<ActiveCell> all;
  for (uint32_t z = 0; z < cells[2]; ++z)
    for (uint32_t y = 0; y < cells[1]; ++y)
      for (uint32_t x = 0; x < cells[0]; ++x)
        if (rng() % 3 == 0) all.push_back({x, y, z});
  layers.insert(all, 0);
  layers.finish();
  auto inside = [](const CellBox& b, const CellVisit& v) {
    const uint32_t c[3] = {v.x, v.y, v.z};
    for (int a = 0; a < 3; ++a)
      if (c[a] < b.low[a] || c[a] > b.high[a]) return false;
    return true;
  };
  for (const Vec3 d : {Vec3{0.6, 0.5, 0.7}, Vec3{-0.6, 0.5, 0.7}, Vec3{0.2, -0.9, -0.3}, Vec3{-1, 0, 0}}) {
    const auto unfiltered = order_of(layers, d);
    // Near planes of a cell's layer: the ones the direction enters through.
    auto is_near = [&](const CellVisit& v) {
      const ActiveCell c{v.x, v.y, v.z};
      const int plane = MatryoshkaLayers::plane_of(c, cells, MatryoshkaLayers::layer_of(c, cells));
      const double component = d[plane / 2];
      return (plane % 2 == 0) == (component >= 0);
    };
    std::vector<CellVisit> delivered;
    size_t delivered_before_far = SIZE_MAX;
    std::vector<CellBox> refused;
    uint64_t calls = 0, refused_far = 0;
    bool far_started = false;
    const uint64_t skipped = layers.traverse(
        d, [&](std::span<const CellVisit> b) { delivered.insert(delivered.end(), b.begin(), b.end()); }, {},
        [&](const CellBox& box, bool far) {
          if (far && !far_started) {
            far_started = true;
            delivered_before_far = delivered.size();
          }
          EXPECT_EQ(far, far_started) << "near blocks after far ones";
          // Refuse every third block.
          if (++calls % 3) return true;
          refused.push_back(box);
          refused_far += far;
          return false;
        });
    size_t near_delivered = 0;
    for (const auto& v : delivered) near_delivered += is_near(v);
    EXPECT_EQ(delivered_before_far, near_delivered) << "the first far block came before every near cell was delivered";
    EXPECT_GT(refused.size(), 10u);
    EXPECT_GT(refused_far, 0u);
    EXPECT_EQ(skipped, unfiltered.size() - delivered.size());
    // The delivered cells are the unfiltered order with the refused ones taken out, in order.
    std::vector<CellVisit> expected;
    size_t k = 0;
    for (const auto& v : unfiltered) {
      if (k < delivered.size() && v.x == delivered[k].x && v.y == delivered[k].y && v.z == delivered[k].z) {
        expected.push_back(v);
        ++k;
        continue;
      }
      // Left out: it must lie in a refused box.
      bool covered = false;
      for (const CellBox& b : refused) covered = covered || inside(b, v);
      EXPECT_TRUE(covered) << "(" << v.x << "," << v.y << "," << v.z << ") left out but in no refused block";
    }
    EXPECT_EQ(k, delivered.size()) << "the delivered cells are not the unfiltered order minus some";
  }
}

TEST(MatryoshkaLayers, SeveralSurfacesShareOneVisitPerCell) {
  MatryoshkaLayers layers({4, 4, 4});
  const ActiveCell a{1, 2, 3}, b{0, 0, 0};
  layers.insert(a, 0);
  layers.insert(a, 3);
  layers.insert(b, 3);
  layers.insert(a, 3);  // a duplicate from an overlapping query collapses
  layers.finish();
  const auto order = order_of(layers, {1, 1, 1});
  ASSERT_EQ(order.size(), 2u);
  std::map<uint32_t, uint32_t> mask;
  for (const auto& v : order) mask[v.x] = v.surfaces;
  EXPECT_EQ(mask[1], (1u << 0) | (1u << 3));
  EXPECT_EQ(mask[0], 1u << 3);
}

// Cells inserted from two threads through slots (as a threaded query's per-thread sink does)
// give the same structure as one thread inserting them all: every plane's keys and the traversal.
TEST(MatryoshkaLayers, SlotInsertsFromSeveralThreadsEqualOneThread) {
  const Dims cells{23, 17, 12};
  std::mt19937 rng(9);
  std::vector<ActiveCell> all;
  for (int i = 0; i < 20000; ++i)
    all.push_back({uint32_t(rng() % cells[0]), uint32_t(rng() % cells[1]), uint32_t(rng() % cells[2])});
  MatryoshkaLayers one(cells), slotted(cells);
  one.insert(all, 0);
  one.insert(std::span<const ActiveCell>(all).first(5000), 3);
  one.finish();
  slotted.prepare_slots(3);
  std::thread a([&] { slotted.insert(std::span<const ActiveCell>(all).subspan(0, 7000), 0, 1); });
  std::thread b([&] { slotted.insert(std::span<const ActiveCell>(all).subspan(7000), 0, 2); });
  slotted.insert(std::span<const ActiveCell>(all).first(5000), 3, 0);
  a.join();
  b.join();
  EXPECT_THROW(slotted.insert(std::span<const ActiveCell>(all).first(1), 0, 3), Error);  // not prepared
  slotted.finish();
  EXPECT_EQ(slotted.entries(), one.entries());
  for (uint64_t l = 0; l < one.layer_count(); ++l)
    for (int p = 0; p < 6; ++p) ASSERT_EQ(slotted.plane_size(l, p), one.plane_size(l, p)) << l << " " << p;
  for (Vec3 d : {Vec3{1, 0.3, -0.2}, Vec3{-0.5, 1, 0.7}}) {
    const auto x = order_of(one, d), y = order_of(slotted, d);
    ASSERT_EQ(x.size(), y.size());
    for (size_t i = 0; i < x.size(); ++i)
      ASSERT_TRUE(x[i].x == y[i].x && x[i].y == y[i].y && x[i].z == y[i].z && x[i].surfaces == y[i].surfaces) << i;
  }
}

TEST(MatryoshkaLayers, CostAtMostSixteenBytesPerActiveCell) {
  const Dims cells{255, 255, 255};
  MatryoshkaLayers layers(cells);
  std::mt19937 rng(3);
  std::uniform_int_distribution<uint32_t> coordinate(0, 254);
  for (int i = 0; i < 200000; ++i) layers.insert({coordinate(rng), coordinate(rng), coordinate(rng)}, 0);
  layers.finish();
  EXPECT_LE(double(layers.bytes()) / double(layers.entries()), 16.0);
}

}  // namespace
}  // namespace matryoshka
