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
    for (int sx = -1; sx <= 1; ++sx)
      for (int sy = -1; sy <= 1; ++sy)
        for (int sz = -1; sz <= 1; ++sz) {
          if (!sx && !sy && !sz) continue;
          const Vec3 d{sx * 0.7, sy * 0.4, sz * 0.6};
          const auto order = order_of(layers, d);
          ASSERT_EQ(order.size(), all.size());
          std::set<std::tuple<uint32_t, uint32_t, uint32_t>> seen;
          for (const auto& v : order) seen.insert({v.x, v.y, v.z});
          EXPECT_EQ(seen.size(), all.size());
          expect_front_to_back(order, d, std::to_string(cells[0]) + "x" + std::to_string(cells[1]) + "x" +
                                             std::to_string(cells[2]));
        }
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
