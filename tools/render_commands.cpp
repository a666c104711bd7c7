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

void register_render_commands(CLI::App& app, CommandSet& commands) {
  {
    auto* sub = app.add_subcommand("render", "Raytrace isosurfaces of a volume to a PNG");
    struct Args {
      std::string volume, scene, tree, output = "render.png", depth, view, direction, up, renderer, background, method;
      double march_step = 0;
      std::vector<std::string> isos;
      uint32_t size = 0, width = 0, height = 0, orbit = 0;
      double zoom = 0, lod_pixels = 0;
      int threads = 0, level = -1;
      std::string lod;
      bool json = false, no_shading = false, no_layer_culling = false;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("volume", args->volume, "Volume file (or give --scene)");
    sub->add_option("--scene", args->scene, "Scene JSON: volume, tree, surfaces, camera, image, light, background");
    sub->add_option("--tree", args->tree, "Tree file (default: VOLUME with .tree)");
    sub->add_option("--iso", args->isos, "Isosurface ISOVALUE[:r,g,b,a] (repeatable)");
    sub->add_option("--view", args->view, "AZIMUTH,ELEVATION in degrees (0,0 looks along +x)");
    sub->add_option("--direction", args->direction, "View direction x,y,z (world space)");
    sub->add_option("--up", args->up, "Up vector x,y,z");
    sub->add_option("--zoom", args->zoom, "Magnification about the volume centre");
    sub->add_option("--size", args->size, "Image width and height");
    sub->add_option("--width", args->width, "Image width");
    sub->add_option("--height", args->height, "Image height");
    sub->add_option("--renderer", args->renderer, "matryoshka | reference | raycast");
    sub->add_option("--background", args->background, "r,g,b,a in [0,1]");
    sub->add_flag("--no-shading", args->no_shading, "Flat colours; no gradients computed");
    sub->add_flag("--no-layer-culling", args->no_layer_culling,
                  "Traverse every layer even when the pixels under an inner layer are already opaque (for measuring)");
    sub->add_option("--method", args->method, "Intersection: exact (default) | marmitt | neubauer | linear | march");
    sub->add_option("--march-step", args->march_step, "Step of --method march, in cell widths (default 0.25)");
    sub->add_option("-o,--output", args->output, "PNG to write")->capture_default_str();
    sub->add_option("--depth", args->depth, "PFM of each pixel's first-hit ray parameter t");
    sub->add_option("--level", args->level, "Draw this level of detail (0 = full resolution; built by preprocess --levels)")
        ->check(CLI::NonNegativeNumber);
    sub->add_option("--lod", args->lod,
                    "auto (default when levels exist): per frame the coarsest level whose cells span at most "
                    "--lod-pixels pixels | off: level 0");
    sub->add_option("--lod-pixels", args->lod_pixels, "Largest cell size, in pixels, --lod auto accepts (default 1)");
    sub->add_option("--orbit", args->orbit, "Render N frames around the volume and report time per frame");
    sub->add_option("--threads", args->threads, "Worker threads (0 = all cores)");
    sub->add_flag("--json", args->json, "Print the JSON report");
    commands.add(sub, [args] {
      ThreadLimit limit(args->threads);
      RenderJob job;
      if (!args->scene.empty()) job.scene = load_scene(args->scene);
      if (!args->volume.empty()) job.scene.volume_path = args->volume;
      if (job.scene.volume_path.empty()) throw Error("render needs a VOLUME or --scene", 2);
      if (!args->tree.empty()) job.scene.tree_path = args->tree;
      if (!args->isos.empty()) {
        job.scene.surfaces.clear();
        for (const auto& iso : args->isos) job.scene.surfaces.push_back(parse_surface(iso));
        if (args->isos.size() > 1) {
          for (size_t i = 0; i < args->isos.size(); ++i)
            if (args->isos[i].find(':') == std::string::npos) job.scene.surfaces[i].color = palette_color(i);
        }
      }
      if (!args->view.empty()) {
        const auto v = numbers(args->view, 2, "--view");
        job.scene.camera.azimuth = v[0];
        job.scene.camera.elevation = v[1];
        job.scene.camera.direction.reset();
      }
      if (!args->direction.empty()) {
        const auto v = numbers(args->direction, 3, "--direction");
        job.scene.camera.direction = Vec3{v[0], v[1], v[2]};
      }
      if (!args->up.empty()) {
        const auto v = numbers(args->up, 3, "--up");
        job.scene.camera.up = Vec3{v[0], v[1], v[2]};
      }
      if (args->zoom != 0) job.scene.camera.zoom = args->zoom;
      if (args->size) job.scene.camera.width = job.scene.camera.height = args->size;
      if (args->width) job.scene.camera.width = args->width;
      if (args->height) job.scene.camera.height = args->height;
      if (!args->renderer.empty() && !parse_renderer(args->renderer, job.scene.renderer))
        throw Error("--renderer takes matryoshka, reference or raycast", 2);
      if (!args->background.empty()) {
        const auto v = numbers(args->background, 4, "--background");
        job.scene.background = {float(v[0]), float(v[1]), float(v[2]), float(v[3])};
      }
      if (args->no_shading) job.scene.shading.enabled = false;
      if (args->no_layer_culling) job.scene.layer_culling = false;
      if (!args->method.empty() && !parse_intersection_method(args->method, job.scene.method))
        throw Error("--method takes exact, marmitt, neubauer, linear or march", 2);
      if (args->march_step > 0) job.scene.march_step = args->march_step;
      if (!args->lod.empty() && !parse_lod_mode(args->lod, job.scene.lod.mode)) throw Error("--lod takes auto or off", 2);
      if (args->level >= 0) {
        if (!args->lod.empty()) throw Error("give --level K or --lod, not both", 2);
        job.scene.lod.mode = LodMode::fixed;
        job.scene.lod.level = uint32_t(args->level);
      }
      if (args->lod_pixels != 0) {
        if (!(args->lod_pixels > 0)) throw Error("--lod-pixels must be positive", 2);
        job.scene.lod.pixels = args->lod_pixels;
      }
      job.orbit_frames = args->orbit;
      job.png_path = args->output;
      job.depth_path = args->depth;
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
