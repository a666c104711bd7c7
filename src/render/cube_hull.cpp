// Andrew's monotone chain over the 8 projected cube corners, bounded for any input.
#include "render/cube_hull.h"

#include <algorithm>
#include <cmath>

namespace matryoshka {

CubeHull project_unit_cube(const Camera& camera) {
  struct P {
    double a, b;
  };
  P p[8];
  bool finite = true;
  for (int k = 0; k < 8; ++k) {
    const Vec3 offset{double(k & 1), double((k >> 1) & 1), double(k >> 2)};
    p[k] = {dot(camera.screen_x, offset), dot(camera.screen_y, offset)};
    finite = finite && std::isfinite(p[k].a) && std::isfinite(p[k].b);
  }
  CubeHull hull;
  // NaN would break the sort's strict weak order and every orientation test below.
  if (!finite) return hull;
  hull.min_a = hull.max_a = p[0].a;
  hull.min_b = hull.max_b = p[0].b;
  for (int i = 1; i < 8; ++i) {
    hull.min_a = std::min(hull.min_a, p[i].a);
    hull.max_a = std::max(hull.max_a, p[i].a);
    hull.min_b = std::min(hull.min_b, p[i].b);
    hull.max_b = std::max(hull.max_b, p[i].b);
  }
  std::sort(p, p + 8, [](const P& l, const P& r) { return l.a < r.a || (l.a == r.a && l.b < r.b); });
  auto cross = [](const P& o, const P& x, const P& y) { return (x.a - o.a) * (y.b - o.b) - (x.b - o.b) * (y.a - o.a); };
  // Each of the 15 loop iterations pushes one point, so 16 slots always suffice; an orientation
  // that overflows to NaN pops nothing and can make the chain that long.
  P h[16];
  int k = 0;
  for (int i = 0; i < 8; ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (int i = 6, t = k + 1; i >= 0; --i) {
    while (k >= t && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  const int n = std::max(1, k - 1);
  if (n > 8) {
    // Not a hull of 8 points: rounding went wrong. The bounding rectangle contains every corner.
    const double ra[4] = {hull.min_a, hull.max_a, hull.max_a, hull.min_a};
    const double rb[4] = {hull.min_b, hull.min_b, hull.max_b, hull.max_b};
    for (int i = 0; i < 4; ++i) {
      hull.a[i] = ra[i];
      hull.b[i] = rb[i];
    }
    hull.n = 4;
    return hull;
  }
  for (int i = 0; i < n; ++i) {
    hull.a[i] = h[i].a;
    hull.b[i] = h[i].b;
  }
  hull.n = n;
  return hull;
}

}  // namespace matryoshka
