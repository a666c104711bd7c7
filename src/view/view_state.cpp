// Strict parsing of view states: numbers must be finite and in range, sizes bounded, names known.
#include "view/view_state.h"

#include <cmath>

#include "core/error.h"

namespace matryoshka {
namespace {

[[noreturn]] void bad(const std::string& field, const std::string& expected) {
  throw Error("view state: '" + field + "' must be " + expected, 2);
}

double number(const nlohmann::json& j, const std::string& field, double lo, double hi) {
  if (!j.is_number()) bad(field, "a number");
  const double v = j.get<double>();
  if (!std::isfinite(v) || v < lo || v > hi) {
    char range[96];
    std::snprintf(range, sizeof range, "a finite number in [%g, %g]", lo, hi);
    bad(field, range);
  }
  return v;
}

uint32_t side(const nlohmann::json& j, const std::string& field, uint32_t max_side) {
  if (!j.is_number_integer() && !j.is_number_unsigned()) bad(field, "a whole number of pixels");
  const int64_t v = j.is_number_unsigned() && j.get<uint64_t>() > uint64_t(INT64_MAX) ? INT64_MAX : j.get<int64_t>();
  if (v < 1 || v > int64_t(max_side)) bad(field, "between 1 and " + std::to_string(max_side) + " pixels");
  return uint32_t(v);
}

Surface surface(const nlohmann::json& j, const std::string& field, double value_limit) {
  if (!j.is_object()) bad(field, "an object {isovalue, color, opacity}");
  Surface s;
  if (!j.contains("isovalue")) bad(field + ".isovalue", "present");
  s.isovalue = number(j["isovalue"], field + ".isovalue", -value_limit, value_limit);
  if (j.contains("color")) {
    const auto& c = j["color"];
    if (!c.is_array() || c.size() != 3) bad(field + ".color", "an array of 3 numbers in [0, 1]");
    for (int k = 0; k < 3; ++k) s.color[k] = float(number(c[k], field + ".color", 0, 1));
  }
  if (j.contains("opacity")) s.opacity = float(number(j["opacity"], field + ".opacity", 0, 1));
  return s;
}

}  // namespace

void apply_view_state(const nlohmann::json& j, ViewState& state, const ViewLimits& limits) {
  if (!j.is_object()) bad("state", "a JSON object");
  ViewState next = state;
  for (const auto& [key, value] : j.items()) {
    if (key == "azimuth") next.azimuth = number(value, key, -1e6, 1e6);
    else if (key == "elevation") next.elevation = number(value, key, -90, 90);
    else if (key == "zoom") next.zoom = number(value, key, 1e-3, 1e4);
    else if (key == "width") next.width = side(value, key, limits.max_side);
    else if (key == "height") next.height = side(value, key, limits.max_side);
    else if (key == "method") {
      if (!value.is_string() || !parse_intersection_method(value.get<std::string>(), next.method) ||
          next.method == IntersectionMethod::reference)
        bad(key, "exact, marmitt, neubauer, linear or march");
    } else if (key == "surfaces") {
      if (!value.is_array() || value.empty() || value.size() > limits.max_surfaces)
        bad(key, "an array of 1 to " + std::to_string(limits.max_surfaces) + " surfaces");
      next.surfaces.clear();
      for (size_t i = 0; i < value.size(); ++i)
        next.surfaces.push_back(surface(value[i], "surfaces[" + std::to_string(i) + "]", 1e300));
    }
    // Other keys (the page's own, e.g. "frame") are ignored: a state read back from
    // window.viewer.state() can be passed to set() as it is.
  }
  // Straight up or down is a degenerate view for the default up vector (z).
  if (std::abs(next.elevation) > 89.9) next.elevation = std::copysign(89.9, next.elevation);
  state = std::move(next);
}

void apply_view_state_text(const std::string& text, ViewState& state, const ViewLimits& limits) {
  if (text.size() > limits.max_message_bytes)
    throw Error("view state: " + std::to_string(text.size()) + " bytes is over the limit of " +
                std::to_string(limits.max_message_bytes), 2);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception&) {
    throw Error("view state: not valid JSON", 2);
  }
  apply_view_state(j, state, limits);
}

namespace {

ViewMessage parse_message(const nlohmann::json& m, const ViewState& current, const ViewLimits& limits, uint64_t& seq) {
  if (!m.is_object() || !m.contains("type") || !m.at("type").is_string())
    throw Error("message: expected {\"type\": \"state\", \"seq\": N, \"state\": {...}}", 2);
  if (m.contains("seq")) {
    if (!m.at("seq").is_number_unsigned() && !(m.at("seq").is_number_integer() && m.at("seq").get<int64_t>() >= 0))
      throw Error("message: 'seq' must be a whole number >= 0", 2);
    seq = m.at("seq").get<uint64_t>();
  }
  if (m.at("type") != "state") throw Error("message: unknown type (expected \"state\")", 2);
  if (!m.contains("state")) throw Error("message: 'state' is missing", 2);
  ViewMessage out;
  out.seq = seq;
  out.state = current;  // apply_view_state leaves it as it was when it throws
  apply_view_state(m.at("state"), out.state, limits);
  out.interactive = m.contains("interactive") && m.at("interactive").is_boolean() && m.at("interactive").get<bool>();
  return out;
}

}  // namespace

ViewMessage parse_view_message(const std::string& text, const ViewState& current, const ViewLimits& limits,
                               uint64_t& seq) {
  seq = 0;
  if (text.size() > limits.max_message_bytes)
    throw Error("message refused: text JSON of at most " + std::to_string(limits.max_message_bytes) + " bytes expected", 2);
  try {
    return parse_message(nlohmann::json::parse(text), current, limits, seq);
  } catch (const nlohmann::json::exception&) {
    throw Error("message: not valid JSON", 2);
  }
}

nlohmann::json view_state_to_json(const ViewState& s) {
  nlohmann::json surfaces = nlohmann::json::array();
  for (const Surface& x : s.surfaces)
    surfaces.push_back({{"isovalue", x.isovalue}, {"color", {x.color[0], x.color[1], x.color[2]}}, {"opacity", x.opacity}});
  return {{"azimuth", s.azimuth}, {"elevation", s.elevation}, {"zoom", s.zoom},
          {"width", s.width},     {"height", s.height},       {"method", intersection_method_name(s.method)},
          {"surfaces", surfaces}};
}

Scene scene_for_view(const Scene& base, const ViewState& state) {
  Scene scene = base;
  scene.camera.azimuth = state.azimuth;
  scene.camera.elevation = state.elevation;
  scene.camera.direction.reset();
  scene.camera.zoom = state.zoom;
  scene.camera.width = state.width;
  scene.camera.height = state.height;
  scene.method = state.method;
  if (!state.surfaces.empty()) scene.surfaces = state.surfaces;
  return scene;
}

}  // namespace matryoshka
