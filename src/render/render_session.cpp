#include "render/render_session.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "core/disk_space.h"
#include "core/error.h"
#include "core/memory_cap.h"
#include "core/resource_usage.h"
#include "lod/level_files.h"
#include "lod/level_select.h"

namespace matryoshka {

std::string default_tree_for_volume(const std::string& volume_path) {
  std::filesystem::path p(volume_path);
  p.replace_extension(".tree");
  return p.string();
}

namespace {
void check_surface_count(size_t count) {
  if (count == 0) throw Error("a scene needs at least one isosurface (--iso Q)", 2);
  if (count > MatryoshkaLayers::kMaxSurfaces) throw Error("at most 32 isosurfaces per scene", 2);
}
}  // namespace

RenderSession::RenderSession(Scene scene) : scene_(std::move(scene)) {
  check_surface_count(scene_.surfaces.size());
  if (scene_.volume_path.empty()) throw Error("the scene names no volume", 2);
  volume_ = std::make_shared<const Volume>(scene_.volume_path);
  if (scene_.renderer == RendererKind::matryoshka) {
    if (scene_.tree_path.empty()) scene_.tree_path = default_tree_for_volume(scene_.volume_path);
    if (!std::filesystem::exists(scene_.tree_path))
      throw Error(scene_.tree_path + ": no tree file; build one with 'matryoshka preprocess " + scene_.volume_path +
                  " -o " + scene_.tree_path + "'");
    tree_ = std::make_shared<const IntervalTree>(scene_.tree_path);
  }
  complete_open();
}

RenderSession::RenderSession(Scene scene, std::shared_ptr<const Volume> volume, std::shared_ptr<const IntervalTree> tree,
                             std::shared_ptr<const LevelStack> levels)
    : scene_(std::move(scene)), volume_(std::move(volume)), tree_(std::move(tree)), levels_(std::move(levels)) {
  check_surface_count(scene_.surfaces.size());
  if (!volume_) throw Error("a render session needs a volume", 2);
  scene_.volume_path = volume_->path();
  if (scene_.renderer == RendererKind::matryoshka) {
    if (!tree_) throw Error(volume_->path() + ": the Matryoshka renderer needs a tree", 2);
    scene_.tree_path = tree_->path();
  }
  complete_open();
}

void RenderSession::complete_open() {
  if (tree_) tree_->check_volume(*volume_);
  if (levels_) {
    if (scene_.renderer == RendererKind::matryoshka)
      for (const OpenLevel& l : levels_->levels)
        if (!l.tree) throw Error(volume_->path() + ": shared levels were opened without their trees", 2);
    usable_levels_ = levels_->count();
  }
  open_levels_if_needed();
  for (const Surface& s : scene_.surfaces) {
    if (!std::isfinite(s.isovalue)) throw Error("isovalue must be finite", 2);
    if (s.isovalue < volume_->header().value_min || s.isovalue > volume_->header().value_max) {
      char text[256];
      std::snprintf(text, sizeof text, "isovalue %g is outside the data range [%g, %g]: that surface is empty",
                    s.isovalue, volume_->header().value_min, volume_->header().value_max);
      warnings_.push_back(text);
    }
  }
}

// Levels are opened the first time a scene has LOD on (at open, or by a later set_scene).
void RenderSession::open_levels_if_needed() {
  if (scene_.lod.mode == LodMode::off) return;
  if (!levels_) {
    levels_ = std::make_shared<const LevelStack>(open_levels(*volume_, scene_.renderer == RendererKind::matryoshka));
    usable_levels_ = levels_->count();
  }
  if (!levels_reported_) {
    warnings_.insert(warnings_.end(), levels_->warnings.begin(), levels_->warnings.end());
    levels_reported_ = true;
  }
  if (scene_.lod.mode == LodMode::fixed && scene_.lod.level >= usable_levels_)
    warnings_.push_back("levels: level " + std::to_string(scene_.lod.level) + " is not available (" +
                        (levels_->manifest_present ? "levels 0.." + std::to_string(usable_levels_ - 1) + " are"
                                                   : "no " + levels_->manifest_path + ": only level 0 is") +
                        "); rendering level 0");
}

RenderSession::~RenderSession() = default;

uint32_t RenderSession::level_count() const { return scene_.lod.mode == LodMode::off ? 1 : usable_levels_; }

const OpenLevel& RenderSession::open_level(uint32_t level) const { return levels_->levels[level - 1]; }

const Volume& RenderSession::level_volume(uint32_t level) const {
  if (level == 0 || level >= level_count()) return *volume_;
  return *open_level(level).volume;
}

uint32_t RenderSession::level_for(const CameraSpec& spec) const {
  const uint32_t count = level_count();
  switch (scene_.lod.mode) {
    case LodMode::off: return 0;
    case LodMode::fixed: return scene_.lod.level < count ? scene_.lod.level : 0;
    case LodMode::automatic: break;
  }
  if (count == 1) return 0;
  const Camera camera = make_camera(spec, volume_->dims(), volume_->header().spacing);
  return choose_level(level0_cell_pixels(camera, volume_->header().spacing), count, scene_.lod.pixels);
}

void RenderSession::drop_levels_from(uint32_t level, const std::string& why) {
  usable_levels_ = std::min(usable_levels_, level);
  warnings_.push_back("levels: level " + std::to_string(level) + " failed (" + why + "); using levels 0.." +
                      std::to_string(level - 1));
  if (prepared_level_ >= level) prepared_ = false;
}

void RenderSession::set_surfaces(std::vector<Surface> surfaces) {
  check_surface_count(surfaces.size());
  for (const Surface& s : surfaces)
    if (!std::isfinite(s.isovalue)) throw Error("isovalue must be finite", 2);
  scene_.surfaces = std::move(surfaces);
  if (scene_.renderer == RendererKind::matryoshka) prepared_ = false;  // the macrocell grid does not depend on them
}

void RenderSession::set_scene(const Scene& scene) {
  if (scene.renderer != scene_.renderer)
    throw Error(std::string("an open session renders with ") + renderer_name(scene_.renderer) + ", not " +
                    renderer_name(scene.renderer) + ": open a new session",
                2);
  // The layers depend on the isovalues only: new colours or opacities reuse them.
  const bool same_isovalues =
      scene.surfaces.size() == scene_.surfaces.size() &&
      std::equal(scene.surfaces.begin(), scene.surfaces.end(), scene_.surfaces.begin(),
                 [](const Surface& a, const Surface& b) { return a.isovalue == b.isovalue; });
  if (!same_isovalues) set_surfaces(scene.surfaces);
  Scene next = scene;
  next.volume_path = scene_.volume_path;
  next.tree_path = scene_.tree_path;
  const bool lod_changed = next.lod.mode != scene_.lod.mode || next.lod.level != scene_.lod.level;
  scene_ = std::move(next);
  if (lod_changed) open_levels_if_needed();
}

void RenderSession::prepare() { prepare_level(level_for(scene_.camera)); }

void RenderSession::prepare_level(uint32_t level) {
  if (prepared_ && prepared_level_ == level) return;
  prepared_ = false;  // until this level's query completes (a corrupt level may throw half-way)
  const Volume& volume = level_volume(level);
  const IntervalTree* tree = level == 0 ? tree_.get() : open_level(level).tree.get();
  layers_.reset();  // one level's layers at a time: the finest can be most of the memory
  macrocells_.reset();
  active_cells_.assign(scene_.surfaces.size(), 0);
  if (scene_.renderer == RendererKind::matryoshka) {
    layers_ = std::make_unique<MatryoshkaLayers>(volume.cell_dims());
    const double start = now_seconds();
    for (uint32_t s = 0; s < scene_.surfaces.size(); ++s) {
      QueryOptions parallel;
      parallel.threads = 0;  // as many as the caller's ThreadLimit (render --threads) allows
      // Each query thread inserts into its own slot of the layers (merged by finish()).
      layers_->prepare_slots(query_thread_slots(parallel));
      const QueryStats q = tree->query_per_thread(
          volume, scene_.surfaces[s].isovalue,
          [&](std::span<const ActiveCell> cells, uint32_t slot) { layers_->insert(cells, s, slot); }, parallel);
      active_cells_[s] = q.active_cells;
    }
    query_seconds_ = now_seconds() - start;
    const double sort_start = now_seconds();
    layers_->finish();
    layer_seconds_ = now_seconds() - sort_start;
  } else if (scene_.renderer == RendererKind::raycast) {
    const double start = now_seconds();
    macrocells_ = std::make_unique<MacrocellGrid>(volume);
    layer_seconds_ = now_seconds() - start;
  }
  prepared_ = true;
  prepared_level_ = level;
}

FrameResult RenderSession::render(const CameraSpec& spec) {
  FrameResult r;
  render(spec, r);
  return r;
}

void RenderSession::render(const CameraSpec& spec, FrameResult& r) {
  r.azimuth = spec.azimuth;
  r.elevation = spec.elevation;
  r.camera = make_camera(spec, volume_->dims(), volume_->header().spacing);
  r.level = level_for(spec);
  for (;;) {
    try {
      prepare_level(r.level);
      const Volume& volume = level_volume(r.level);
      const Camera camera = r.level == 0 ? r.camera : level_camera(r.camera, open_level(r.level).scale);
      const double start = now_seconds();
      if (scene_.renderer == RendererKind::matryoshka)
        render_matryoshka_frame(volume, *layers_, camera, scene_, r.image, r.stats, workspace_);
      else
        render_raycast_frame(volume, macrocells_.get(), camera, scene_, r.image, r.stats);
      r.seconds = now_seconds() - start;
      return;
    } catch (const FormatError& e) {
      // A coarser level whose bricks turn out corrupt: drop it (and those above) and draw level 0.
      if (r.level == 0) throw;
      drop_levels_from(r.level, e.what());
      r.level = 0;
    }
  }
}

namespace {
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}
}  // namespace

namespace {
// Sizes are checked before anything is opened or allocated: the frame buffers against memory,
// the outputs against the free disk, the orbit against a frame count that can finish.
constexpr uint32_t kMaxOrbitFrames = 100000;

void check_render_sizes(const RenderJob& job) {
  if (job.orbit_frames > kMaxOrbitFrames)
    throw Error("--orbit " + std::to_string(job.orbit_frames) + " frames: at most " + std::to_string(kMaxOrbitFrames), 2);
  const uint64_t pixels = uint64_t(job.scene.camera.width) * job.scene.camera.height;
  const uint64_t frame_bytes = pixels * (4 * sizeof(float) + sizeof(double));  // RGBA + depth
  const uint64_t memory = available_memory_bytes();
  if (frame_bytes > memory)
    throw Error("image " + std::to_string(job.scene.camera.width) + "x" + std::to_string(job.scene.camera.height) +
                    " needs " + human_bytes(frame_bytes) + " of frame buffers but " + human_bytes(memory) +
                    " of memory is available; choose a smaller --size",
                2);
  // Worst-case PNG (8-bit RGBA, no compression gain, a filter byte per row) and the float PFM.
  if (!job.depth_path.empty())
    require_disk_space(job.depth_path, pixels * 4 + 64, "the PFM depth image", "choose a smaller --size or write elsewhere");
  if (!job.png_path.empty())
    require_disk_space(job.png_path, pixels * 4 + uint64_t(job.scene.camera.height) * 6 + 4096, "the PNG image",
                       "choose a smaller --size or write elsewhere");
}
}  // namespace

nlohmann::json run_render_job(const RenderJob& job) {
  check_render_sizes(job);  // before the volume is opened
  RenderSession session(job.scene);
  for (const auto& w : session.warnings()) std::fprintf(stderr, "matryoshka: warning: %s\n", w.c_str());
  return run_render_job(session, job);
}

nlohmann::json run_render_job(RenderSession& session, const RenderJob& job, FrameResult* first_frame) {
  check_render_sizes(job);
  session.set_scene(job.scene);
  const size_t printed_warnings = session.warnings().size();
  session.prepare();
  std::vector<CameraSpec> views;
  if (job.orbit_frames == 0) {
    views.push_back(job.scene.camera);
  } else {
    views.reserve(job.orbit_frames);
    for (uint32_t k = 0; k < job.orbit_frames; ++k) {
      CameraSpec c = job.scene.camera;
      c.direction.reset();
      c.azimuth = job.scene.camera.azimuth + 360.0 * k / job.orbit_frames;
      views.push_back(c);
    }
  }
  nlohmann::json frames = nlohmann::json::array();
  std::vector<double> seconds;
  nlohmann::json camera_json;
  // A single frame asked for by the caller renders straight into its FrameResult (whose image
  // memory a session caller keeps from frame to frame, as the orbit below does).
  FrameResult local;
  FrameResult& f = first_frame && views.size() == 1 ? *first_frame : local;
  for (size_t k = 0; k < views.size(); ++k) {
    session.render(views[k], f);
    if (job.after_render) job.after_render(uint32_t(k), f);
    seconds.push_back(f.seconds);
    frames.push_back({{"azimuth", f.azimuth}, {"elevation", f.elevation}, {"seconds", f.seconds},
                      {"cells_visited", f.stats.cells_visited}, {"cells_culled", f.stats.cells_culled},
                      {"layers_skipped", f.stats.layers_skipped}, {"entries_skipped", f.stats.entries_skipped},
                      {"early_draws", f.stats.early_draws},
                      {"blocks_skipped", f.stats.blocks_skipped}, {"block_entries_skipped", f.stats.block_entries_skipped},
                      {"blocks_tested", f.stats.blocks_tested},
                      {"prefetched", f.stats.prefetched},
                      {"cells_no_pixel", f.stats.cells_no_pixel}, {"pixels_intersected", f.stats.pixels_intersected},
                      {"hits", f.stats.hits}, {"level", f.level}});
    if (k == 0) {
      camera_json = f.camera.to_json();
      if (!job.png_path.empty()) write_png(job.png_path, f.image, job.scene.background.data());
      if (!job.depth_path.empty()) write_pfm(job.depth_path, f.image.depth, f.image.width, f.image.height);
      if (first_frame && views.size() > 1) *first_frame = f;
    }
  }
  // Warnings raised while drawing (a level found corrupt) were not printed above.
  for (size_t w = printed_warnings; w < session.warnings().size(); ++w)
    std::fprintf(stderr, "matryoshka: warning: %s\n", session.warnings()[w].c_str());
  uint64_t active_total = 0;
  for (uint64_t a : session.active_cells()) active_total += a;
  const Volume& v = session.volume();
  uint64_t active_bytes = active_total * 8 * voxel_size(v.type());
  return {{"renderer", renderer_name(session.scene().renderer)},
          {"volume", session.scene().volume_path},
          {"tree", session.scene().tree_path},
          {"image", job.png_path},
          {"width", job.scene.camera.width},
          {"height", job.scene.camera.height},
          {"seconds_per_frame", median(seconds)},
          {"frames", frames},
          {"active_cells", active_total},
          {"active_cells_per_surface", session.active_cells()},
          {"query_seconds", session.query_seconds()},
          {"layer_seconds", session.layer_seconds()},
          {"layer_bytes", session.layer_bytes()},
          {"bytes_touched", v.bytes_touched()},
          {"bricks_touched", v.bricks_touched()},
          {"volume_bytes", v.file_size()},
          {"active_cell_voxel_bytes", active_bytes},
          {"camera", camera_json},
          {"lod", {{"mode", job.scene.lod.mode == LodMode::off ? "off" : job.scene.lod.mode == LodMode::fixed ? "fixed" : "auto"},
                   {"pixels", job.scene.lod.pixels}, {"levels", session.level_count()},
                   {"prepared_level", session.prepared_level()}}},
          {"warnings", session.warnings()}};
}

}  // namespace matryoshka
