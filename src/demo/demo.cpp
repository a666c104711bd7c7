#include "demo/demo.h"

#include <cstdio>
#include <filesystem>

#include "generate/procedural.h"
#include "render/render_session.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {

nlohmann::json run_demo(const DemoOptions& options) {
  std::filesystem::create_directories(options.output_directory);
  const std::filesystem::path dir(options.output_directory);
  const std::string volume_path = (dir / "demo.vol").string(), tree_path = (dir / "demo.tree").string();
  const std::string png_path = (dir / "demo.png").string();
  std::fprintf(stderr, "demo: generating a %u^3 multi-scale noise volume -> %s\n", options.volume_side, volume_path.c_str());
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {options.volume_side, options.volume_side, options.volume_side};
  g.seed = 7;
  generate_volume(volume_path, g);
  Volume volume(volume_path);
  std::fprintf(stderr, "demo: preprocessing an ordered-grouping interval tree -> %s\n", tree_path.c_str());
  TreeBuildOptions o;
  o.variant = TreeVariant::ordered;
  const TreeBuildReport build = build_tree(volume, tree_path, o);
  RenderJob job;
  job.scene.volume_path = volume_path;
  job.scene.tree_path = tree_path;
  job.scene.surfaces = {Surface{45, {0.35f, 0.55f, 0.95f}, 0.25f}, Surface{85, {0.95f, 0.72f, 0.45f}, 1.0f}};
  job.scene.camera.azimuth = 35;
  job.scene.camera.elevation = 25;
  job.scene.camera.width = job.scene.camera.height = options.size;
  job.png_path = png_path;
  std::fprintf(stderr, "demo: rendering isovalues 45 (translucent) and 85 at %ux%u\n", options.size, options.size);
  nlohmann::json report = run_render_job(job);
  report["build"] = build.to_json();
  std::fprintf(stderr, "demo: %llu active cells, %.1f ms per frame\n",
               (unsigned long long)report["active_cells"].get<uint64_t>(), 1000 * report["seconds_per_frame"].get<double>());
  return report;
}

}  // namespace matryoshka
