// Every tree variant returns exactly the brute-force set of active cells, each once, for every
// isovalue (integers, values between them, outside the range), on many volumes and types.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <random>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>

#include "core/error.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "generate/procedural.h"
#include "import/import.h"
#include "test_support.h"
#include "tree/brute_force.h"
#include "tree/interval_tree.h"
#include "tree/tree_build.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

std::vector<uint64_t> collect_tree(const IntervalTree& tree, const Volume& volume, double q, QueryStats* stats = nullptr,
                                   const QueryOptions& options = {}) {
  std::vector<uint64_t> out;
  const auto s = tree.query(volume, q, [&](std::span<const ActiveCell> cells) {
    for (const auto& c : cells) out.push_back((uint64_t(c.z) << 42) | (uint64_t(c.y) << 21) | c.x);
  }, options);
  if (stats) *stats = s;
  std::sort(out.begin(), out.end());
  return out;
}

// Independent answer: a direct loop over every cell's 8 corners through Volume::voxel.
std::vector<uint64_t> collect_direct(const Volume& volume, double q) {
  std::vector<uint64_t> out;
  const Dims c = volume.cell_dims();
  for (uint64_t z = 0; z < c[2]; ++z)
    for (uint64_t y = 0; y < c[1]; ++y)
      for (uint64_t x = 0; x < c[0]; ++x) {
        double mn = 1e300, mx = -1e300;
        for (int k = 0; k < 8; ++k) {
          const double v = volume.voxel(x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2));
          mn = std::min(mn, v);
          mx = std::max(mx, v);
        }
        if (mn <= q && q <= mx) out.push_back((z << 42) | (y << 21) | x);
      }
  return out;
}

template <typename T>
void write_random_volume(const std::string& path, Dims dims, VoxelType type, int levels, uint32_t seed, uint32_t brick = 8) {
  std::mt19937 rng(seed);
  std::vector<T> v(dims[0] * dims[1] * dims[2]);
  std::uniform_int_distribution<int> level(0, levels - 1);
  for (auto& x : v) {
    if constexpr (std::is_floating_point_v<T>) x = T(level(rng)) * T(0.37) - T(1.1);
    else if constexpr (std::is_signed_v<T>) x = T(level(rng) * 3 - 40);
    else x = T(level(rng));
  }
  VolumeDescription d;
  d.dims = dims;
  d.type = type;
  d.brick_edge = brick;
  write_volume(path, d, v.data());
}

std::vector<double> probe_values(const Volume& volume) {
  const double lo = volume.header().value_min, hi = volume.header().value_max;
  std::vector<double> qs = {lo - 1, lo, hi, hi + 0.5, (lo + hi) / 2, lo + 0.5, hi - 0.25};
  for (int i = 0; i <= 12; ++i) qs.push_back(lo + (hi - lo) * i / 12.0);
  if (!is_float_type(volume.type()))
    for (double v = lo; v <= hi; v += std::max(1.0, std::floor((hi - lo) / 40))) qs.push_back(v), qs.push_back(v + 0.5);
  return qs;
}

// The cells of a query whose sink is called concurrently (query_per_thread), with the slot
// contract checked: every slot below query_thread_slots, no two calls with one slot at once.
std::vector<uint64_t> collect_tree_per_thread(const IntervalTree& tree, const Volume& volume, double q,
                                              const QueryOptions& options) {
  const uint32_t slots = query_thread_slots(options);
  std::vector<std::vector<uint64_t>> parts(slots);
  std::vector<std::atomic<int>> inside(slots);
  std::atomic<bool> bad_slot{false}, overlap{false};
  tree.query_per_thread(volume, q, [&](std::span<const ActiveCell> cells, uint32_t slot) {
    if (slot >= slots) {
      bad_slot = true;
      return;
    }
    if (inside[slot].fetch_add(1) != 0) overlap = true;
    for (const auto& c : cells) parts[slot].push_back((uint64_t(c.z) << 42) | (uint64_t(c.y) << 21) | c.x);
    inside[slot].fetch_sub(1);
  }, options);
  EXPECT_FALSE(bad_slot);
  EXPECT_FALSE(overlap);
  std::vector<uint64_t> out;
  for (const auto& p : parts) out.insert(out.end(), p.begin(), p.end());
  std::sort(out.begin(), out.end());
  return out;
}

// Several threads with pieces of 3 records, so that even these small queries are shared out
// (split_records), and with the automatic split (small queries then run on the calling thread).
std::vector<QueryOptions> other_query_options() {
  QueryOptions two, all, walk, walk_two, two_auto;
  two.threads = 2;
  two.split_records = 3;
  all.threads = 0;
  all.split_records = 5;
  walk.walk_u8_orders = true;
  walk_two.walk_u8_orders = true;
  walk_two.threads = 2;
  walk_two.split_records = 3;
  two_auto.threads = 2;
  return {two, all, walk, walk_two, two_auto};
}

void expect_all_variants_match(const std::string& volume_path, const ScratchDirectory& dir, uint64_t memory = 0) {
  Volume volume(volume_path);
  const CellRangeTable table(volume);
  // The paper's three trees, and compact trees with the default metacells and with the smallest.
  const std::pair<TreeVariant, uint32_t> configurations[] = {{TreeVariant::normal, 0}, {TreeVariant::grouped, 0},
                                                             {TreeVariant::ordered, 0}, {TreeVariant::compact, 0},
                                                             {TreeVariant::compact, kMinMetacellEdge}};
  for (const auto& [variant, metacell] : configurations) {
    if (variant == TreeVariant::compact && volume.grid().edge < kMinMetacellEdge) continue;
    const std::string tree_path = dir.path(std::string("t_") + tree_variant_name(variant) + ".tree");
    TreeBuildOptions o;
    o.variant = variant;
    o.metacell_edge = metacell;
    o.memory_budget = memory;
    build_tree(volume, tree_path, o);
    IntervalTree tree(tree_path);
    for (double q : probe_values(volume)) {
      std::vector<uint64_t> expected;
      table.scan(q, [&](std::span<const ActiveCell> cells) {
        for (const auto& c : cells) expected.push_back((uint64_t(c.z) << 42) | (uint64_t(c.y) << 21) | c.x);
      });
      std::sort(expected.begin(), expected.end());
      const auto got = collect_tree(tree, volume, q);
      ASSERT_EQ(got, expected) << volume_path << " " << tree_variant_name(variant) << " metacell " << metacell << " q=" << q;
      // The other ways to run the same query: on two threads (pieces small enough to be shared
      // out even here), on all cores, walking u8 cell orders. Same set, each cell once.
      for (const QueryOptions& o : other_query_options()) {
        ASSERT_EQ(collect_tree(tree, volume, q, nullptr, o), expected)
            << volume_path << " " << tree_variant_name(variant) << " q=" << q << " threads " << o.threads << " walk "
            << o.walk_u8_orders << " split " << o.split_records;
        if (o.threads != 1) {
          ASSERT_EQ(collect_tree_per_thread(tree, volume, q, o), expected)
              << volume_path << " " << tree_variant_name(variant) << " q=" << q << " per-thread sink, split "
              << o.split_records;
        }
      }
    }
  }
}

TEST(IntervalTree, BruteForceTableAgreesWithDirectCornerLoop) {
  ScratchDirectory dir;
  write_random_volume<uint8_t>(dir.path("v.vol"), {9, 7, 6}, VoxelType::u8, 6, 3);
  Volume volume(dir.path("v.vol"));
  const CellRangeTable table(volume);
  for (double q : {-1.0, 0.0, 2.0, 2.5, 5.0, 6.0}) {
    std::vector<uint64_t> expected = collect_direct(volume, q), got;
    table.scan(q, [&](std::span<const ActiveCell> cells) {
      for (const auto& c : cells) got.push_back((uint64_t(c.z) << 42) | (uint64_t(c.y) << 21) | c.x);
    });
    std::sort(got.begin(), got.end());
    EXPECT_EQ(got, expected) << q;
    EXPECT_EQ(scan_volume_for_active_cells(volume, q, [](std::span<const ActiveCell>) {}), expected.size());
  }
}

TEST(IntervalTree, AllVariantsMatchBruteForceOnRandomU8) {
  ScratchDirectory dir;
  write_random_volume<uint8_t>(dir.path("v.vol"), {23, 17, 11}, VoxelType::u8, 40, 1);
  expect_all_variants_match(dir.path("v.vol"), dir);
}

TEST(IntervalTree, AllVariantsMatchBruteForceOnU16I16F32F64) {
  ScratchDirectory dir;
  write_random_volume<uint16_t>(dir.path("a.vol"), {13, 12, 9}, VoxelType::u16, 500, 2);
  expect_all_variants_match(dir.path("a.vol"), dir);
  write_random_volume<int16_t>(dir.path("b.vol"), {10, 15, 8}, VoxelType::i16, 300, 3);
  expect_all_variants_match(dir.path("b.vol"), dir);
  write_random_volume<float>(dir.path("c.vol"), {14, 9, 10}, VoxelType::f32, 1000, 4);
  expect_all_variants_match(dir.path("c.vol"), dir);
  write_random_volume<double>(dir.path("d.vol"), {8, 9, 10}, VoxelType::f64, 50, 5);
  expect_all_variants_match(dir.path("d.vol"), dir);
}

TEST(IntervalTree, ContinuousFloatFieldsMatchBruteForce) {
  ScratchDirectory dir;
  for (Field f : {Field::noise, Field::marschner_lobb}) {
    GenerateOptions g;
    g.field = f;
    g.dims = {21, 19, 17};
    g.type = VoxelType::f32;
    g.brick_edge = 8;
    generate_volume(dir.path("f.vol"), g);
    expect_all_variants_match(dir.path("f.vol"), dir);
  }
}

TEST(IntervalTree, OddAndThinShapes) {
  ScratchDirectory dir;
  for (Dims dims : std::vector<Dims>{{2, 2, 2}, {2, 9, 7}, {13, 2, 5}, {7, 11, 2}, {3, 3, 3}, {1, 5, 5}, {31, 5, 3}, {6, 66, 3}}) {
    write_random_volume<uint8_t>(dir.path("v.vol"), dims, VoxelType::u8, 5, uint32_t(dims[0] * 100 + dims[1]), 4);
    expect_all_variants_match(dir.path("v.vol"), dir);
  }
}

TEST(IntervalTree, ConstantVolume) {
  ScratchDirectory dir;
  std::vector<uint8_t> v(10 * 9 * 8, 42);
  VolumeDescription d;
  d.dims = {10, 9, 8};
  write_volume(dir.path("c.vol"), d, v.data());
  expect_all_variants_match(dir.path("c.vol"), dir);
  Volume volume(dir.path("c.vol"));
  build_tree(volume, dir.path("o.tree"), TreeBuildOptions{});
  IntervalTree tree(dir.path("o.tree"));
  EXPECT_EQ(collect_tree(tree, volume, 42).size(), 9u * 8u * 7u);
  EXPECT_TRUE(collect_tree(tree, volume, 41.9).empty());
}

TEST(IntervalTree, ProceduralU8Volumes) {
  ScratchDirectory dir;
  for (Field f : {Field::sphere, Field::torus, Field::noise}) {
    GenerateOptions g;
    g.field = f;
    g.dims = {37, 29, 33};
    g.brick_edge = 16;
    generate_volume(dir.path("p.vol"), g);
    expect_all_variants_match(dir.path("p.vol"), dir);
  }
}

TEST(IntervalTree, OutOfCoreBuildIsByteIdenticalToInMemory) {
  ScratchDirectory dir;
  for (TreeVariant variant : {TreeVariant::normal, TreeVariant::ordered, TreeVariant::compact}) {
    // Compact trees have few records: a larger volume and the smallest metacells give them many windows.
    const bool compact = variant == TreeVariant::compact;
    GenerateOptions g;
    g.field = Field::noise;
    g.dims = compact ? Dims{140, 128, 120} : Dims{70, 64, 60};
    generate_volume(dir.path("n.vol"), g);
    Volume volume(dir.path("n.vol"));
    TreeBuildOptions big, small;
    big.variant = small.variant = variant;
    big.metacell_edge = small.metacell_edge = compact ? kMinMetacellEdge : 0;
    big.memory_budget = 8ull << 30;
    small.memory_budget = 1;  // forces the smallest window: many scatter passes
    const auto a = build_tree(volume, dir.path("a.tree"), big);
    const auto b = build_tree(volume, dir.path("b.tree"), small);
    EXPECT_EQ(a.scatter_passes, 1u);
    EXPECT_GT(b.scatter_passes, 2u);
    std::ifstream fa(dir.path("a.tree"), std::ios::binary), fb(dir.path("b.tree"), std::ios::binary);
    const std::string sa((std::istreambuf_iterator<char>(fa)), {}), sb((std::istreambuf_iterator<char>(fb)), {});
    EXPECT_EQ(sa.size(), sb.size());
    EXPECT_TRUE(sa == sb) << tree_variant_name(variant);
    // And with one thread.
    TreeBuildOptions one = big;
    one.threads = 1;
    build_tree(volume, dir.path("c.tree"), one);
    std::ifstream fc(dir.path("c.tree"), std::ios::binary);
    const std::string sc((std::istreambuf_iterator<char>(fc)), {});
    EXPECT_TRUE(sa == sc);
  }
}

// A build stopped from its progress callback while it writes (the viewer's shutdown during a
// background build) rethrows that very exception, leaves no file, and frees the batches of
// records in flight (the sanitizer stage's leak check holds it to that: TBB drops a cancelled
// pipeline's batches without destroying them, which leaked 18 MB per stop at 256³).
TEST(IntervalTree, ABuildStoppedWhileWritingRethrowsAndLeavesNothing) {
  struct Stop {
    uint64_t done;
  };
  ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = Dims{70, 64, 60};
  generate_volume(dir.path("n.vol"), g);
  Volume volume(dir.path("n.vol"));
  for (uint64_t stop_at : {uint64_t(1), uint64_t(40)}) {
    TreeBuildOptions o;
    o.variant = TreeVariant::normal;
    o.memory_budget = 1;  // records streamed (not kept), many scatter passes
    o.threads = 2;
    o.show_progress = false;
    bool stopped = false;
    try {
      // The meter reports at most every 100 ms (and its last report, from its destructor, cannot
      // throw), so a build faster than that was never stopped at 40: the test failed when its
      // suite ran in one warm process. Waiting past the throttle at each report below stop_at
      // makes the next advance report, so the stop comes at the first report from stop_at on.
      Progress::ObserverScope scope([&](const std::string& label, uint64_t done, uint64_t) {
        if (label != "preprocess: writing") return;
        if (done >= stop_at) throw Stop{done};
        std::this_thread::sleep_for(std::chrono::milliseconds(105));
      });
      build_tree(volume, dir.path("t.tree"), o);
    } catch (const Stop& s) {
      stopped = s.done >= stop_at;
    }
    EXPECT_TRUE(stopped) << "stop at " << stop_at;
    std::vector<std::string> names;
    for (const auto& e : std::filesystem::directory_iterator(dir.root())) names.push_back(e.path().filename().string());
    EXPECT_EQ(names, std::vector<std::string>{"n.vol"});
  }
  // And the next build, unstopped, writes the tree.
  TreeBuildOptions o;
  o.memory_budget = 1;
  o.show_progress = false;
  EXPECT_GT(build_tree(volume, dir.path("t.tree"), o).records, 0u);
}

// Trees written before the writer guaranteed brick-major, Morton-within-brick entry order
// (fixtures written by that builder, raster order within bricks) open and answer exactly as the
// brute-force scan and as trees built now, in every query mode.
TEST(IntervalTree, TreesWrittenBeforeTheEntryOrderGuaranteeAnswerTheSame) {
  const std::string data = MATRYOSHKA_TEST_DATA;
  const Volume volume(data + "/old-order.vol");
  const CellRangeTable table(volume);
  ScratchDirectory dir;
  for (TreeVariant variant : {TreeVariant::normal, TreeVariant::grouped, TreeVariant::ordered}) {
    const std::string name = tree_variant_name(variant);
    const std::string old_path = data + "/old-order." + name + ".tree", new_path = dir.path(name + ".tree");
    const IntervalTree old_tree(old_path);
    TreeBuildOptions o;
    o.variant = variant;
    o.show_progress = false;
    build_tree(volume, new_path, o);
    const IntervalTree new_tree(new_path);
    // Same shape, other order: the fixture really holds the earlier entry order.
    EXPECT_EQ(old_tree.file_size(), new_tree.file_size()) << name;
    std::ifstream a(old_path, std::ios::binary), b(new_path, std::ios::binary);
    const std::string old_bytes((std::istreambuf_iterator<char>(a)), {}), new_bytes((std::istreambuf_iterator<char>(b)), {});
    EXPECT_NE(old_bytes, new_bytes) << name;
    old_tree.verify_all();
    for (double q : probe_values(volume)) {
      std::vector<uint64_t> expected;
      table.scan(q, [&](std::span<const ActiveCell> cells) {
        for (const auto& c : cells) expected.push_back((uint64_t(c.z) << 42) | (uint64_t(c.y) << 21) | c.x);
      });
      std::sort(expected.begin(), expected.end());
      QueryStats old_stats, new_stats;
      ASSERT_EQ(collect_tree(old_tree, volume, q, &old_stats), expected) << name << " q=" << q;
      ASSERT_EQ(collect_tree(new_tree, volume, q, &new_stats), expected) << name << " q=" << q;
      EXPECT_EQ(old_stats.cells_tested, new_stats.cells_tested) << name << " q=" << q;
      for (const QueryOptions& options : other_query_options())
        ASSERT_EQ(collect_tree(old_tree, volume, q, nullptr, options), expected) << name << " q=" << q;
    }
  }
}

TEST(IntervalTree, RangeLimitedTreeKeepsOnlyCellsThatCanBeActive) {
  ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {40, 40, 40};
  generate_volume(dir.path("n.vol"), g);
  Volume volume(dir.path("n.vol"));
  const CellRangeTable table(volume);
  TreeBuildOptions o;
  o.range_low = 100;
  o.range_high = 140;
  const auto report = build_tree(volume, dir.path("r.tree"), o);
  const auto full = build_tree(volume, dir.path("f.tree"), TreeBuildOptions{});
  EXPECT_LT(report.tree_bytes, full.tree_bytes);
  IntervalTree tree(dir.path("r.tree"));
  for (double q : {100.0, 117.5, 140.0}) EXPECT_EQ(collect_tree(tree, volume, q).size(), table.count(q)) << q;
}

TEST(IntervalTree, PaperCountsOnAneurism) {
  MATRYOSHKA_REQUIRE_SHARED(nhdr, "aneurism/aneurism.nhdr");
  ScratchDirectory dir;
  import_volume(nhdr, dir.path("a.vol"), ImportOptions{});
  Volume volume(dir.path("a.vol"));
  for (TreeVariant variant : {TreeVariant::normal, TreeVariant::grouped, TreeVariant::ordered, TreeVariant::compact}) {
    TreeBuildOptions o;
    o.variant = variant;
    build_tree(volume, dir.path("a.tree"), o);
    IntervalTree tree(dir.path("a.tree"));
    EXPECT_EQ(collect_tree(tree, volume, 56).size(), 119698u) << tree_variant_name(variant);
    EXPECT_EQ(collect_tree(tree, volume, 120).size(), 79282u) << tree_variant_name(variant);
  }
}

// Every integer isovalue against the independently computed counts in active_cells.json.
TEST(IntervalTree, SharedDataCountsForEveryIsovalue) {
  struct Case {
    const char* header;
    const char* counts;
  };
  const Case cases[] = {{"bucky/Bucky_32x32x32_uint8.nhdr", "bucky/active_cells.json"},
                        {"neghip/vtk_neghip_66x66x66_uint8.nhdr", "neghip/active_cells.json"},
                        {"nucleon/nucleon.dat", "nucleon/active_cells.json"},
                        {"headsq/vtk_headsq_64x64x93_int16.nhdr", "headsq/active_cells.json"},
                        {"lobster_small/lobster_120x120x34_uint8.nhdr", "lobster_small/active_cells.json"}};
  int ran = 0;
  for (const Case& c : cases) {
    const std::string header = testing::shared_data_file(c.header), counts = testing::shared_data_file(c.counts);
    if (header.empty() || counts.empty()) continue;
    ++ran;
    ScratchDirectory dir;
    import_volume(header, dir.path("v.vol"), ImportOptions{});
    Volume volume(dir.path("v.vol"));
    std::ifstream in(counts);
    const auto json = nlohmann::json::parse(in);
    for (TreeVariant variant : {TreeVariant::normal, TreeVariant::ordered, TreeVariant::compact}) {
      TreeBuildOptions o;
      o.variant = variant;
      build_tree(volume, dir.path("v.tree"), o);
      IntervalTree tree(dir.path("v.tree"));
      int checked = 0;
      for (const auto& [key, value] : json["active_cells"].items()) {
        const double q = std::stod(key);
        uint64_t n = 0;
        tree.query(volume, q, [&](std::span<const ActiveCell> cells) { n += cells.size(); });
        ASSERT_EQ(n, value.get<uint64_t>()) << c.header << " " << tree_variant_name(variant) << " q=" << q;
        if (++checked > 400 && variant != TreeVariant::ordered) break;
      }
    }
  }
  if (ran == 0) GTEST_SKIP() << "shared data absent";
}

// The compact tree's point: far below a byte per cell, and metacells that never straddle bricks.
TEST(IntervalTree, CompactTreeIsFarBelowAByteAPerCellAndRespectsBricks) {
  ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {130, 129, 67};
  g.brick_edge = 32;
  generate_volume(dir.path("n.vol"), g);
  Volume volume(dir.path("n.vol"));
  TreeBuildOptions o;
  o.variant = TreeVariant::compact;
  const auto r8 = build_tree(volume, dir.path("c8.tree"), o);
  EXPECT_EQ(r8.metacell_edge, 8u);
  EXPECT_EQ(r8.records, 17u * 16 * 9);  // ceil(129/8) x ceil(128/8) x ceil(66/8)
  EXPECT_LT(double(r8.tree_bytes) / double(r8.cells), 0.1);
  o.metacell_edge = 64;  // larger than the bricks: clamped to them
  const auto r32 = build_tree(volume, dir.path("c32.tree"), o);
  EXPECT_EQ(r32.metacell_edge, 32u);
  IntervalTree tree(dir.path("c32.tree"));
  EXPECT_EQ(tree.header().metacell_edge, 32u);
  const CellRangeTable table(volume);
  for (double q : {40.0, 127.5, 200.0}) EXPECT_EQ(collect_tree(tree, volume, q).size(), table.count(q)) << q;
  o.metacell_edge = 6;
  EXPECT_THROW(build_tree(volume, dir.path("bad.tree"), o), Error);
  EXPECT_FALSE(std::filesystem::exists(dir.path("bad.tree")));
}

// Several threads: a ThreadLimit bounds the threads that deliver, a query too small to share
// runs on the calling thread alone, stats count every cell once, and an error in a sink or in
// the tree reaches the caller from whichever thread met it.
TEST(IntervalTree, ThreadedQueriesHonourLimitsAndErrors) {
  ScratchDirectory dir;
  write_random_volume<uint8_t>(dir.path("v.vol"), {40, 36, 33}, VoxelType::u8, 30, 7);
  Volume volume(dir.path("v.vol"));
  for (TreeVariant variant : {TreeVariant::normal, TreeVariant::ordered}) {
    TreeBuildOptions b;
    b.variant = variant;
    build_tree(volume, dir.path("t.tree"), b);
    IntervalTree tree(dir.path("t.tree"));
    const double q = 15;
    QueryStats one;
    const auto expected = collect_tree(tree, volume, q, &one);
    ASSERT_GT(expected.size(), 1000u);
    // The threads that called the sink. query()'s one sink: never two calls at once, and a
    // costly one (`ns_per_cell` of busy work a cell) only on this thread; query_per_thread's from
    // each thread that read the tree.
    auto threads_used = [&](const QueryOptions& o, QueryStats* stats, bool per_thread = false, int ns_per_cell = 0) {
      std::mutex m;
      std::set<std::thread::id> ids;
      std::atomic<int> inside{0};
      std::atomic<bool> overlap{false};
      QueryStats s;
      if (per_thread) {
        s = tree.query_per_thread(volume, q, [&](std::span<const ActiveCell>, uint32_t) {
          std::lock_guard<std::mutex> hold(m);
          ids.insert(std::this_thread::get_id());
        }, o);
      } else {
        s = tree.query(volume, q, [&](std::span<const ActiveCell> cells) {
          if (inside.fetch_add(1) != 0) overlap = true;
          {
            std::lock_guard<std::mutex> hold(m);
            ids.insert(std::this_thread::get_id());
          }
          const auto until = std::chrono::steady_clock::now() + std::chrono::nanoseconds(ns_per_cell * cells.size());
          while (std::chrono::steady_clock::now() < until) {
          }
          inside.fetch_sub(1);
        }, o);
      }
      EXPECT_FALSE(overlap);
      if (stats) *stats = s;
      return ids;
    };
    QueryOptions split;
    split.threads = 0;
    split.split_records = 2;
    {
      ThreadLimit limit(1);
      EXPECT_EQ(query_thread_slots(split), 1u);
      const auto ids = threads_used(split, nullptr);
      EXPECT_EQ(ids, std::set<std::thread::id>{std::this_thread::get_id()});
    }
    {
      ThreadLimit limit(2);
      EXPECT_LE(query_thread_slots(split), 2u);
      QueryStats s;
      EXPECT_LE(threads_used(split, &s, true).size(), 2u);
      EXPECT_EQ(s.active_cells, one.active_cells);
      EXPECT_LE(threads_used(split, &s).size(), 2u);
      EXPECT_EQ(s.active_cells, one.active_cells);
      EXPECT_EQ(threads_used(split, &s, false, 50), std::set<std::thread::id>{std::this_thread::get_id()});
      EXPECT_EQ(s.active_cells, one.active_cells);
      EXPECT_EQ(s.cells_tested, one.cells_tested);
      EXPECT_EQ(s.entries, one.entries);
      // A query of 10^3 cells is far below the work a second thread pays for: the calling
      // thread alone.
      write_random_volume<uint8_t>(dir.path("small.vol"), {11, 11, 11}, VoxelType::u8, 30, 8);
      Volume small_volume(dir.path("small.vol"));
      build_tree(small_volume, dir.path("small.tree"), b);
      IntervalTree small_tree(dir.path("small.tree"));
      QueryOptions automatic;
      automatic.threads = 2;
      std::set<std::thread::id> ids;
      std::mutex m;
      uint64_t cells = 0;
      small_tree.query(small_volume, q, [&](std::span<const ActiveCell> c) {
        std::lock_guard<std::mutex> hold(m);
        ids.insert(std::this_thread::get_id());
        cells += c.size();
      }, automatic);
      EXPECT_GT(cells, 100u);
      EXPECT_EQ(ids, std::set<std::thread::id>{std::this_thread::get_id()});
    }
    QueryOptions one_thread;
    EXPECT_EQ(query_thread_slots(one_thread), 1u);
    // A sink that throws: the caller gets its exception, whichever thread called it.
    std::atomic<int> calls{0};
    EXPECT_THROW(tree.query(volume, q, [&](std::span<const ActiveCell>) {
      if (calls.fetch_add(1) == 2) throw std::runtime_error("sink failed");
    }, split), std::runtime_error);
    EXPECT_THROW(tree.query_per_thread(volume, q, [&](std::span<const ActiveCell>, uint32_t) {
      throw std::runtime_error("sink failed");
    }, split), std::runtime_error);
  }
}

TEST(IntervalTree, RefusesAMismatchedVolume) {
  ScratchDirectory dir;
  write_random_volume<uint8_t>(dir.path("a.vol"), {9, 9, 9}, VoxelType::u8, 9, 1);
  write_random_volume<uint8_t>(dir.path("b.vol"), {9, 9, 9}, VoxelType::u8, 9, 2);
  Volume a(dir.path("a.vol")), b(dir.path("b.vol"));
  build_tree(a, dir.path("a.tree"), TreeBuildOptions{});
  IntervalTree tree(dir.path("a.tree"));
  EXPECT_NO_THROW(tree.check_volume(a));
  EXPECT_THROW(tree.check_volume(b), Error);
  EXPECT_THROW(tree.query(b, 3, [](std::span<const ActiveCell>) {}), Error);
}

TEST(IntervalTree, CorruptedAndTruncatedTreesGiveClearErrors) {
  ScratchDirectory dir;
  write_random_volume<uint8_t>(dir.path("a.vol"), {12, 11, 10}, VoxelType::u8, 20, 1);
  Volume volume(dir.path("a.vol"));
  build_tree(volume, dir.path("a.tree"), TreeBuildOptions{});
  std::ifstream in(dir.path("a.tree"), std::ios::binary);
  const std::string good((std::istreambuf_iterator<char>(in)), {});
  auto write = [&](const std::string& bytes) {
    std::ofstream out(dir.path("bad.tree"), std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), std::streamsize(bytes.size()));
  };
  // Every byte of the header, flipped: the open must throw (the header CRC or a field check).
  for (size_t i = 0; i < kTreeHeaderSize; ++i) {
    std::string bad = good;
    bad[i] = char(bad[i] ^ 0x5a);
    write(bad);
    EXPECT_THROW(IntervalTree tree(dir.path("bad.tree")), Error) << "header byte " << i;
  }
  // Truncations.
  for (size_t n : {size_t(0), size_t(7), size_t(100), size_t(511), size_t(512), good.size() / 2, good.size() - 1}) {
    write(good.substr(0, n));
    try {
      IntervalTree tree(dir.path("bad.tree"));
      ADD_FAILURE() << "truncated at " << n << " opened";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("bad.tree"), std::string::npos);
    }
  }
  // Any corrupted byte past the header is caught, at open (small sections) or by the query (chunks).
  for (size_t i = kTreeHeaderSize; i < good.size(); i += std::max<size_t>(1, good.size() / 300)) {
    std::string bad = good;
    bad[i] = char(bad[i] ^ 0x21);
    write(bad);
    bool caught = false;
    try {
      IntervalTree tree(dir.path("bad.tree"));
      tree.verify_all();
    } catch (const Error&) {
      caught = true;
    }
    // Padding bytes between sections are not covered; everything else is.
    if (!caught) {
      IntervalTree tree(dir.path("bad.tree"));
      bool inside = false;
      for (int s = 0; s < kSectionCount; ++s) {
        const auto& e = tree.header().sections[s];
        if (i >= e.offset && i < e.offset + e.bytes - (s >= kFirstChunkedSection ? kSectionPadding : 0)) inside = true;
      }
      EXPECT_FALSE(inside) << "corruption at byte " << i << " inside a section went unnoticed";
    }
  }
  // A wrong major version.
  std::string bad = good;
  bad[8] = 2;
  write(bad);
  try {
    IntervalTree tree(dir.path("bad.tree"));
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("version"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace matryoshka
