// Levels of detail (src/lod/): level voxels against a plain downsampling loop, streaming builds
// against a level assembled in memory, level 0 unchanged, the automatic level at several zooms,
// and missing / stale / corrupt level files falling back to level 0 with a warning.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "core/memory_cap.h"
#include "generate/procedural.h"
#include "lod/level_files.h"
#include "lod/level_select.h"
#include "lod/pyramid_build.h"
#include "render/render_session.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

std::string bytes_of(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

std::string make_volume(const ScratchDirectory& dir, const std::string& name, Field field, Dims dims,
                        VoxelType type = VoxelType::u8, uint32_t brick_edge = 8, uint64_t seed = 1) {
  GenerateOptions g;
  g.field = field;
  g.dims = dims;
  g.type = type;
  g.brick_edge = brick_edge;
  g.seed = seed;
  const std::string path = dir.path(name + ".vol");
  generate_volume(path, g);
  return path;
}

// The test's own downsampling: every coarse voxel from the finer voxels at clamp(2g + d).
std::vector<double> expected_level(const Volume& fine, DownsampleRule rule, Dims& out_dims) {
  const Dims f = fine.dims();
  for (int a = 0; a < 3; ++a) out_dims[a] = f[a] == 1 ? 1 : (f[a] - 1 + 1) / 2 + 1;
  std::vector<double> values(fine.voxel_count());
  for (uint64_t z = 0; z < f[2]; ++z)
    for (uint64_t y = 0; y < f[1]; ++y)
      for (uint64_t x = 0; x < f[0]; ++x) values[(z * f[1] + y) * f[0] + x] = fine.voxel(x, y, z);
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    auto c = [](int64_t v, uint64_t n) { return uint64_t(std::clamp<int64_t>(v, 0, int64_t(n) - 1)); };
    return values[(c(z, f[2]) * f[1] + c(y, f[1])) * f[0] + c(x, f[0])];
  };
  std::vector<double> out(out_dims[0] * out_dims[1] * out_dims[2]);
  const bool integer = fine.type() != VoxelType::f32 && fine.type() != VoxelType::f64;
  for (uint64_t z = 0; z < out_dims[2]; ++z)
    for (uint64_t y = 0; y < out_dims[1]; ++y)
      for (uint64_t x = 0; x < out_dims[0]; ++x) {
        const int64_t X = 2 * x, Y = 2 * y, Z = 2 * z;
        double v = 0;
        if (rule == DownsampleRule::subsample) {
          v = at(X, Y, Z);
        } else if (rule == DownsampleRule::max) {
          v = -1e300;
          for (int dz = -1; dz <= 1; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) v = std::max(v, at(X + dx, Y + dy, Z + dz));
        } else {
          double sum = 0;
          for (int dz = -1; dz <= 1; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) sum += (2 - std::abs(dx)) * (2 - std::abs(dy)) * (2 - std::abs(dz)) * at(X + dx, Y + dy, Z + dz);
          v = integer ? std::floor((sum + 32) / 64) : sum / 64;
        }
        out[(z * out_dims[1] + y) * out_dims[0] + x] = v;
      }
  return out;
}

void expect_level_matches_loop(const std::string& fine_path, DownsampleRule rule, const std::string& out_path) {
  Volume fine(fine_path);
  downsample_volume(fine, out_path, rule, 0);
  Volume level(out_path);
  Dims dims;
  const std::vector<double> expected = expected_level(fine, rule, dims);
  ASSERT_EQ(level.dims(), dims);
  EXPECT_EQ(level.type(), fine.type());
  for (int a = 0; a < 3; ++a) EXPECT_EQ(level.header().spacing[a], 2 * fine.header().spacing[a]);
  uint64_t wrong = 0;
  for (uint64_t z = 0; z < dims[2]; ++z)
    for (uint64_t y = 0; y < dims[1]; ++y)
      for (uint64_t x = 0; x < dims[0]; ++x) {
        const double e = expected[(z * dims[1] + y) * dims[0] + x], v = level.voxel(x, y, z);
        if (std::fabs(e - v) > 1e-6 * std::max(1.0, std::fabs(e))) ++wrong;
      }
  EXPECT_EQ(wrong, 0u) << downsample_rule_name(rule) << " " << fine_path;
  level.verify_all();
}

TEST(Lod, LevelVoxelsMatchAPlainDownsamplingLoop) {
  ScratchDirectory dir;
  // Odd and even cell counts, an axis of one voxel, several bricks per axis, three voxel types.
  const std::string u8 = make_volume(dir, "u8", Field::noise, {37, 30, 21});
  const std::string f32 = make_volume(dir, "f32", Field::torus, {26, 19, 33}, VoxelType::f32);
  const std::string i16 = make_volume(dir, "i16", Field::marschner_lobb, {18, 1, 25}, VoxelType::i16, 4);
  for (DownsampleRule rule : {DownsampleRule::subsample, DownsampleRule::average, DownsampleRule::max}) {
    const std::string name = downsample_rule_name(rule);
    expect_level_matches_loop(u8, rule, dir.path(name + "_u8_L1.vol"));
    expect_level_matches_loop(dir.path(name + "_u8_L1.vol"), rule, dir.path(name + "_u8_L2.vol"));  // a cascade
    expect_level_matches_loop(f32, rule, dir.path(name + "_f32_L1.vol"));
    expect_level_matches_loop(i16, rule, dir.path(name + "_i16_L1.vol"));
  }
}

TEST(Lod, StreamedLevelIsByteIdenticalToOneAssembledInMemory) {
  ScratchDirectory dir;
  const std::string path = make_volume(dir, "n", Field::noise, {45, 38, 29});
  Volume fine(path);
  // Out of core: a budget of one output brick at a time; and a budget that holds the whole level.
  downsample_volume(fine, dir.path("small.vol"), DownsampleRule::average, 1);
  downsample_volume(fine, dir.path("large.vol"), DownsampleRule::average, uint64_t(1) << 30);
  // In memory: the whole level from the test's loop, cut into bricks and written in index order.
  Dims dims;
  const std::vector<double> level = expected_level(fine, DownsampleRule::average, dims);
  VolumeDescription d;
  d.dims = dims;
  d.spacing = {2, 2, 2};
  d.brick_edge = fine.header().brick_edge;
  {
    VolumeWriter w(dir.path("memory.vol"), d);
    const BrickGrid& g = w.grid();
    std::vector<uint8_t> brick;
    for (uint64_t i = 0; i < g.brick_count(); ++i) {
      const auto c = g.coords(i);
      const auto o = g.origin(c[0], c[1], c[2]);
      const auto e = g.extent(c[0], c[1], c[2]);
      brick.clear();
      for (uint64_t z = 0; z < e[2]; ++z)
        for (uint64_t y = 0; y < e[1]; ++y)
          for (uint64_t x = 0; x < e[0]; ++x)
            brick.push_back(uint8_t(level[((o[2] + z) * dims[1] + o[1] + y) * dims[0] + o[0] + x]));
      w.write_brick(c[0], c[1], c[2], brick.data());
    }
    w.finish();
  }
  const std::string memory = bytes_of(dir.path("memory.vol"));
  EXPECT_FALSE(memory.empty());
  EXPECT_TRUE(bytes_of(dir.path("small.vol")) == memory);
  EXPECT_TRUE(bytes_of(dir.path("large.vol")) == memory);
}

// A sphere volume with its ordered tree and `levels` levels.
std::string sphere_with_levels(const ScratchDirectory& dir, const std::string& name, uint32_t levels, Dims dims = {97, 97, 97}) {
  const std::string path = make_volume(dir, name, Field::sphere, dims, VoxelType::u8, 16);
  Volume v(path);
  TreeBuildOptions t;
  t.show_progress = false;
  build_tree(v, default_tree_for_volume(path), t);
  if (levels) {
    PyramidOptions p;
    p.levels = levels;
    p.tree = t;
    p.show_progress = false;
    build_pyramid(v, p);
  }
  return path;
}

Scene sphere_scene(const std::string& path) {
  Scene s;
  s.volume_path = path;
  s.surfaces = {Surface{128}};
  s.camera.width = s.camera.height = 96;
  return s;
}

bool same_image(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height && a.rgba == b.rgba &&
         std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(double)) == 0;
}

TEST(Lod, LevelZeroIsTodaysImageByteForByte) {
  ScratchDirectory dir;
  const std::string with = sphere_with_levels(dir, "with", 2);
  const std::string without = sphere_with_levels(dir, "without", 0);
  for (double zoom : {0.5, 1.0, 3.0}) {
    Scene plain = sphere_scene(without);
    plain.camera.zoom = zoom;
    RenderSession today(plain);
    const FrameResult expected = today.render(plain.camera);
    EXPECT_EQ(expected.level, 0u);
    for (LodMode mode : {LodMode::fixed, LodMode::off}) {
      Scene s = sphere_scene(with);
      s.camera.zoom = zoom;
      s.lod.mode = mode;
      s.lod.level = 0;
      RenderSession session(s);
      EXPECT_EQ(session.level_count(), mode == LodMode::off ? 1u : 3u);
      const FrameResult f = session.render(s.camera);
      EXPECT_EQ(f.level, 0u);
      EXPECT_TRUE(same_image(f.image, expected.image)) << "zoom " << zoom;
      EXPECT_TRUE(session.warnings().empty());
    }
  }
}

TEST(Lod, AutomaticLevelFollowsTheProjectedCellSize) {
  ScratchDirectory dir;
  const std::string path = sphere_with_levels(dir, "s", 3, {129, 129, 129});
  uint32_t previous = 99;
  // Zooming in makes cells larger on screen: the level must never get coarser.
  for (double zoom : {0.1, 0.25, 0.5, 1.0, 2.0, 4.0}) {
    Scene s = sphere_scene(path);
    s.camera.zoom = zoom;
    RenderSession session(s);
    ASSERT_EQ(session.level_count(), 4u);
    // Independent answer: a level-0 cell spans 1/|du| pixels (spacing 1); the level is the smallest
    // k <= 3 with 2^k / |du| >= 1, or 3 when none is.
    const Camera c = make_camera(s.camera, session.volume().dims(), session.volume().header().spacing);
    const double cell_pixels = 1 / length(c.du);
    uint32_t expected = 3;
    for (uint32_t k = 3; k-- > 0;)
      if (std::ldexp(cell_pixels, int(k)) >= 1) expected = k;
    const FrameResult f = session.render(s.camera);
    EXPECT_EQ(f.level, expected) << "zoom " << zoom << ", cell " << cell_pixels << " px";
    EXPECT_LE(f.level, previous);
    previous = f.level;
    // The auto frame is the forced level's frame, and its depth is level-0 t.
    Scene forced = s;
    forced.lod.mode = LodMode::fixed;
    forced.lod.level = f.level;
    RenderSession fixed(forced);
    EXPECT_TRUE(same_image(fixed.render(forced.camera).image, f.image));
    if (f.level > 0) {
      Scene zero = s;
      zero.lod.mode = LodMode::off;
      RenderSession full(zero);
      const FrameResult z = full.render(zero.camera);
      std::vector<double> errors;
      for (size_t p = 0; p < z.image.depth.size(); ++p)
        if (std::isfinite(z.image.depth[p]) && std::isfinite(f.image.depth[p]))
          errors.push_back(std::fabs(z.image.depth[p] - f.image.depth[p]));
      ASSERT_FALSE(errors.empty());
      std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
      const double median = errors[errors.size() / 2];
      // A level's t in its own voxel units would be off by a factor 2^level (tens of voxels here).
      EXPECT_LT(median, 0.5) << "level " << f.level << ": depth must stay in level-0 voxel units";
    }
  }
  EXPECT_EQ(previous, 0u);
  // A larger --lod-pixels accepts coarser levels.
  Scene s = sphere_scene(path);
  s.lod.pixels = 8;
  EXPECT_EQ(RenderSession(s).render(s.camera).level, 3u);
}

bool has_warning(const RenderSession& s, const std::string& text) {
  for (const auto& w : s.warnings())
    if (w.find(text) != std::string::npos) return true;
  return false;
}

TEST(Lod, MissingStaleAndCorruptLevelsFallBackWithAWarning) {
  ScratchDirectory dir;
  const std::string path = sphere_with_levels(dir, "s", 2);
  Scene s = sphere_scene(path);
  s.lod.mode = LodMode::fixed;
  s.lod.level = 2;
  Scene zero = sphere_scene(path);
  zero.lod.mode = LodMode::off;
  const Image level0 = RenderSession(zero).render(zero.camera).image;
  {
    RenderSession ok(s);
    EXPECT_TRUE(ok.warnings().empty());
    EXPECT_EQ(ok.render(s.camera).level, 2u);
  }
  auto expect_fallback = [&](const std::string& label, const std::string& text, uint32_t levels_left) {
    RenderSession session(s);
    EXPECT_TRUE(has_warning(session, text)) << label << ": " << (session.warnings().empty() ? "" : session.warnings()[0]);
    EXPECT_EQ(session.level_count(), levels_left) << label;
    const FrameResult f = session.render(s.camera);
    EXPECT_EQ(f.level, 0u) << label;
    EXPECT_TRUE(same_image(f.image, level0)) << label;
  };
  const std::string l2 = level_volume_path(path, 2), l1 = level_volume_path(path, 1), manifest = levels_manifest_path(path);
  // Missing level 2: levels 0..1 remain, level 2 asked for -> level 0.
  std::filesystem::rename(l2, l2 + ".away");
  expect_fallback("missing", "missing: " + l2, 2);
  std::filesystem::rename(l2 + ".away", l2);
  // A level tree built from other data: stale.
  std::filesystem::copy_file(level_tree_path(path, 1), dir.path("keep.tree"));
  {
    Volume other(l2);
    TreeBuildOptions t;
    t.show_progress = false;
    build_tree(other, level_tree_path(path, 1), t);
  }
  expect_fallback("stale tree", "stale: ", 1);
  std::filesystem::copy_file(dir.path("keep.tree"), level_tree_path(path, 1), std::filesystem::copy_options::overwrite_existing);
  // A corrupt level header.
  std::string bytes = bytes_of(l1);
  {
    std::string bad = bytes;
    bad[20] ^= 0x5a;
    std::ofstream(l1, std::ios::binary | std::ios::trunc) << bad;
  }
  expect_fallback("corrupt header", "corrupt: ", 1);
  // Level 0 rewritten (another seed): the whole manifest is stale.
  std::ofstream(l1, std::ios::binary | std::ios::trunc) << bytes;
  const std::string original = bytes_of(path);
  {
    GenerateOptions g;
    g.field = Field::sphere;
    g.dims = {97, 97, 96};
    g.brick_edge = 16;
    generate_volume(path, g);
    Volume v(path);
    TreeBuildOptions t;
    t.show_progress = false;
    build_tree(v, default_tree_for_volume(path), t);
  }
  {
    Scene again = s;
    RenderSession session(again);
    EXPECT_TRUE(has_warning(session, "stale: " + manifest));
    EXPECT_EQ(session.level_count(), 1u);
    EXPECT_EQ(session.render(again.camera).level, 0u);
  }
  std::ofstream(path, std::ios::binary | std::ios::trunc) << original;
  {
    Volume v(path);
    TreeBuildOptions t;
    t.show_progress = false;
    build_tree(v, default_tree_for_volume(path), t);
  }
  // A manifest that is not JSON, and one with a wrong field.
  const std::string manifest_text = bytes_of(manifest);
  std::ofstream(manifest, std::ios::trunc) << "{ not json";
  expect_fallback("corrupt manifest", "corrupt: " + manifest, 1);
  {
    nlohmann::json j = nlohmann::json::parse(manifest_text);
    j["levels"][1]["dims"] = {10, 10, 10};
    std::ofstream(manifest, std::ios::trunc) << j.dump();
  }
  expect_fallback("bad dims", "levels[1].dims", 1);
  std::ofstream(manifest, std::ios::trunc) << manifest_text;
  // Corrupt voxels inside a brick the surface needs: found only when the frame reads it; the
  // session drops the level, warns, and draws level 0.
  {
    Volume v(l2);
    // The brick holding a point of the sphere's surface (radius a quarter of the side).
    const Dims d = v.dims();
    const uint64_t b = v.grid().index(v.grid().brick_of(0, d[0] / 2 + d[0] / 4), v.grid().brick_of(1, d[1] / 2),
                                      v.grid().brick_of(2, d[2] / 2));
    const BrickEntry e = v.brick_entry(b);
    std::string bad = bytes_of(l2);
    for (uint64_t i = 0; i < e.stored_bytes; i += 7) bad[e.offset + i] ^= 0x11;
    std::ofstream(l2, std::ios::binary | std::ios::trunc) << bad;
  }
  {
    RenderSession session(s);
    EXPECT_TRUE(session.warnings().empty());
    const FrameResult f = session.render(s.camera);
    EXPECT_EQ(f.level, 0u);
    EXPECT_TRUE(has_warning(session, "level 2 failed"));
    EXPECT_TRUE(same_image(f.image, level0));
  }
}

TEST(Lod, PyramidBuildsUnderAMemoryCapSmallerThanTheVolume) {
  std::string why;
  if (!memory_cap_available(&why)) GTEST_SKIP() << "no memory cgroup: " << why;
  ScratchDirectory dir;
  // 57 MB of voxels under a 40 MiB cap (heap and page cache together).
  const std::string path = make_volume(dir, "big", Field::sphere, {384, 384, 384}, VoxelType::u8, 32);
  MemoryCapOptions o;
  o.limit_bytes = 40ull << 20;
  o.stderr_path = dir.path("stderr");
  const MemoryCapResult r = run_with_memory_cap(
      {MATRYOSHKA_CLI, "pyramid", path, "--levels", "3", "--tree", "compact", "--memory", std::to_string(8 << 20)}, o);
  ASSERT_TRUE(r.succeeded()) << r.to_json().dump() << bytes_of(dir.path("stderr"));
  EXPECT_TRUE(r.capped);
  EXPECT_LE(r.peak_bytes, o.limit_bytes);
  // The same level built here without a cap, with a budget that holds it whole.
  Volume v(path);
  downsample_volume(v, dir.path("free.vol"), DownsampleRule::subsample, uint64_t(1) << 32);
  EXPECT_TRUE(bytes_of(dir.path("free.vol")) == bytes_of(level_volume_path(path, 1)));
  const LevelStack levels = open_levels(v, true);
  EXPECT_EQ(levels.count(), 4u);
  EXPECT_TRUE(levels.warnings.empty());
}

// The viewer's connections share one opened level stack, as they share the level-0 volume and
// tree: every session draws from the same mapped level files, and draws what a session that
// opened its own files draws.
TEST(Lod, SessionsShareOneOpenedLevelStack) {
  ScratchDirectory dir;
  const std::string path = sphere_with_levels(dir, "s", 2, {129, 129, 129});
  auto volume = std::make_shared<const Volume>(path);
  auto tree = std::make_shared<const IntervalTree>(default_tree_for_volume(path));
  auto levels = std::make_shared<const LevelStack>(open_levels(*volume, true));
  ASSERT_EQ(levels->count(), 3u);
  Scene scene = sphere_scene(path);
  scene.camera.zoom = 0.5;  // cells of a quarter pixel: level 2, the coarsest there is
  RenderSession own(scene);
  const FrameResult expected = own.render(scene.camera);
  ASSERT_EQ(expected.level, 2u);
  RenderSession a(scene, volume, tree, levels), b(scene, volume, tree, levels);
  for (RenderSession* s : {&a, &b}) {
    ASSERT_EQ(s->level_count(), 3u);
    EXPECT_EQ(&s->level_volume(1), levels->levels[0].volume.get());
    EXPECT_EQ(&s->level_volume(2), levels->levels[1].volume.get());
    const FrameResult f = s->render(scene.camera);
    EXPECT_EQ(f.level, 2u);
    EXPECT_TRUE(same_image(f.image, expected.image));
  }
  EXPECT_EQ(levels.use_count(), 3);  // the stack, a and b: nothing reopened
  // Levels opened without trees cannot serve the Matryoshka renderer.
  auto bare = std::make_shared<const LevelStack>(open_levels(*volume, false));
  EXPECT_THROW(RenderSession(scene, volume, tree, bare), Error);
}

// A session opened with LOD off has no levels; a later scene with LOD on opens them, and the
// frames are those of a session opened with that scene.
TEST(Lod, SetSceneTurnsLevelsOnInASessionOpenedWithLodOff) {
  ScratchDirectory dir;
  const std::string path = sphere_with_levels(dir, "s", 2, {129, 129, 129});
  Scene off = sphere_scene(path);
  off.camera.zoom = 0.5;
  off.lod.mode = LodMode::off;
  RenderSession session(off);
  EXPECT_EQ(session.level_count(), 1u);
  EXPECT_EQ(session.render(off.camera).level, 0u);
  for (LodMode mode : {LodMode::automatic, LodMode::fixed}) {
    Scene on = off;
    on.lod.mode = mode;
    on.lod.level = 1;
    session.set_scene(on);
    EXPECT_EQ(session.level_count(), 3u);
    const FrameResult f = session.render(on.camera);
    EXPECT_EQ(f.level, mode == LodMode::automatic ? 2u : 1u);
    RenderSession fresh(on);
    EXPECT_TRUE(same_image(f.image, fresh.render(on.camera).image));
  }
  session.set_scene(off);
  EXPECT_EQ(session.render(off.camera).level, 0u);
  EXPECT_TRUE(session.warnings().empty());
}

TEST(Lod, BadLevelCountsAreRefused) {
  EXPECT_THROW(pyramid_dims({64, 64, 64}, 0), Error);
  EXPECT_THROW(pyramid_dims({64, 64, 64}, kMaxLevels + 1), Error);
  EXPECT_EQ(pyramid_dims({64, 64, 64}, 6).back(), (Dims{2, 2, 2}));
  EXPECT_THROW(pyramid_dims({64, 64, 64}, 7), Error);  // 2 voxels cannot halve
  EXPECT_EQ(coarser_dims({2, 1, 3}), (Dims{2, 1, 2}));
  EXPECT_EQ(coarser_dims({6, 5, 4}), (Dims{4, 3, 3}));
  EXPECT_EQ(choose_level(0.1, 4, 1), 3u);   // 0.8 pixel at level 3, the coarsest there is
  EXPECT_EQ(choose_level(0.2, 4, 1), 3u);   // 1.6 pixels at level 3
  EXPECT_EQ(choose_level(0.3, 4, 1), 2u);   // 1.2 pixels at level 2, 0.6 at level 1
  EXPECT_EQ(choose_level(1.2, 4, 1), 0u);
  EXPECT_EQ(choose_level(0.99, 4, 1), 1u);  // a level-0 cell just under a pixel is left out
  EXPECT_EQ(choose_level(0.5, 4, 1), 1u);   // exactly one pixel is large enough
  EXPECT_EQ(choose_level(0.25, 4, 2), 3u);
  EXPECT_EQ(choose_level(0.3, 4, 0.5), 1u);
  EXPECT_EQ(choose_level(0.1, 1, 1), 0u);   // no levels: level 0
}

}  // namespace
}  // namespace matryoshka
