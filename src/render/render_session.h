// A rendering session: the volume and tree opened once, the scene's isovalues queried once into
// Matryoshka layers, then any number of frames. This is what `matryoshka render` and the
// benchmarks drive.
#pragma once
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "layers/matryoshka_layers.h"
#include "render/renderers.h"
#include "render/scene.h"
#include "tree/interval_tree.h"
#include "volume/volume.h"

namespace matryoshka {

struct FrameResult {
  Camera camera;
  Image image;
  FrameStats stats;
  double seconds = 0;
  double azimuth = 0, elevation = 0;
  uint32_t level = 0;  // level of detail drawn (0 = full resolution); camera and depth stay in level-0 terms
};

struct LevelStack;
struct OpenLevel;

class RenderSession {
 public:
  // Opens the scene's volume and (for the Matryoshka renderer) its tree; checks they belong together.
  explicit RenderSession(Scene scene);
  // A session over a volume and tree that are already open, shared with other sessions (the
  // viewer's connections): the mapped files and the zstd brick cache exist once. `tree` may be
  // null for the ray-casting renderers. `levels` (open_levels of that volume, with trees) shares
  // the levels of detail the same way; null: the session opens them itself when its scene asks.
  RenderSession(Scene scene, std::shared_ptr<const Volume> volume, std::shared_ptr<const IntervalTree> tree,
                std::shared_ptr<const LevelStack> levels = nullptr);
  ~RenderSession();

  const Scene& scene() const { return scene_; }
  const Volume& volume() const { return *volume_; }
  // Queries each surface's isovalue and fills the layers (Matryoshka) or the macrocells (raycast).
  void prepare();
  // Changes the isosurfaces of an open session: the volume and tree stay mapped, the next frame
  // re-queries (what an interactive user pays when moving an isovalue slider).
  void set_surfaces(std::vector<Surface> surfaces);
  bool prepared() const { return prepared_; }  // the scene's isovalues are queried into layers
  // Takes a new scene for an open session: surfaces (re-queried only when they changed), shading,
  // background, method, culling. The volume, tree and renderer must stay those it was opened with.
  void set_scene(const Scene& scene);
  FrameResult render(const CameraSpec& camera);
  // Renders into `result`, reusing its image memory (for orbits and benchmarks).
  void render(const CameraSpec& camera, FrameResult& result);

  std::vector<uint64_t> active_cells() const { return active_cells_; }
  double query_seconds() const { return query_seconds_; }
  double layer_seconds() const { return layer_seconds_; }
  uint64_t layer_bytes() const { return layers_ ? layers_->bytes() : 0; }
  const std::vector<std::string>& warnings() const { return warnings_; }
  // Levels of detail (src/lod/, formats/levels.md; Scene::lod): levels usable, level 0 included
  // (1 when the volume has none), the level a frame at `camera` would draw, the level whose
  // active cells are prepared (what active_cells() and the timings above describe).
  uint32_t level_count() const;
  uint32_t level_for(const CameraSpec& camera) const;
  uint32_t prepared_level() const { return prepared_level_; }
  const Volume& level_volume(uint32_t level) const;
  // The Matryoshka renderer's frame buffers and knobs (chunk size, prefetching), for tests.
  MatryoshkaWorkspace& workspace() { return workspace_; }

 private:
  Scene scene_;
  void complete_open();  // after either constructor: tree against volume, levels, surface warnings
  std::shared_ptr<const Volume> volume_;
  std::shared_ptr<const IntervalTree> tree_;
  std::unique_ptr<MatryoshkaLayers> layers_;
  std::unique_ptr<MacrocellGrid> macrocells_;
  MatryoshkaWorkspace workspace_;
  std::vector<uint64_t> active_cells_;
  double query_seconds_ = 0, layer_seconds_ = 0;
  std::vector<std::string> warnings_;
  bool prepared_ = false;
  // Levels 1.. as opened (read-only, possibly shared with other sessions; null until a scene
  // with LOD on asks for them), and how many levels this session still uses, level 0 included
  // (a level found corrupt mid-frame is dropped here, not in the shared stack).
  std::shared_ptr<const LevelStack> levels_;
  uint32_t usable_levels_ = 1;
  bool levels_reported_ = false;  // the stack's warnings are in warnings_
  uint32_t prepared_level_ = 0;
  void open_levels_if_needed();
  const OpenLevel& open_level(uint32_t level) const;
  void prepare_level(uint32_t level);
  void drop_levels_from(uint32_t level, const std::string& why);
};

// The default tree path for a volume: VOLUME with its extension replaced by ".tree".
std::string default_tree_for_volume(const std::string& volume_path);

struct RenderJob {
  Scene scene;
  uint32_t orbit_frames = 0;  // 0: one frame at the scene's camera
  std::string png_path, depth_path;
  // Called on each frame right after it is rendered, before it is reported or written: the
  // distributed renderer (src/distributed/) composites the ranks' partial images here.
  std::function<void(uint32_t frame, FrameResult& result)> after_render;
};

// Renders the job, writes the PNG (first frame) and depth, and returns the JSON report.
nlohmann::json run_render_job(const RenderJob& job);
// The same in an open session (its scene is set to the job's first), so layers are kept between
// jobs; the first frame is also left in `first_frame` when given (the Python module's frames).
nlohmann::json run_render_job(RenderSession& session, const RenderJob& job, FrameResult* first_frame = nullptr);

}  // namespace matryoshka
