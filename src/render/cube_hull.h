// The screen-space outline of a projected unit cell: the convex hull of its 8 projected corners,
// shared by every cell of a frame (a parallel projection moves it only by an offset).
#pragma once

#include "render/camera.h"

namespace matryoshka {

struct CubeHull {
  // Counter-clockwise hull vertices relative to the projection of the (0,0,0) corner. At most 8
  // (a hull of 8 points); n = 0 when the projection is not finite (nothing can be drawn).
  double a[8] = {}, b[8] = {};
  int n = 0;
  double min_a = 0, max_a = 0, min_b = 0, max_b = 0;
};

// Never writes outside the hull's arrays, whatever the camera holds (degenerate, collinear,
// overflowing or NaN screen vectors): rounding that would give a non-convex chain of more than 8
// points falls back to the bounding rectangle, which contains the true hull.
CubeHull project_unit_cube(const Camera& camera);

}  // namespace matryoshka
