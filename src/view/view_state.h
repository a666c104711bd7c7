// What a viewer shows: camera angles, zoom, image size, intersection method and surfaces. The page
// keeps it in its URL fragment and sends it (whole or in part) over the WebSocket; /frame.png takes
// it as a query parameter. Parsing is strict because every field comes from the network.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/scene.h"

namespace matryoshka {

struct ViewLimits {
  uint32_t max_side = 4096;          // image width and height
  size_t max_surfaces = 32;          // the layers' limit
  size_t max_message_bytes = 64 << 10;
};

struct ViewState {
  double azimuth = 30, elevation = 25, zoom = 1;
  uint32_t width = 512, height = 512;
  IntersectionMethod method = IntersectionMethod::exact;
  std::vector<Surface> surfaces;
};

// Applies the fields present in `j` to `state` (a partial update: absent fields keep their value).
// Throws Error (exit code 2) naming the field and what was expected; `state` is unchanged then.
void apply_view_state(const nlohmann::json& j, ViewState& state, const ViewLimits& limits = {});
// Parses JSON text as apply_view_state does, refusing text over the message limit first.
void apply_view_state_text(const std::string& text, ViewState& state, const ViewLimits& limits = {});

// One text message from the page over the WebSocket: {"type": "state", "seq": N, "state": {...},
// "interactive": true|false} with `state` a partial update of `current`. Throws Error (exit code
// 2) saying what is wrong; `seq` is set as soon as it is read, so a refusal can carry it.
struct ViewMessage {
  uint64_t seq = 0;
  ViewState state;           // `current` with the message's fields applied
  bool interactive = false;  // a drag in progress: the server may answer at a lower quality
};
ViewMessage parse_view_message(const std::string& text, const ViewState& current, const ViewLimits& limits,
                               uint64_t& seq);

// The state as the page and window.viewer.state() see it: {azimuth, elevation, zoom, width, height,
// method, surfaces: [{isovalue, color: [r,g,b], opacity}]}.
nlohmann::json view_state_to_json(const ViewState& state);

// `base` (volume, tree, light, background, renderer) with the state's camera, size, method, surfaces.
Scene scene_for_view(const Scene& base, const ViewState& state);

}  // namespace matryoshka
