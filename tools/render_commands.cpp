// render, demo.
#include <cstdio>
#include <sstream>

#include "commands.h"
#include "core/error.h"
#include "core/parallel.h"
#include "demo/demo.h"
#include "render/render_session.h"

namespace matryoshka {

namespace {
std::vector<double> numbers(const std::string& text, size_t count, const char* flag) {
  std::vector<double> v;
  std::stringstream in(text);
  std::string part;
  while (std::getline(in, part, ',')) {
    try {
      v.push_back(std::stod(part));
    } catch (const std::exception&) {
      throw Error(std::string(flag) + " '" + text + "': expected numbers separated by commas", 2);
    }
  }
  if (v.size() != count) throw Error(std::string(flag) + " '" + text + "': expected " + std::to_string(count) + " numbers", 2);
  return v;
}
}  // namespace

void add_render_flags(CLI::App* sub, RenderFlags& f) {
  sub->add_option("volume", f.volume, "Volume file (or give --scene)");
  sub->add_option("--scene", f.scene, "Scene JSON: volume, tree, surfaces, camera, image, light, background");
  sub->add_option("--tree", f.tree, "Tree file (default: VOLUME with .tree)");
  sub->add_option("--iso", f.isos, "Isosurface ISOVALUE[:r,g,b,a] (repeatable)");
  sub->add_option("--view", f.view, "AZIMUTH,ELEVATION in degrees (0,0 looks along +x)");
  sub->add_option("--direction", f.direction, "View direction x,y,z (world space)");
  sub->add_option("--up", f.up, "Up vector x,y,z");
  sub->add_option("--zoom", f.zoom, "Magnification about the volume centre");
  sub->add_option("--size", f.size, "Image width and height");
  sub->add_option("--width", f.width, "Image width");
  sub->add_option("--height", f.height, "Image height");
  sub->add_option("--renderer", f.renderer, "matryoshka | reference | raycast");
  sub->add_option("--background", f.background, "r,g,b,a in [0,1]");
  sub->add_flag("--no-shading", f.no_shading, "Flat colours; no gradients computed");
  sub->add_flag("--no-layer-culling", f.no_layer_culling,
                "Traverse every layer and block even when the pixels under them are already opaque (for measuring)");
  sub->add_option("--method", f.method, "Intersection: exact (default) | marmitt | neubauer | linear | march");
  sub->add_option("--march-step", f.march_step, "Step of --method march, in cell widths (default 0.25)");
  sub->add_option("-o,--output", f.output, "PNG to write")->capture_default_str();
  sub->add_option("--depth", f.depth, "PFM of each pixel's first-hit ray parameter t");
  sub->add_option("--level", f.level, "Draw this level of detail (0 = full resolution; built by preprocess --levels)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--lod", f.lod,
                  "auto (default when levels exist): per frame the finest level whose cells span at least "
                  "--lod-pixels pixels | off: level 0");
  sub->add_option("--lod-pixels", f.lod_pixels,
                  "Smallest cell size, in pixels, --lod auto draws: cells smaller than this are left out for a "
                  "coarser level's (default 1)");
  sub->add_option("--orbit", f.orbit, "Render N frames around the volume and report time per frame");
  sub->add_option("--threads", f.threads, "Worker threads (0 = all cores)");
  sub->add_flag("--json", f.json, "Print the JSON report");
}

RenderJob render_job_from_flags(const RenderFlags& f) {
  RenderJob job;
  if (!f.scene.empty()) job.scene = load_scene(f.scene);
  if (!f.volume.empty()) job.scene.volume_path = f.volume;
  if (job.scene.volume_path.empty()) throw Error("render needs a VOLUME or --scene", 2);
  if (!f.tree.empty()) job.scene.tree_path = f.tree;
  if (!f.isos.empty()) {
    job.scene.surfaces.clear();
    for (const auto& iso : f.isos) job.scene.surfaces.push_back(parse_surface(iso));
    if (f.isos.size() > 1) {
      for (size_t i = 0; i < f.isos.size(); ++i)
        if (f.isos[i].find(':') == std::string::npos) job.scene.surfaces[i].color = palette_color(i);
    }
  }
  if (!f.view.empty()) {
    const auto v = numbers(f.view, 2, "--view");
    job.scene.camera.azimuth = v[0];
    job.scene.camera.elevation = v[1];
    job.scene.camera.direction.reset();
  }
  if (!f.direction.empty()) {
    const auto v = numbers(f.direction, 3, "--direction");
    job.scene.camera.direction = Vec3{v[0], v[1], v[2]};
  }
  if (!f.up.empty()) {
    const auto v = numbers(f.up, 3, "--up");
    job.scene.camera.up = Vec3{v[0], v[1], v[2]};
  }
  if (f.zoom != 0) job.scene.camera.zoom = f.zoom;
  if (f.size) job.scene.camera.width = job.scene.camera.height = f.size;
  if (f.width) job.scene.camera.width = f.width;
  if (f.height) job.scene.camera.height = f.height;
  if (!f.renderer.empty() && !parse_renderer(f.renderer, job.scene.renderer))
    throw Error("--renderer takes matryoshka, reference or raycast", 2);
  if (!f.background.empty()) {
    const auto v = numbers(f.background, 4, "--background");
    job.scene.background = {float(v[0]), float(v[1]), float(v[2]), float(v[3])};
  }
  if (f.no_shading) job.scene.shading.enabled = false;
  if (f.no_layer_culling) job.scene.layer_culling = false;
  if (!f.method.empty() && !parse_intersection_method(f.method, job.scene.method))
    throw Error("--method takes exact, marmitt, neubauer, linear or march", 2);
  if (f.march_step > 0) job.scene.march_step = f.march_step;
  if (!f.lod.empty() && !parse_lod_mode(f.lod, job.scene.lod.mode)) throw Error("--lod takes auto or off", 2);
  if (f.level >= 0) {
    if (!f.lod.empty()) throw Error("give --level K or --lod, not both", 2);
    job.scene.lod.mode = LodMode::fixed;
    job.scene.lod.level = uint32_t(f.level);
  }
  if (f.lod_pixels != 0) {
    if (!(f.lod_pixels > 0)) throw Error("--lod-pixels must be positive", 2);
    job.scene.lod.pixels = f.lod_pixels;
  }
  job.orbit_frames = f.orbit;
  job.png_path = f.output;
  job.depth_path = f.depth;
  return job;
}

void register_render_commands(CLI::App& app, CommandSet& commands) {
  {
    auto* sub = app.add_subcommand("render", "Raytrace isosurfaces of a volume to a PNG");
    auto args = std::make_shared<RenderFlags>();
    add_render_flags(sub, *args);
    commands.add(sub, [args] {
      ThreadLimit limit(args->threads);
      const RenderJob job = render_job_from_flags(*args);
      const nlohmann::json report = run_render_job(job);
      if (args->json) print_json(report);
      else
        std::fprintf(stderr, "wrote %s: %llu active cells, %.2f ms per frame\n", job.png_path.c_str(),
                     (unsigned long long)report["active_cells"].get<uint64_t>(), 1000 * report["seconds_per_frame"].get<double>());
      return 0;
    });
  }
  {
    auto* sub = app.add_subcommand("demo", "Generate a volume, build its tree and render it (the whole pipeline)");
    auto options = std::make_shared<DemoOptions>();
    auto json = std::make_shared<bool>(false);
    sub->add_option("--output", options->output_directory, "Directory for the demo's files")->capture_default_str();
    sub->add_option("--size", options->size, "Image side in pixels")->capture_default_str();
    sub->add_option("--volume-side", options->volume_side, "Voxels per side of the demo volume")->capture_default_str();
    sub->add_flag("--json", *json, "Print the JSON report");
    commands.add(sub, [options, json] {
      const nlohmann::json report = run_demo(*options);
      if (*json) print_json(report);
      std::printf("%s\n", report["image"].get<std::string>().c_str());
      return 0;
    });
  }
}

}  // namespace matryoshka
