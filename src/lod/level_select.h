// Which level of detail a frame uses, and the camera that renders a level in level-0 terms.
#pragma once
#include <array>
#include <cstdint>

#include "render/camera.h"

namespace matryoshka {

// Pixels spanned by the longest edge of a level-0 cell (world size = index size * spacing).
double level0_cell_pixels(const Camera& level0_camera, const std::array<double, 3>& spacing);

// The finest of levels 0..level_count-1 whose cells span at least `min_pixels` pixels (a level-k
// cell spans 2^k level-0 cells): the cells a picture cannot show, those under `min_pixels`, are
// left out. Level 0 when its cells already span that much; the coarsest level when none does.
uint32_t choose_level(double level0_cell_pixels, uint32_t level_count, double min_pixels);

// The level-0 camera expressed in the index coordinates of a level with `scale` level-0 voxels
// per voxel: origin and axes divided by the scale, so every pixel's ray and its parameter t
// (hence the depth image) are the same points as at level 0.
Camera level_camera(const Camera& level0_camera, uint32_t scale);

}  // namespace matryoshka
