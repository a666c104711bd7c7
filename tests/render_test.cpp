// The Matryoshka renderer against the reference renderer (every cell along every ray, in ray
// order): the same image up to rounding, for many volumes, views and multi-surface scenes.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>

#include "core/error.h"
#include "core/parallel.h"
#include "generate/procedural.h"
#include "import/import.h"
#include "render/render_session.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

struct Comparison {
  uint64_t pixels = 0, over_one = 0;
  float worst = 0;
};

Comparison compare(const Image& a, const Image& b) {
  Comparison c;
  c.pixels = uint64_t(a.width) * a.height;
  for (uint64_t p = 0; p < c.pixels; ++p) {
    float d = 0;
    for (int k = 0; k < 4; ++k) d = std::max(d, std::fabs(a.rgba[4 * p + k] - b.rgba[4 * p + k]));
    c.worst = std::max(c.worst, d);
    if (d > 1.0f / 255.0f) ++c.over_one;
  }
  return c;
}

std::string make_volume(const ScratchDirectory& dir, const std::string& name, Field field, Dims dims,
                        VoxelType type = VoxelType::u8, std::array<double, 3> spacing = {1, 1, 1}) {
  GenerateOptions g;
  g.field = field;
  g.dims = dims;
  g.type = type;
  g.spacing = spacing;
  g.brick_edge = 16;
  const std::string path = dir.path(name + ".vol");
  generate_volume(path, g);
  Volume volume(path);
  TreeBuildOptions o;
  o.variant = TreeVariant::ordered;
  build_tree(volume, dir.path(name + ".tree"), o);
  return path;
}

void expect_matches_reference(const std::string& volume, std::vector<Surface> surfaces, CameraSpec camera,
                              const std::string& label) {
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = surfaces;
  scene.camera = camera;
  scene.renderer = RendererKind::matryoshka;
  RenderSession matryoshka(scene);
  scene.renderer = RendererKind::reference;
  RenderSession reference(scene);
  const FrameResult a = matryoshka.render(camera), b = reference.render(camera);
  const Comparison c = compare(a.image, b.image);
  EXPECT_LE(double(c.over_one), 0.001 * double(c.pixels)) << label << ": " << c.over_one << " pixels differ by > 1/255";
  EXPECT_LE(c.worst, 8.0f / 255.0f) << label;
  uint64_t covered = 0;
  for (uint64_t p = 0; p < c.pixels; ++p) covered += b.image.rgba[4 * p + 3] > 0;
  EXPECT_GT(covered, c.pixels / 50) << label << ": the scene shows almost nothing, the test would prove little";
}

std::vector<CameraSpec> views(uint32_t size) {
  std::vector<CameraSpec> out;
  const double angles[][2] = {{0, 0}, {90, 0}, {180, 0}, {270, 0}, {0, 90}, {0, -90}, {45, 0}, {0, 45},
                              {45, 35.26439}, {225, -35.26439}, {30, 25}, {-70, 60}, {137, -12}, {200, 80}};
  for (const auto& a : angles) {
    CameraSpec c;
    c.azimuth = a[0];
    c.elevation = a[1];
    c.width = c.height = size;
    out.push_back(c);
  }
  return out;
}

TEST(Render, OpaqueSurfaceMatchesReferenceFromManyViews) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "noise", Field::noise, {40, 36, 33});
  for (const CameraSpec& c : views(96))
    expect_matches_reference(v, {Surface{120, {0.9f, 0.8f, 0.6f}, 1}}, c,
                             "noise az " + std::to_string(c.azimuth) + " el " + std::to_string(c.elevation));
}

TEST(Render, SeveralTransparentSurfacesMatchReference) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "ml", Field::marschner_lobb, {41, 41, 41});
  const std::vector<Surface> surfaces = {Surface{80, {0.2f, 0.4f, 0.9f}, 0.3f}, Surface{128, {0.9f, 0.3f, 0.2f}, 0.5f},
                                         Surface{170, {0.9f, 0.9f, 0.3f}, 1.0f}};
  for (const CameraSpec& c : views(80))
    expect_matches_reference(v, surfaces, c, "ml az " + std::to_string(c.azimuth) + " el " + std::to_string(c.elevation));
}

// All 32 surfaces a scene may have, translucent and nested: a pixel batch's survivors then have
// more crossings than one round of them holds, so they are solved and shaded in several.
TEST(Render, ThirtyTwoTranslucentSurfacesMatchReference) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "ml", Field::marschner_lobb, {41, 41, 41});
  std::vector<Surface> surfaces;
  for (int s = 0; s < 32; ++s)
    surfaces.push_back(Surface{20.0 + 7.0 * s, {0.3f + 0.02f * s, 0.5f, 0.9f - 0.02f * s}, s == 31 ? 1.0f : 0.15f});
  for (const CameraSpec& c : views(64))
    expect_matches_reference(v, surfaces, c, "32 surfaces, az " + std::to_string(c.azimuth) + " el " + std::to_string(c.elevation));
}

TEST(Render, AnisotropicSpacingAndThinVolumes) {
  ScratchDirectory dir;
  const std::string a = make_volume(dir, "aniso", Field::torus, {30, 28, 20}, VoxelType::u8, {3.2, 3.2, 1.5});
  const std::string thin = make_volume(dir, "thin", Field::noise, {40, 30, 2});
  const std::string two = make_volume(dir, "two", Field::noise, {25, 3, 31});
  for (const CameraSpec& c : views(72)) {
    expect_matches_reference(a, {Surface{128, {0.8f, 0.8f, 0.8f}, 0.6f}, Surface{200, {0.8f, 0.2f, 0.2f}, 1}}, c,
                             "aniso az " + std::to_string(c.azimuth) + " el " + std::to_string(c.elevation));
  }
  for (const std::string& v : {thin, two}) {
    for (const CameraSpec& c : views(64)) {
      Scene scene;
      scene.volume_path = v;
      scene.surfaces = {Surface{60, {0.8f, 0.8f, 0.8f}, 0.7f}};
      scene.camera = c;
      RenderSession m(scene);
      scene.renderer = RendererKind::reference;
      RenderSession r(scene);
      const Comparison cmp = compare(m.render(c).image, r.render(c).image);
      EXPECT_LE(double(cmp.over_one), 0.001 * double(cmp.pixels)) << v << " az " << c.azimuth << " el " << c.elevation;
      EXPECT_LE(cmp.worst, 8.0f / 255.0f);
    }
  }
}

TEST(Render, FloatAndSignedVolumes) {
  ScratchDirectory dir;
  const std::string f = make_volume(dir, "f", Field::sphere, {33, 29, 31}, VoxelType::f32);
  const std::string s = make_volume(dir, "s", Field::noise, {30, 30, 30}, VoxelType::i16);
  CameraSpec c;
  c.azimuth = 33;
  c.elevation = 21;
  c.width = c.height = 96;
  expect_matches_reference(f, {Surface{0.5, {0.8f, 0.8f, 0.8f}, 1}}, c, "f32 sphere");
  expect_matches_reference(s, {Surface{15000, {0.8f, 0.8f, 0.8f}, 0.5f}, Surface{16000, {0.9f, 0.2f, 0.2f}, 1}}, c, "i16 noise");
}

TEST(Render, RaycastBaselineMatchesReference) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "noise", Field::noise, {40, 40, 40});
  CameraSpec c;
  c.azimuth = 20;
  c.elevation = 30;
  c.width = c.height = 96;
  Scene scene;
  scene.volume_path = v;
  scene.surfaces = {Surface{120, {0.9f, 0.8f, 0.6f}, 0.6f}, Surface{150, {0.9f, 0.2f, 0.2f}, 1}};
  scene.renderer = RendererKind::raycast;
  RenderSession raycast(scene);
  scene.renderer = RendererKind::reference;
  RenderSession reference(scene);
  const Comparison cmp = compare(raycast.render(c).image, reference.render(c).image);
  EXPECT_EQ(cmp.over_one, 0u);
}

TEST(Render, ImageIsIdenticalForOneAndTwoThreads) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "noise", Field::noise, {48, 48, 48});
  Scene scene;
  scene.volume_path = v;
  scene.surfaces = {Surface{110, {0.2f, 0.4f, 0.9f}, 0.4f}, Surface{140, {0.9f, 0.3f, 0.2f}, 1}};
  CameraSpec c;
  c.width = 200;
  c.height = 150;
  Image one, two;
  {
    ThreadLimit limit(1);
    RenderSession s(scene);
    one = s.render(c).image;
  }
  {
    ThreadLimit limit(2);
    RenderSession s(scene);
    two = s.render(c).image;
  }
  EXPECT_EQ(one.rgba, two.rgba);
  EXPECT_EQ(one.depth, two.depth);
}

// The traversal drawn in chunks of a few hundred visits, with the bricks of each chunk prefetched
// while the one before is drawn, or each chunk drawn by a task while the next is traversed, gives
// the same bytes as one chunk for the whole frame.
TEST(Render, ChunkedAndPrefetchedFramesEqualOneChunk) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "n", Field::noise, {48, 44, 40});
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = {parse_surface("100:0.9,0.6,0.3,0.4"), parse_surface("150")};
  for (const CameraSpec& camera : {views(96)[8], views(96)[11]}) {
    RenderSession whole(scene), chunked(scene);
    whole.workspace().chunk_visits = size_t(1) << 30;
    whole.workspace().prefetch_next_frame = false;
    chunked.workspace().chunk_visits = 333;
    chunked.workspace().prefetch_next_frame = true;
    // Without prefetching, each chunk is drawn by a task while the next is traversed.
    RenderSession overlapped(scene);
    overlapped.workspace().chunk_visits = 333;
    overlapped.workspace().prefetch_next_frame = false;
    const FrameResult a = whole.render(camera), b = chunked.render(camera), c = overlapped.render(camera);
    EXPECT_TRUE(b.stats.prefetched);
    EXPECT_FALSE(a.stats.prefetched);
    EXPECT_FALSE(c.stats.prefetched);
    EXPECT_GT(b.stats.cells_visited, 3000u) << "enough visits for many chunks";
    EXPECT_EQ(a.image.rgba, b.image.rgba);
    EXPECT_EQ(a.image.depth, b.image.depth);
    EXPECT_EQ(a.image.rgba, c.image.rgba);
    EXPECT_EQ(a.image.depth, c.image.depth);
  }
}

// A brick found corrupt while a chunk is drawn (by the task that draws one chunk while the next is
// traversed) ends the frame with the volume's error naming the brick, every time: no crash, no
// hang, and the session renders the same error again rather than a partial image.
TEST(Render, CorruptBrickMetWhileDrawingIsTheVolumesError) {
  ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {48, 44, 40};
  g.brick_edge = 16;
  const std::string path = dir.path("n.vol");
  generate_volume(path, g);
  {
    // The normal tree answers from its own entries, so the query reads no voxels: the renderer
    // is the first to read the brick.
    const Volume volume(path);
    TreeBuildOptions o;
    o.variant = TreeVariant::normal;
    build_tree(volume, dir.path("n.tree"), o);
  }
  uint64_t offset = 0, bytes = 0;
  {
    const Volume volume(path);
    const BrickEntry e = volume.brick_entry(volume.grid().index(1, 1, 1));  // the middle of the volume
    offset = e.offset;
    bytes = e.stored_bytes;
  }
  std::FILE* f = std::fopen(path.c_str(), "r+b");
  ASSERT_TRUE(f);
  std::fseek(f, long(offset + bytes / 2), SEEK_SET);
  const int c = std::fgetc(f);
  std::fseek(f, long(offset + bytes / 2), SEEK_SET);
  std::fputc(c ^ 0x5a, f);
  std::fclose(f);
  Scene scene;
  scene.volume_path = path;
  scene.tree_path = dir.path("n.tree");
  scene.surfaces = {parse_surface("128")};
  RenderSession session(scene);
  session.workspace().chunk_visits = 64;  // many chunks, each drawn by a task
  session.workspace().prefetch_next_frame = false;
  for (int attempt = 0; attempt < 3; ++attempt) {
    try {
      session.render(views(64)[attempt]);
      ADD_FAILURE() << "a frame over a corrupt brick rendered";
    } catch (const FormatError& e) {
      EXPECT_NE(std::string(e.what()).find("crc"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
    }
  }
}

// One view rendered with culling and without: the same bytes, colour and depth.
std::pair<FrameResult, FrameResult> render_with_and_without_culling(RenderSession& culled, RenderSession& full,
                                                                    double azimuth, double elevation, uint32_t size) {
  CameraSpec camera;
  camera.azimuth = azimuth;
  camera.elevation = elevation;
  camera.width = camera.height = size;
  std::pair<FrameResult, FrameResult> frames{culled.render(camera), full.render(camera)};
  EXPECT_EQ(frames.first.image.rgba, frames.second.image.rgba) << azimuth;
  EXPECT_EQ(frames.first.image.depth, frames.second.image.depth) << azimuth;
  return frames;
}

// Layer-level occlusion leaves out whole inner layers only when what they could show is already
// covered: a filled noise scene where it triggers renders to the same bytes without it. Whether a
// test passes depends on what has been drawn by then, and with two threads a chunk may still be
// being drawn beside the traversal (under load, no view here skipped); with one, a chunk is drawn
// where the traversal waits for it, so what a test sees, and whether some view skips, is fixed.
TEST(Render, LayerCullingSkipsInnerLayersAndChangesNoPixel) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "n", Field::noise, {128, 128, 128});
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = {parse_surface("30")};
  Scene without = scene;
  without.layer_culling = false;
  for (int threads : {1, 0}) {
    ThreadLimit limit(threads);
    RenderSession culled(scene), full(without);
    uint64_t skipped = 0;
    for (double azimuth : {30.0, 120.0, 210.0, 300.0}) {
      const auto [a, b] = render_with_and_without_culling(culled, full, azimuth, CameraSpec{}.elevation, 256);
      EXPECT_EQ(b.stats.layers_skipped, 0u);
      if (a.stats.entries_skipped > 0) {
        EXPECT_LT(a.stats.cells_visited + a.stats.cells_culled, b.stats.cells_visited + b.stats.cells_culled) << azimuth;
      }
      skipped += a.stats.entries_skipped;
    }
    if (threads == 1) {
      EXPECT_GT(skipped, 0u) << "the scene should let some view skip inner layers";
    }
  }
}

// Where a layer test drew early and still failed (surfaces that never cover what lies inside), the
// next frames test against the buffer as it is, without drawing early, and then try again; those
// frames are the same bytes as the one that drew early.
TEST(Render, LayerTestsStopDrawingEarlyWhereItSavesNothingAndChangeNoPixel) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "n", Field::noise, {128, 128, 128});
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = {parse_surface("100")};
  RenderSession session(scene);
  CameraSpec camera;
  camera.width = camera.height = 256;
  const FrameResult first = session.render(camera);
  ASSERT_GT(first.stats.early_draws, 0u) << "the scene should make a layer test draw early";
  std::vector<uint64_t> early;
  for (int k = 1; k <= 9; ++k) {
    const FrameResult f = session.render(camera);
    early.push_back(f.stats.early_draws);
    EXPECT_EQ(f.stats.layers_skipped, 0u) << k << ": no layer test passes in this scene";
    EXPECT_EQ(f.image.rgba, first.image.rgba) << k;
    EXPECT_EQ(f.image.depth, first.image.depth) << k;
  }
  for (int k = 0; k < 7; ++k) EXPECT_EQ(early[k], 0u) << k + 1 << ": resting after a frame whose early drawing saved nothing";
  EXPECT_EQ(early[7], first.stats.early_draws) << "trying again after the rest";
  EXPECT_EQ(early[8], 0u);
}

// Block-level occlusion leaves out the blocks of a closed surface's back half: the same bytes as
// without any culling, for an opaque and a translucent-over-opaque scene, at several views.
TEST(Render, BlockCullingLeavesOutHiddenBlocksAndChangesNoPixel) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "s", Field::sphere, {96, 96, 96});
  for (const std::vector<std::string>& surfaces : std::vector<std::vector<std::string>>{{"128"}, {"100:1,0.5,0.3,0.4", "160"}}) {
    Scene scene;
    scene.volume_path = volume;
    for (const std::string& s : surfaces) scene.surfaces.push_back(parse_surface(s));
    Scene without = scene;
    without.layer_culling = false;
    RenderSession culled(scene), full(without);
    uint64_t skipped = 0;
    for (double azimuth : {30.0, 135.0, 250.0}) {
      const auto [a, b] = render_with_and_without_culling(culled, full, azimuth, azimuth > 200 ? -40 : 25, 160);
      EXPECT_EQ(b.stats.block_entries_skipped, 0u);
      if (a.stats.block_entries_skipped > 0) {
        EXPECT_LT(a.stats.cells_visited + a.stats.cells_culled + a.stats.cells_no_pixel,
                  b.stats.cells_visited + b.stats.cells_culled + b.stats.cells_no_pixel)
            << azimuth << ": the left-out cells are neither drawn nor culled";
      }
      skipped += a.stats.block_entries_skipped;
    }
    EXPECT_GT(skipped, 0u) << "a sphere's back half should be left out block by block";
  }
}

// Where few block tests pass (a sphere's near planes: its front cap is drawn as they are
// traversed, so little lies behind opaque pixels yet), those tests rest for the next frames and then
// try again, while the far planes' keep testing; every frame is the same bytes as the first.
TEST(Render, BlockTestsRestWhereFewPassAndChangeNoPixel) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "s", Field::sphere, {96, 96, 96});
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = {parse_surface("128")};
  RenderSession session(scene);
  CameraSpec camera;
  camera.width = camera.height = 160;
  const FrameResult first = session.render(camera);
  ASSERT_GT(first.stats.blocks_tested, 0u);
  ASSERT_GT(first.stats.block_entries_skipped, 0u) << "the far planes' tests should pass";
  std::vector<uint64_t> tested;
  for (int k = 1; k <= 9; ++k) {
    const FrameResult f = session.render(camera);
    tested.push_back(f.stats.blocks_tested);
    EXPECT_GT(f.stats.block_entries_skipped, 0u) << k << ": the far planes go on testing";
    EXPECT_EQ(f.image.rgba, first.image.rgba) << k;
    EXPECT_EQ(f.image.depth, first.image.depth) << k;
  }
  for (int k = 0; k < 7; ++k) EXPECT_LT(tested[k], first.stats.blocks_tested) << k + 1 << ": the near planes' tests rest";
  EXPECT_EQ(tested[7], first.stats.blocks_tested) << "trying again after the rest";
  EXPECT_LT(tested[8], first.stats.blocks_tested);
}

// Where the far planes' block tests fail too (open surfaces, as aneurism's vessels), they rest
// as the near planes' do, and a resting frame does not stop to draw what is pending before the far
// planes: the far planes stream on into chunks drawn beside the traversal. Those frames are the
// same bytes as the first, which tested every block and drew everything before the far planes,
// and as a session without any culling; with small chunks, many of them cross into the far planes.
TEST(Render, RestingFarBlockTestsLetTheFarPlanesStreamOnAndChangeNoPixel) {
  ScratchDirectory dir;
  const std::string volume = make_volume(dir, "n", Field::noise, {96, 96, 96});
  Scene scene;
  scene.volume_path = volume;
  scene.surfaces = {parse_surface("100:1,0.5,0.3,0.5"), parse_surface("150")};
  Scene without = scene;
  without.layer_culling = false;
  RenderSession session(scene), full(without);
  session.workspace().chunk_visits = 333;
  session.workspace().prefetch_next_frame = false;
  CameraSpec camera;
  camera.width = camera.height = 160;
  const FrameResult reference = full.render(camera);
  const FrameResult first = session.render(camera);
  ASSERT_GT(first.stats.blocks_tested, 0u);
  EXPECT_EQ(first.image.rgba, reference.image.rgba);
  EXPECT_EQ(first.image.depth, reference.image.depth);
  for (int k = 1; k <= 7; ++k) {
    // (A frame that took major page faults would turn prefetching on for the next, which draws
    // its chunks on this thread: not the path under test.)
    session.workspace().prefetch_next_frame = false;
    const FrameResult f = session.render(camera);
    EXPECT_EQ(f.stats.blocks_tested, 0u) << k << ": the near and the far planes' tests rest";
    EXPECT_EQ(f.image.rgba, reference.image.rgba) << k;
    EXPECT_EQ(f.image.depth, reference.image.depth) << k;
  }
}

TEST(Render, ChangingTheIsovalueOfAnOpenSessionEqualsAFreshSession) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "noise", Field::noise, {40, 40, 40});
  Scene scene;
  scene.volume_path = v;
  scene.surfaces = {Surface{100, {0.9f, 0.8f, 0.6f}, 1}};
  CameraSpec c;
  c.width = c.height = 64;
  RenderSession session(scene);
  session.render(c);
  session.set_surfaces({Surface{140, {0.3f, 0.5f, 0.9f}, 0.5f}});
  const Image changed = session.render(c).image;
  scene.surfaces = {Surface{140, {0.3f, 0.5f, 0.9f}, 0.5f}};
  RenderSession fresh(scene);
  EXPECT_EQ(changed.rgba, fresh.render(c).image.rgba);
}

// The depth map's contract: origin + t*dir (camera JSON) lies on the isosurface.
TEST(Render, DepthIsTheRayParameterOfTheFirstHit) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "sphere", Field::sphere, {41, 41, 41}, VoxelType::f32, {1, 1, 2});
  Scene scene;
  scene.volume_path = v;
  scene.surfaces = {Surface{0.5, {0.8f, 0.8f, 0.8f}, 1}};
  CameraSpec c;
  c.azimuth = 40;
  c.elevation = 10;
  c.width = c.height = 64;
  RenderSession s(scene);
  const FrameResult f = s.render(c);
  Volume volume(v);
  int checked = 0;
  for (uint32_t j = 0; j < 64; ++j)
    for (uint32_t i = 0; i < 64; ++i) {
      const double t = f.image.depth[j * 64 + i];
      if (!std::isfinite(t)) continue;
      const Vec3 p = f.camera.ray_origin(i, j) + f.camera.dir * double(t);
      // Trilinear value at p, interpolated independently here.
      const double x = std::clamp(p.x, 0.0, 39.999), y = std::clamp(p.y, 0.0, 39.999), z = std::clamp(p.z, 0.0, 39.999);
      const uint64_t ix = uint64_t(x), iy = uint64_t(y), iz = uint64_t(z);
      const double u = x - ix, w = y - iy, r = z - iz;
      double value = 0;
      for (int k = 0; k < 8; ++k)
        value += volume.voxel(ix + (k & 1), iy + ((k >> 1) & 1), iz + (k >> 2)) * ((k & 1) ? u : 1 - u) *
                 (((k >> 1) & 1) ? w : 1 - w) * ((k >> 2) ? r : 1 - r);
      EXPECT_NEAR(value, 0.5, 1e-4) << i << "," << j;
      ++checked;
    }
  EXPECT_GT(checked, 300);
}

// The central difference along axis a at voxel c, as a plain loop over Volume::voxel computes it:
// one-sided at the volume's faces, zero across an axis one voxel thick. In long double, which
// holds the difference of any two doubles the volumes here store exactly.
long double central_difference(const Volume& volume, const uint64_t c[3], int a) {
  const Dims& dims = volume.dims();
  uint64_t lo[3] = {c[0], c[1], c[2]}, hi[3] = {c[0], c[1], c[2]};
  lo[a] = c[a] > 0 ? c[a] - 1 : 0;
  hi[a] = c[a] + 1 < dims[a] ? c[a] + 1 : c[a];
  if (hi[a] == lo[a]) return 0;
  return ((long double)volume.voxel(hi[0], hi[1], hi[2]) - volume.voxel(lo[0], lo[1], lo[2])) / (long double)(hi[a] - lo[a]);
}

// The shading gradients: at every corner of every cell, the central difference of the voxels
// around it (one-sided at the volume's faces, zero across an axis one voxel thick), as a plain
// loop over Volume::voxel computes it. Small bricks and odd sizes put most 4x4x4 blocks across
// bricks, where the shader copies the block in runs, one brick lookup each; larger bricks put
// most inside one brick, where bytes take a vector path of their own.
TEST(Render, ShadingGradientsAreCentralDifferencesAcrossBricksAndFaces) {
  ScratchDirectory dir;
  std::mt19937 random(7);
  struct Case {
    Dims dims;
    uint32_t brick_edge;
  };
  for (const VoxelType type : {VoxelType::u8, VoxelType::f32})
    for (const Case test : {Case{{13, 10, 9}, 4}, Case{{6, 1, 5}, 4}, Case{{37, 35, 34}, 16}}) {
      const Dims dims = test.dims;
      VolumeDescription d;
      d.dims = dims;
      d.type = type;
      d.brick_edge = test.brick_edge;
      const std::string path = dir.path("gradients.vol");
      std::filesystem::remove(path);
      {
        const uint64_t n = dims[0] * dims[1] * dims[2];
        VolumeWriter w(path, d);
        if (type == VoxelType::u8) {
          std::vector<uint8_t> voxels(n);
          for (uint8_t& v : voxels) v = uint8_t(random() % 256);
          w.write_slices(voxels.data(), dims[2]);
        } else {
          std::vector<float> voxels(n);
          for (float& v : voxels) v = float(int(random() % 2001) - 1000) / 7.0f;
          w.write_slices(voxels.data(), dims[2]);
        }
        w.finish();
      }
      const Volume volume(path);
      Scene scene;
      const Camera camera = make_camera(scene.camera, volume.dims(), volume.header().spacing);
      const Dims cells = volume.cell_dims();
      dispatch_voxel_type(type, [&](auto tag) {
        CellShader<decltype(tag)> shader(volume, camera, scene);
        for (uint64_t z = 0; z < cells[2]; ++z)
          for (uint64_t y = 0; y < cells[1]; ++y)
            for (uint64_t x = 0; x < cells[0]; ++x) {
              shader.load(uint32_t(x), uint32_t(y), uint32_t(z), 0);
              const Vec3* g = shader.corner_gradients();
              for (int k = 0; k < 8; ++k) {
                const uint64_t c[3] = {x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2)};
                double expected[3];
                for (int a = 0; a < 3; ++a) expected[a] = double(central_difference(volume, c, a));
                ASSERT_EQ(g[k].x, expected[0]) << x << " " << y << " " << z << " corner " << k;
                ASSERT_EQ(g[k].y, expected[1]) << x << " " << y << " " << z << " corner " << k;
                ASSERT_EQ(g[k].z, expected[2]) << x << " " << y << " " << z << " corner " << k;
              }
            }
      });
    }
}

// The light a hit reflects (ambient + diffuse |n . l|, specular |n . l|^shininess for the unit
// world-space normal n of the interpolated gradient, l the headlight) against the textbook formula
// in long double, from gradients of Volume::voxel: for whole, odd and fractional exponents,
// anisotropic spacings at both ends of the format's range, and values whose gradients' squares
// overflow or underflow double (where the shader rescales before normalising).
TEST(Render, ShadingTermsArePhongOfTheUnitWorldNormal) {
  ScratchDirectory dir;
  std::mt19937 random(11);
  const Dims dims{9, 8, 7};
  const std::array<double, 3> spacings[] = {{1, 2.5, 0.5}, {1e-100, 3e-95, 1e-98}, {1e100, 1e95, 2e99}};
  for (const double scale : {1.0, 1e-300, 1e300, 1e-160, 1e160})
    for (const std::array<double, 3>& spacing : spacings) {
      VolumeDescription d;
      d.dims = dims;
      d.type = VoxelType::f64;
      d.spacing = spacing;
      d.brick_edge = 4;
      const std::string path = dir.path("shading.vol");
      std::filesystem::remove(path);
      {
        std::vector<double> voxels(dims[0] * dims[1] * dims[2]);
        for (double& v : voxels) v = double(int(random() % 2001) - 1000) / 1000.0 * scale;
        VolumeWriter w(path, d);
        w.write_slices(voxels.data(), dims[2]);
        w.finish();
      }
      const Volume volume(path);
      for (const double shininess : {40.0, 7.0, 12.5}) {
        Scene scene;
        scene.shading.shininess = shininess;
        const Camera camera = make_camera(scene.camera, volume.dims(), volume.header().spacing);
        const long double light[3] = {-camera.world_dir.x, -camera.world_dir.y, -camera.world_dir.z};
        CellShader<double> shader(volume, camera, scene);
        std::uniform_real_distribution<double> unit(0, 1);
        const Dims cells = volume.cell_dims();
        int checked = 0;
        for (uint64_t z = 0; z < cells[2]; ++z)
          for (uint64_t y = 0; y < cells[1]; ++y)
            for (uint64_t x = 0; x < cells[0]; ++x) {
              shader.load(uint32_t(x), uint32_t(y), uint32_t(z), 0);
              for (int sample = 0; sample < 3; ++sample) {
                const double local[3] = {unit(random), unit(random), unit(random)};
                long double g[3] = {0, 0, 0};
                for (int k = 0; k < 8; ++k) {
                  const uint64_t c[3] = {x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2)};
                  long double weight = 1;
                  for (int a = 0; a < 3; ++a) weight *= ((k >> a) & 1) ? local[a] : 1.0L - local[a];
                  for (int a = 0; a < 3; ++a) g[a] += weight * central_difference(volume, c, a);
                }
                long double norm = 0, along = 0;
                for (int a = 0; a < 3; ++a) {
                  const long double world = g[a] / spacing[a];
                  norm += world * world;
                  along += world * light[a];
                }
                if (norm == 0) continue;  // the flat-gradient fallback: not this test's subject
                const long double ndotl = std::fabs(along) / std::sqrt(norm);
                float shade, specular;
                shader.shading_terms({local[0], local[1], local[2]}, shade, specular);
                const std::string where = std::to_string(x) + " " + std::to_string(y) + " " + std::to_string(z) +
                                          " scale " + std::to_string(std::log10(scale)) + " spacing " + std::to_string(spacing[0]) +
                                          " shininess " + std::to_string(shininess);
                ASSERT_NEAR(shade, scene.shading.ambient + scene.shading.diffuse * ndotl, 1e-6) << where;
                ASSERT_NEAR(specular, scene.shading.specular * std::pow(ndotl, (long double)shininess), 1e-6) << where;
                ++checked;
              }
            }
        EXPECT_GT(checked, 1000);
      }
    }
}

// Where the central differences vanish at all 8 corners (values alternating along x: every
// interior difference spans two equal voxels) the shader falls back to the trilinear field's own
// derivative, here +-10 along x: the normal is the x axis, |n . l| = |l.x|, at any point.
TEST(Render, FlatGradientsShadeWithTheFieldsDerivative) {
  ScratchDirectory dir;
  const Dims dims{8, 6, 5};
  VolumeDescription d;
  d.dims = dims;
  d.type = VoxelType::u8;
  d.spacing = {2, 1, 0.5};
  const std::string path = dir.path("flat.vol");
  {
    std::vector<uint8_t> voxels(dims[0] * dims[1] * dims[2]);
    for (size_t n = 0; n < voxels.size(); ++n) voxels[n] = uint8_t((n % dims[0]) % 2 * 10);
    VolumeWriter w(path, d);
    w.write_slices(voxels.data(), dims[2]);
    w.finish();
  }
  const Volume volume(path);
  Scene scene;
  const Camera camera = make_camera(scene.camera, volume.dims(), volume.header().spacing);
  const double lx = std::fabs(camera.world_dir.x);
  CellShader<uint8_t> shader(volume, camera, scene);
  std::mt19937 random(3);
  std::uniform_real_distribution<double> unit(0, 1);
  int checked = 0;
  for (uint32_t x = 1; x + 2 < dims[0]; ++x)  // cells whose 8 corners all have two x neighbours
    for (uint32_t y = 0; y + 1 < dims[1]; ++y)
      for (uint32_t z = 0; z + 1 < dims[2]; ++z) {
        shader.load(x, y, z, 0);
        const Vec3* g = shader.corner_gradients();
        for (int k = 0; k < 8; ++k) ASSERT_EQ(g[k].x, 0.0);
        float shade, specular;
        shader.shading_terms({unit(random), unit(random), unit(random)}, shade, specular);
        ASSERT_NEAR(shade, scene.shading.ambient + scene.shading.diffuse * lx, 1e-6) << x << " " << y << " " << z;
        ASSERT_NEAR(specular, scene.shading.specular * std::pow(lx, scene.shading.shininess), 1e-6);
        ++checked;
      }
  EXPECT_EQ(checked, 5 * 5 * 4);
}

// Quantized data whose isovalue is a stored value has plateaus: here 127 for x < 9, 128 on
// x = 9, 129 beyond, so at q = 128 the first surface a +x ray meets is the plane x = 9,
// a face between cells. The ray enters the cell beyond that face a rounding error inside it,
// where the field is 128 + 1e-17: that must count as the hit (the cell before excludes its exit
// point). Leaked rays used to pass through such faces (pinholes on the u8 sphere at q = 128).
TEST(Render, PlateauFaceAtTheIsovalueIsHitWithoutPinholes) {
  ScratchDirectory dir;
  const uint64_t n = 24;
  VolumeDescription d;
  d.dims = {n, n, n};
  d.type = VoxelType::u8;
  d.brick_edge = 8;
  const std::string path = dir.path("plateau.vol");
  {
    std::vector<uint8_t> voxels(n * n * n);
    for (uint64_t i = 0; i < voxels.size(); ++i) {
      const uint64_t x = i % n;
      voxels[i] = x < 9 ? 127 : x == 9 ? 128 : 129;
    }
    VolumeWriter w(path, d);
    w.write_slices(voxels.data(), n);
    w.finish();
  }
  Volume volume(path);
  TreeBuildOptions o;
  o.variant = TreeVariant::ordered;
  build_tree(volume, dir.path("plateau.tree"), o);
  Scene scene;
  scene.volume_path = path;
  scene.surfaces = {Surface{128}};
  RenderSession s(scene);
  uint64_t checked = 0, wrong = 0;
  const double views[][2] = {{17, 11}, {-23, 29}, {31, -7}, {3, -41}, {44, 19}};
  for (const auto& v : views) {
    CameraSpec c;
    c.azimuth = v[0];
    c.elevation = v[1];
    c.width = c.height = 96;
    const FrameResult f = s.render(c);
    for (uint32_t j = 0; j < c.height; ++j)
      for (uint32_t i = 0; i < c.width; ++i) {
        // Where the ray meets x = 9, and where it enters the volume's box [0, n-1]^3.
        const Vec3 o0 = f.camera.ray_origin(i, j), dir = f.camera.dir;
        const double t9 = (9 - o0.x) / dir.x;
        const Vec3 p9 = o0 + dir * t9;
        if (!(p9.y > 0.5 && p9.y < n - 1.5 && p9.z > 0.5 && p9.z < n - 1.5)) continue;
        double t_in = -1e300;
        const double lo[3] = {o0.x, o0.y, o0.z}, dd[3] = {dir.x, dir.y, dir.z};
        for (int a = 0; a < 3; ++a)
          if (dd[a] != 0) t_in = std::max(t_in, std::min((0 - lo[a]) / dd[a], (double(n - 1) - lo[a]) / dd[a]));
        if (o0.x + dir.x * t_in > 8.5) continue;  // entered through a side at or past the plateau
        ++checked;
        const double t = f.image.depth[uint64_t(j) * c.width + i];
        if (!(std::fabs(t - t9) <= 1e-6 * (1 + std::fabs(t9)))) ++wrong;
      }
  }
  EXPECT_GT(checked, 5000u);
  EXPECT_EQ(wrong, 0u) << "of " << checked << " rays through the plateau face";
}

TEST(Render, BadScenesGiveClearErrors) {
  ScratchDirectory dir;
  const std::string v = make_volume(dir, "s", Field::sphere, {20, 20, 20});
  const std::string other = make_volume(dir, "o", Field::torus, {20, 20, 20});
  Scene scene;
  scene.volume_path = v;
  scene.surfaces = {Surface{100, {1, 1, 1}, 1}};
  scene.tree_path = dir.path("o.tree");
  EXPECT_THROW(RenderSession s(scene), Error);  // a tree of another volume
  scene.tree_path = dir.path("missing.tree");
  EXPECT_THROW(RenderSession s(scene), Error);
  scene.tree_path.clear();
  RenderSession ok(scene);
  CameraSpec c;
  c.width = 0;
  EXPECT_THROW(ok.render(c), Error);
  c.width = 100000;
  c.height = 10;
  EXPECT_THROW(ok.render(c), Error);
  c.width = c.height = 16;
  c.direction = Vec3{0, 0, 0};
  EXPECT_THROW(ok.render(c), Error);
  // Outside the data range: a warning and an empty (background) image.
  scene.surfaces = {Surface{1000, {1, 1, 1}, 1}};
  RenderSession empty(scene);
  EXPECT_FALSE(empty.warnings().empty());
  c.direction.reset();
  const FrameResult f = empty.render(c);
  for (float x : f.image.rgba) EXPECT_EQ(x, 0.0f);
}

TEST(Render, ExtremeSpacingZoomAndImageSizes) {
  ScratchDirectory dir;
  const std::string stretched = make_volume(dir, "stretched", Field::noise, {24, 24, 6}, VoxelType::u8, {1, 1, 1000});
  const std::string fine = make_volume(dir, "fine", Field::noise, {96, 96, 96});
  CameraSpec c;
  c.azimuth = 31;
  c.elevation = 12;
  c.width = c.height = 64;
  CameraSpec down = c;
  down.elevation = 89.5;  // along the long axis, so the 1000:1 cells fill the frame
  expect_matches_reference(stretched, {Surface{60, {0.8f, 0.8f, 0.8f}, 1}}, down, "spacing 1:1:1000");
  CameraSpec small = c;
  small.width = small.height = 12;  // ~8 cells per pixel
  Scene scene;
  scene.volume_path = fine;
  scene.surfaces = {Surface{90, {0.8f, 0.8f, 0.8f}, 1}};
  {
    RenderSession m(scene);
    scene.renderer = RendererKind::reference;
    RenderSession r(scene);
    const Comparison cmp = compare(m.render(small).image, r.render(small).image);
    EXPECT_LE(cmp.over_one, 0u) << "cells much smaller than a pixel";
    CameraSpec zoomed = c;
    zoomed.zoom = 200;  // the image shows half a cell: one cell is larger than the image
    scene.renderer = RendererKind::matryoshka;
    RenderSession mz(scene);
    const Comparison z = compare(mz.render(zoomed).image, r.render(zoomed).image);
    EXPECT_LE(double(z.over_one), 0.001 * double(z.pixels)) << "extreme zoom";
  }
  scene.renderer = RendererKind::matryoshka;
  scene.volume_path = stretched;
  scene.surfaces = {Surface{60, {0.8f, 0.8f, 0.8f}, 1}};
  RenderSession session(scene);
  c = down;
  CameraSpec one = c;
  one.width = one.height = 1;
  EXPECT_NO_THROW(session.render(one));
  CameraSpec huge = c;
  huge.width = huge.height = 8192;
  const auto start = std::chrono::steady_clock::now();
  const FrameResult big = session.render(huge);
  std::printf("8192x8192 frame: %.2f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  uint64_t covered = 0;
  for (uint64_t p = 0; p < uint64_t(8192) * 8192; ++p) covered += big.image.rgba[4 * p + 3] > 0;
  EXPECT_GT(covered, uint64_t(8192) * 8192 / 100);
}

TEST(Render, AneurismMatchesReference) {
  MATRYOSHKA_REQUIRE_SHARED(nhdr, "aneurism/aneurism.nhdr");
  ScratchDirectory dir;
  import_volume(nhdr, dir.path("a.vol"), ImportOptions{});
  Volume volume(dir.path("a.vol"));
  build_tree(volume, dir.path("a.tree"), TreeBuildOptions{});
  CameraSpec c;
  c.azimuth = 30;
  c.elevation = 25;
  c.width = c.height = 128;
  expect_matches_reference(dir.path("a.vol"), {Surface{56, {0.9f, 0.8f, 0.6f}, 1}}, c, "aneurism 56");
  expect_matches_reference(dir.path("a.vol"), {Surface{56, {0.2f, 0.4f, 0.9f}, 0.3f}, Surface{120, {0.9f, 0.3f, 0.2f}, 1}}, c,
                           "aneurism 56 + 120");
}

}  // namespace
}  // namespace matryoshka
