// The parallel-projection camera. All rays live in voxel-index coordinates: pixel (i, j) (i to the
// right, j downwards) has the ray origin + (i+0.5)*du + (j+0.5)*dv + t*dir, for any spacing.
#pragma once
#include <array>
#include <cstdint>
#include <optional>

#include <nlohmann/json.hpp>

#include "render/vec3.h"
#include "volume/volume_format.h"

namespace matryoshka {

struct CameraSpec {
  // View direction: from azimuth (about z, degrees) and elevation (from the x-y plane, degrees),
  // so (0, 0) looks along +x and (45, 35.26439) along the main diagonal; or given as a vector.
  double azimuth = 30, elevation = 25;
  std::optional<Vec3> direction;  // world-space, overrides azimuth/elevation
  Vec3 up{0, 0, 1};
  double zoom = 1;  // > 1 magnifies about the volume's centre
  uint32_t width = 512, height = 512;
};

struct Camera {
  Vec3 origin, du, dv, dir;  // voxel-index coordinates
  Vec3 world_dir;            // unit view direction in world space (for the headlight)
  uint32_t width = 0, height = 0;
  // Screen position (a, b) of index-space point p: p = origin + a du + b dv + t dir; pixel centres
  // are at a = i + 0.5, b = j + 0.5. Linear, so a cell's projection is a constant offset.
  Vec3 screen_x, screen_y, screen_t;  // rows of the inverse of [du dv dir]
  double screen_a(Vec3 p) const { return dot(screen_x, p - origin); }
  double screen_b(Vec3 p) const { return dot(screen_y, p - origin); }
  double depth(Vec3 p) const { return dot(screen_t, p - origin); }
  Vec3 ray_origin(uint32_t i, uint32_t j) const { return origin + du * (i + 0.5) + dv * (j + 0.5); }
  nlohmann::json to_json() const;
};

// Fits the volume's bounding box (world = index * spacing) into the image, then applies the zoom.
// Throws Error for a zero image, an absurd size or a degenerate view vector.
Camera make_camera(const CameraSpec& spec, const Dims& dims, const std::array<double, 3>& spacing);

Vec3 view_direction(double azimuth_degrees, double elevation_degrees);

}  // namespace matryoshka
