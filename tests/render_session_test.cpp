// An open session given new scenes renders what a fresh session renders for each; the job run in
// a session hands back its first frame, whose pixels are the PNG's.
#include <gtest/gtest.h>
#include <png.h>

#include <vector>

#include "core/error.h"
#include "generate/procedural.h"
#include "render/render_session.h"
#include "test_support.h"
#include "tree/tree_build.h"

namespace matryoshka {
namespace {

std::vector<uint8_t> decode_png_file(const std::string& path) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  EXPECT_TRUE(png_image_begin_read_from_file(&image, path.c_str()));
  image.format = PNG_FORMAT_RGBA;
  std::vector<uint8_t> pixels(PNG_IMAGE_SIZE(image));
  EXPECT_TRUE(png_image_finish_read(&image, nullptr, pixels.data(), 0, nullptr));
  return pixels;
}

// t.vol, a small torus, and its tree t.tree.
void make_torus(const testing::ScratchDirectory& dir) {
  GenerateOptions g;
  g.field = Field::torus;
  g.dims = {40, 36, 33};
  g.brick_edge = 8;
  generate_volume(dir.path("t.vol"), g);
  TreeBuildOptions o;
  o.show_progress = false;
  build_tree_file(dir.path("t.vol"), dir.path("t.tree"), o);
}

TEST(RenderSession, SetSceneRendersWhatAFreshSessionRenders) {
  testing::ScratchDirectory dir;
  make_torus(dir);

  Scene first;
  first.volume_path = dir.path("t.vol");
  first.surfaces = {Surface{128, {0.9f, 0.5f, 0.3f}, 1.0f}};
  first.camera.width = first.camera.height = 96;
  Scene recoloured = first;
  recoloured.surfaces[0].color = {0.2f, 0.4f, 0.9f};
  recoloured.background = {1, 1, 1, 1};
  recoloured.method = IntersectionMethod::linear;
  Scene moved = recoloured;
  moved.surfaces = {Surface{60, {0.9f, 0.9f, 0.9f}, 0.4f}, Surface{200, {0.9f, 0.2f, 0.2f}, 1.0f}};
  moved.camera.azimuth = 110;

  RenderSession open(first);
  for (const Scene& scene : {first, recoloured, moved, first}) {
    RenderJob job;
    job.scene = scene;
    job.png_path = dir.path("a.png");
    FrameResult frame;
    const nlohmann::json in_session = run_render_job(open, job, &frame);
    EXPECT_EQ(to_rgba8(frame.image, scene.background.data()), decode_png_file(job.png_path));
    job.png_path = dir.path("b.png");
    const nlohmann::json fresh = run_render_job(job);
    EXPECT_EQ(decode_png_file(dir.path("a.png")), decode_png_file(dir.path("b.png")));
    EXPECT_EQ(in_session["active_cells"], fresh["active_cells"]);
    EXPECT_EQ(in_session["tree"], dir.path("t.tree"));
  }
  Scene other = first;
  other.renderer = RendererKind::raycast;
  EXPECT_THROW(open.set_scene(other), Error);
}

// The viewer's drag frames are smaller than its still ones, drawn into the same image: a frame
// into storage left larger by an earlier one is the frame a fresh session draws, and storage
// much larger than the frame is not kept.
TEST(RenderSession, FramesOfChangingSizesInOneImageAreFreshSessionsFrames) {
  testing::ScratchDirectory dir;
  make_torus(dir);
  Scene scene;
  scene.volume_path = dir.path("t.vol");
  scene.surfaces = {Surface{128, {0.9f, 0.5f, 0.3f}, 1.0f}};
  RenderSession open(scene);
  FrameResult frame;  // one image for every size, as the viewer keeps it
  const std::pair<uint32_t, uint32_t> sizes[] = {{96, 96}, {48, 48}, {50, 37}, {96, 96}, {97, 20},
                                                  {120, 100}, {30, 90}, {10, 10}, {120, 100}};
  for (const auto& [w, h] : sizes) {
    CameraSpec camera = scene.camera;
    camera.width = w, camera.height = h;
    camera.azimuth = 40;
    open.render(camera, frame);
    RenderSession fresh(scene);
    const FrameResult expected = fresh.render(camera);
    ASSERT_EQ(frame.image.width, w);
    ASSERT_EQ(frame.image.height, h);
    EXPECT_EQ(frame.image.rgba, expected.image.rgba) << w << "x" << h;
    EXPECT_EQ(frame.image.depth, expected.image.depth) << w << "x" << h;
    // Storage is reused down to a 32nd of what it holds, then given back.
    EXPECT_LE(frame.image.depth.capacity(), 32 * uint64_t(w) * h) << w << "x" << h;
  }
}

}  // namespace
}  // namespace matryoshka
