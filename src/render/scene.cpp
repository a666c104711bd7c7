#include "render/scene.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.h"

namespace matryoshka {

bool parse_renderer(const std::string& name, RendererKind& out) {
  if (name == "matryoshka") out = RendererKind::matryoshka;
  else if (name == "reference") out = RendererKind::reference;
  else if (name == "raycast") out = RendererKind::raycast;
  else return false;
  return true;
}

const char* renderer_name(RendererKind kind) {
  switch (kind) {
    case RendererKind::matryoshka: return "matryoshka";
    case RendererKind::reference: return "reference";
    case RendererKind::raycast: return "raycast";
  }
  return "?";
}

namespace {
// Distinct default colours so several surfaces are told apart without a scene file.
const std::array<float, 3> kPalette[] = {{0.92f, 0.78f, 0.58f}, {0.85f, 0.25f, 0.2f}, {0.3f, 0.55f, 0.9f},
                                         {0.4f, 0.8f, 0.4f},    {0.9f, 0.85f, 0.3f}, {0.7f, 0.4f, 0.85f}};
}

std::array<float, 3> palette_color(size_t index) {
  static const std::array<float, 3> palette[] = {{0.92f, 0.78f, 0.58f}, {0.85f, 0.25f, 0.2f}, {0.3f, 0.55f, 0.9f},
                                                  {0.4f, 0.8f, 0.4f},   {0.9f, 0.85f, 0.3f},  {0.7f, 0.4f, 0.85f}};
  return palette[index % 6];
}

Surface parse_surface(const std::string& text) {
  Surface s;
  const auto colon = text.find(':');
  try {
    size_t used = 0;
    const std::string value = text.substr(0, colon);
    s.isovalue = std::stod(value, &used);
    if (used != value.size()) throw std::invalid_argument(value);
  } catch (const std::exception&) {
    throw Error("--iso '" + text + "': expected ISOVALUE or ISOVALUE:r,g,b,a", 2);
  }
  if (colon != std::string::npos) {
    std::stringstream in(text.substr(colon + 1));
    std::vector<float> v;
    std::string part;
    while (std::getline(in, part, ',')) {
      try {
        v.push_back(std::stof(part));
      } catch (const std::exception&) {
        throw Error("--iso '" + text + "': colour components must be numbers", 2);
      }
    }
    if (v.size() != 3 && v.size() != 4) throw Error("--iso '" + text + "': expected r,g,b or r,g,b,a", 2);
    for (float c : v)
      if (!(c >= 0 && c <= 1)) throw Error("--iso '" + text + "': colour components must be in [0, 1]", 2);
    s.color = {v[0], v[1], v[2]};
    if (v.size() == 4) s.opacity = v[3];
  }
  return s;
}

Scene load_scene(const std::string& path) {
  std::ifstream in(path);
  if (!in) fail(path, "cannot open scene file");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const std::exception& e) {
    fail(path, std::string("not valid JSON: ") + e.what());
  }
  Scene s;
  const auto base = std::filesystem::path(path).parent_path();
  auto resolve = [&](const std::string& p) {
    const std::filesystem::path q(p);
    return q.is_absolute() ? p : (base / q).string();
  };
  try {
    if (!j.contains("volume")) fail(path, "field 'volume' is missing");
    s.volume_path = resolve(j.at("volume").get<std::string>());
    if (j.contains("tree")) s.tree_path = resolve(j.at("tree").get<std::string>());
    if (!j.contains("surfaces") || !j["surfaces"].is_array() || j["surfaces"].empty())
      fail(path, "field 'surfaces' must be a non-empty array of {isovalue, color, opacity}");
    int index = 0;
    for (const auto& e : j["surfaces"]) {
      Surface surface;
      if (!e.contains("isovalue")) fail(path, "surfaces[" + std::to_string(index) + "].isovalue is missing");
      surface.isovalue = e["isovalue"].get<double>();
      surface.color = kPalette[index % 6];
      if (e.contains("color")) {
        const auto c = e["color"].get<std::vector<float>>();
        if (c.size() < 3) fail(path, "surfaces[" + std::to_string(index) + "].color needs 3 components");
        surface.color = {c[0], c[1], c[2]};
        if (c.size() > 3) surface.opacity = c[3];
      }
      if (e.contains("opacity")) surface.opacity = e["opacity"].get<float>();
      if (!(surface.opacity >= 0 && surface.opacity <= 1))
        fail(path, "surfaces[" + std::to_string(index) + "].opacity must be in [0, 1]");
      s.surfaces.push_back(surface);
      ++index;
    }
    if (j.contains("camera")) {
      const auto& c = j["camera"];
      if (c.contains("azimuth")) s.camera.azimuth = c["azimuth"].get<double>();
      if (c.contains("elevation")) s.camera.elevation = c["elevation"].get<double>();
      if (c.contains("direction")) {
        const auto d = c["direction"].get<std::vector<double>>();
        if (d.size() != 3) fail(path, "camera.direction needs 3 components");
        s.camera.direction = Vec3{d[0], d[1], d[2]};
      }
      if (c.contains("up")) {
        const auto u = c["up"].get<std::vector<double>>();
        if (u.size() != 3) fail(path, "camera.up needs 3 components");
        s.camera.up = Vec3{u[0], u[1], u[2]};
      }
      if (c.contains("zoom")) s.camera.zoom = c["zoom"].get<double>();
    }
    if (j.contains("image")) {
      const auto& i = j["image"];
      if (i.contains("width")) s.camera.width = i["width"].get<uint32_t>();
      if (i.contains("height")) s.camera.height = i["height"].get<uint32_t>();
    }
    if (j.contains("size")) s.camera.width = s.camera.height = j["size"].get<uint32_t>();
    if (j.contains("background")) {
      const auto b = j["background"].get<std::vector<float>>();
      if (b.size() != 3 && b.size() != 4) fail(path, "background needs 3 or 4 components");
      s.background = {b[0], b[1], b[2], b.size() == 4 ? b[3] : 1.0f};
    }
    if (j.contains("light")) {
      const auto& l = j["light"];
      if (l.contains("ambient")) s.shading.ambient = l["ambient"].get<double>();
      if (l.contains("diffuse")) s.shading.diffuse = l["diffuse"].get<double>();
      if (l.contains("specular")) s.shading.specular = l["specular"].get<double>();
      if (l.contains("shininess")) s.shading.shininess = l["shininess"].get<double>();
      if (l.contains("enabled")) s.shading.enabled = l["enabled"].get<bool>();
    }
    if (j.contains("method") && !parse_intersection_method(j["method"].get<std::string>(), s.method))
      fail(path, "method must be exact, marmitt, neubauer, linear or march");
    if (j.contains("march_step")) s.march_step = j["march_step"].get<double>();
    if (j.contains("renderer") && !parse_renderer(j["renderer"].get<std::string>(), s.renderer))
      fail(path, "renderer must be matryoshka, reference or raycast");
    if (j.contains("lod")) {
      const auto& l = j["lod"];
      if (l.contains("mode") && !parse_lod_mode(l["mode"].get<std::string>(), s.lod.mode))
        fail(path, "lod.mode must be auto or off");
      if (l.contains("pixels")) s.lod.pixels = l["pixels"].get<double>();
      if (!(std::isfinite(s.lod.pixels) && s.lod.pixels > 0)) fail(path, "lod.pixels must be a positive number");
      if (l.contains("level")) {
        s.lod.level = l["level"].get<uint32_t>();
        s.lod.mode = LodMode::fixed;
      }
    }
  } catch (const nlohmann::json::exception& e) {
    fail(path, std::string("a field has the wrong type: ") + e.what());
  }
  return s;
}

bool parse_lod_mode(const std::string& name, LodMode& out) {
  if (name == "auto") out = LodMode::automatic;
  else if (name == "off") out = LodMode::off;
  else return false;
  return true;
}

nlohmann::json scene_to_json(const Scene& s) {
  nlohmann::json surfaces = nlohmann::json::array();
  for (const Surface& x : s.surfaces)
    surfaces.push_back({{"isovalue", x.isovalue}, {"color", {x.color[0], x.color[1], x.color[2]}}, {"opacity", x.opacity}});
  return {{"volume", s.volume_path}, {"tree", s.tree_path}, {"surfaces", surfaces},
          {"renderer", renderer_name(s.renderer)}, {"image", {{"width", s.camera.width}, {"height", s.camera.height}}}};
}

}  // namespace matryoshka
