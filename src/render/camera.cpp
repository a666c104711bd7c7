#include "render/camera.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace matryoshka {

Vec3 view_direction(double azimuth, double elevation) {
  const double a = azimuth * M_PI / 180.0, e = elevation * M_PI / 180.0;
  return {std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e)};
}

nlohmann::json Camera::to_json() const {
  auto v = [](Vec3 p) { return nlohmann::json::array({p.x, p.y, p.z}); };
  return {{"origin", v(origin)}, {"du", v(du)}, {"dv", v(dv)}, {"dir", v(dir)}, {"width", width},
          {"height", height}, {"coordinates", "voxel index"}};
}

Camera make_camera(const CameraSpec& spec, const Dims& dims, const std::array<double, 3>& spacing) {
  constexpr uint32_t kMaxSide = 32768;
  if (spec.width == 0 || spec.height == 0 || spec.width > kMaxSide || spec.height > kMaxSide)
    throw Error("image size " + std::to_string(spec.width) + "x" + std::to_string(spec.height) +
                    " is out of range (1..32768 per side)", 2);
  if (!(std::isfinite(spec.zoom) && spec.zoom > 0)) throw Error("zoom must be a positive number", 2);
  Vec3 d = spec.direction ? *spec.direction : view_direction(spec.azimuth, spec.elevation);
  if (!(std::isfinite(d.x) && std::isfinite(d.y) && std::isfinite(d.z)) || length(d) < 1e-12)
    throw Error("the view direction is degenerate (zero or not finite)", 2);
  d = normalize(d);
  Vec3 up = spec.up;
  if (!(length(up) > 1e-12) || length(cross(d, normalize(up))) < 1e-6) {
    up = std::fabs(d.z) < 0.9 ? Vec3{0, 0, 1} : Vec3{0, 1, 0};
  }
  const Vec3 right = normalize(cross(d, up));
  const Vec3 true_up = cross(right, d);
  const Vec3 extent{double(dims[0] - 1) * spacing[0], double(dims[1] - 1) * spacing[1], double(dims[2] - 1) * spacing[2]};
  const Vec3 centre = extent * 0.5;
  double half_r = 0, half_u = 0, radius = 0;
  for (int k = 0; k < 8; ++k) {
    const Vec3 corner{(k & 1) ? extent.x : 0, (k & 2) ? extent.y : 0, (k & 4) ? extent.z : 0};
    const Vec3 o = corner - centre;
    half_r = std::max(half_r, std::fabs(dot(o, right)));
    half_u = std::max(half_u, std::fabs(dot(o, true_up)));
    radius = std::max(radius, length(o));
  }
  half_r = std::max(half_r, 1e-9);
  half_u = std::max(half_u, 1e-9);
  // Pixel size so the box fits with a 3% margin, square pixels.
  const double pixel = std::max(2 * half_r / spec.width, 2 * half_u / spec.height) * 1.03 / spec.zoom;
  const Vec3 du_world = right * pixel, dv_world = true_up * -pixel;
  const Vec3 origin_world = centre - d * (radius + 1.0) - du_world * (spec.width * 0.5) - dv_world * (spec.height * 0.5);
  const Vec3 s{spacing[0], spacing[1], spacing[2]};
  Camera c;
  c.width = spec.width;
  c.height = spec.height;
  c.origin = divide(origin_world, s);
  c.du = divide(du_world, s);
  c.dv = divide(dv_world, s);
  c.dir = divide(d, s);
  c.world_dir = d;
  // Inverse of the column matrix [du dv dir] by cofactors.
  const Vec3 a = c.du, b = c.dv, t = c.dir;
  const double det = dot(a, cross(b, t));
  if (!(std::fabs(det) > 0)) throw Error("the camera basis is degenerate", 2);
  c.screen_x = cross(b, t) * (1.0 / det);
  c.screen_y = cross(t, a) * (1.0 / det);
  c.screen_t = cross(a, b) * (1.0 / det);
  // Volumes are validated (spacing limits in formats/volume.md), so this is the last defence: a
  // non-finite basis would reach the rasteriser's float-to-int conversions.
  auto finite = [](Vec3 v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); };
  if (!(finite(c.origin) && finite(c.du) && finite(c.dv) && finite(c.dir) && finite(c.screen_x) &&
        finite(c.screen_y) && finite(c.screen_t)))
    throw Error("the camera is not finite for this volume's dims and spacing", 2);
  return c;
}

}  // namespace matryoshka
