// What a frame shows: isosurfaces with colour and opacity, shading, camera, image size, background.
// Read from a scene JSON file or assembled from command-line flags.
#pragma once
#include <array>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/camera.h"
#include "render/intersect.h"

namespace matryoshka {

struct Surface {
  double isovalue = 0;
  std::array<float, 3> color{0.9f, 0.75f, 0.55f};
  float opacity = 1;
};

struct Shading {
  bool enabled = true;  // off: flat colour, and no gradients are computed
  double ambient = 0.15, diffuse = 0.75, specular = 0.25, shininess = 40;
};

enum class RendererKind { matryoshka, reference, raycast };
bool parse_renderer(const std::string& name, RendererKind& out);
const char* renderer_name(RendererKind kind);

// Levels of detail (formats/levels.md): `automatic` picks per frame the finest level whose cells
// span at least `pixels` pixels (level 0 when the volume has no levels); `off` always draws
// level 0; `fixed` draws `level` (level 0, with a warning, when that level is not available).
enum class LodMode { automatic, off, fixed };
bool parse_lod_mode(const std::string& name, LodMode& out);  // "auto", "off"
struct LodSettings {
  LodMode mode = LodMode::automatic;
  uint32_t level = 0;  // for LodMode::fixed
  double pixels = 1;   // for LodMode::automatic
};

struct Scene {
  std::string volume_path, tree_path;
  std::vector<Surface> surfaces;
  CameraSpec camera;
  Shading shading;
  std::array<float, 4> background{0.08f, 0.08f, 0.1f, 1.0f};
  RendererKind renderer = RendererKind::matryoshka;
  IntersectionMethod method = IntersectionMethod::exact;
  double march_step = 0.25;  // for IntersectionMethod::march, in cell widths along the ray
  float opaque_threshold = 0.995f;
  // Skip a whole inner layer (and all inside it) once the pixels its box covers are opaque.
  bool layer_culling = true;
  LodSettings lod;
};

// The colour the CLI gives surface `index` of several when the user names none.
std::array<float, 3> palette_color(size_t index);
// Parses "56" or "56:r,g,b,a" (components in [0, 1]).
Surface parse_surface(const std::string& text);
// Reads a scene file (paths inside it are relative to the file); throws Error naming the field.
Scene load_scene(const std::string& path);
nlohmann::json scene_to_json(const Scene& scene);

}  // namespace matryoshka
