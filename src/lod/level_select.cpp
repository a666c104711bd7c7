// Level choice by projected cell size; camera rescaling between levels.
#include "lod/level_select.h"

#include <algorithm>

namespace matryoshka {

double level0_cell_pixels(const Camera& c, const std::array<double, 3>& spacing) {
  const Vec3 s{spacing[0], spacing[1], spacing[2]};
  const double pixel_world = length(multiply(c.du, s));
  const double edge = std::max({spacing[0], spacing[1], spacing[2]});
  return pixel_world > 0 ? edge / pixel_world : 0;
}

uint32_t choose_level(double cell_pixels, uint32_t level_count, double min_pixels) {
  uint32_t k = 0;
  // A relative tolerance so that a cell of exactly min_pixels counts as large enough despite rounding.
  while (k + 1 < level_count && cell_pixels * double(uint64_t(1) << k) < min_pixels * (1 - 1e-9)) ++k;
  return k;
}

Camera level_camera(const Camera& c, uint32_t scale) {
  if (scale == 1) return c;
  const double f = 1.0 / double(scale);
  Camera l = c;
  l.origin = c.origin * f;
  l.du = c.du * f;
  l.dv = c.dv * f;
  l.dir = c.dir * f;
  l.screen_x = c.screen_x * double(scale);
  l.screen_y = c.screen_y * double(scale);
  l.screen_t = c.screen_t * double(scale);
  return l;
}

}  // namespace matryoshka
