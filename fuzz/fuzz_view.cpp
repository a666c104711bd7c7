// Fuzz target: the viewer's WebSocket text messages and /frame.png state parameter
// (src/view/view_state.cpp), parsed as the server does, with what must hold of every accepted
// state: inside the limits, finite, and unchanged by a round trip through the page's JSON.
#include <cmath>

#include "core/error.h"
#include "view/view_state.h"

namespace {

bool within_limits(const matryoshka::ViewState& s, const matryoshka::ViewLimits& limits) {
  if (!std::isfinite(s.azimuth) || !std::isfinite(s.elevation) || !std::isfinite(s.zoom)) return false;
  if (std::abs(s.elevation) > 89.9 || s.zoom <= 0) return false;
  if (s.width < 1 || s.width > limits.max_side || s.height < 1 || s.height > limits.max_side) return false;
  if (s.surfaces.size() > limits.max_surfaces) return false;
  for (const auto& x : s.surfaces) {
    if (!std::isfinite(x.isovalue) || !(x.opacity >= 0 && x.opacity <= 1)) return false;
    for (float c : x.color)
      if (!(c >= 0 && c <= 1)) return false;
  }
  return true;
}

void check(const matryoshka::ViewState& s, const matryoshka::ViewLimits& limits) {
  if (!within_limits(s, limits)) __builtin_trap();
  // What the page reads back (window.viewer.state()) must be accepted as it is and mean the same.
  const nlohmann::json j = matryoshka::view_state_to_json(s);
  matryoshka::ViewState back;
  matryoshka::apply_view_state(j, back, limits);
  if (matryoshka::view_state_to_json(back) != j) __builtin_trap();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  matryoshka::ViewLimits limits;
  limits.max_side = 2048;
  limits.max_surfaces = 4;
  matryoshka::ViewState current;
  current.surfaces = {matryoshka::Surface{}};
  try {
    uint64_t seq = 0;
    const matryoshka::ViewMessage m = matryoshka::parse_view_message(text, current, limits, seq);
    if (m.seq != seq) __builtin_trap();
    check(m.state, limits);
  } catch (const matryoshka::Error& e) {
    if (e.exit_code() != 2) __builtin_trap();  // a refusal of the message, never anything else
  }
  try {
    matryoshka::ViewState s = current;
    matryoshka::apply_view_state_text(text, s, limits);
    check(s, limits);
  } catch (const matryoshka::Error& e) {
    if (e.exit_code() != 2) __builtin_trap();
  }
  return 0;
}
