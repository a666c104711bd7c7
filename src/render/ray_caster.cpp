// Per-pixel ray casting through the cell grid (Amanatides-Woo DDA), optionally skipping
// macrocells whose value range holds no isovalue. Uses the same CellShader as Matryoshka, so any
// image difference between the two comes from cell order alone.
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "render/renderers.h"
#include "tree/cell_range.h"

namespace matryoshka {

MacrocellGrid::MacrocellGrid(const Volume& volume, uint32_t size) : size_(size) {
  const Dims cells = volume.cell_dims();
  for (int a = 0; a < 3; ++a) counts_[a] = std::max<uint64_t>(1, (cells[a] + size - 1) / size);
  const uint64_t n = counts_[0] * counts_[1] * counts_[2];
  minimum_.assign(n, std::numeric_limits<double>::infinity());
  maximum_.assign(n, -std::numeric_limits<double>::infinity());
  dispatch_voxel_type(volume.type(), [&](auto tag) {
    using T = decltype(tag);
    BrickAccessor accessor(volume);
    for (uint64_t z = 0; z < cells[2]; ++z)
      for (uint64_t y = 0; y < cells[1]; ++y)
        for (uint64_t x = 0; x < cells[0]; ++x) {
          const BrickView& b = accessor.brick_of_cell(x, y, z);
          const CellRange<T> r = BrickCells<T>(b).cell(x - b.origin[0], y - b.origin[1], z - b.origin[2]);
          const uint64_t i = ((z / size) * counts_[1] + (y / size)) * counts_[0] + x / size;
          minimum_[i] = std::min(minimum_[i], double(r.min));
          maximum_[i] = std::max(maximum_[i], double(r.max));
        }
  });
}

namespace {

// Walks integer cells of a box [lo, hi) (in cell units, per axis) along the ray from t_start.
struct Walker {
  int64_t cell[3];
  int64_t step[3];
  double t_next[3], t_delta[3];
};

bool start_walk(Vec3 o, Vec3 d, double t, const int64_t lo[3], const int64_t hi[3], Walker& w) {
  const Vec3 p = o + d * t;
  for (int a = 0; a < 3; ++a) {
    int64_t c = int64_t(std::floor(p[a]));
    c = std::clamp<int64_t>(c, lo[a], hi[a] - 1);
    w.cell[a] = c;
    if (d[a] > 0) {
      w.step[a] = 1;
      w.t_delta[a] = 1 / d[a];
      w.t_next[a] = (double(c + 1) - o[a]) / d[a];
    } else if (d[a] < 0) {
      w.step[a] = -1;
      w.t_delta[a] = -1 / d[a];
      w.t_next[a] = (double(c) - o[a]) / d[a];
    } else {
      w.step[a] = 0;
      w.t_delta[a] = std::numeric_limits<double>::infinity();
      w.t_next[a] = std::numeric_limits<double>::infinity();
    }
  }
  return true;
}

// Advances to the next cell; false when the walk leaves [lo, hi).
bool advance(Walker& w, const int64_t lo[3], const int64_t hi[3]) {
  int a = 0;
  if (w.t_next[1] < w.t_next[a]) a = 1;
  if (w.t_next[2] < w.t_next[a]) a = 2;
  w.cell[a] += w.step[a];
  w.t_next[a] += w.t_delta[a];
  return w.cell[a] >= lo[a] && w.cell[a] < hi[a];
}

bool ray_box(Vec3 o, Vec3 d, const double lo[3], const double hi[3], double& t0, double& t1) {
  t0 = -std::numeric_limits<double>::infinity();
  t1 = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (d[a] == 0) {
      if (o[a] < lo[a] || o[a] > hi[a]) return false;
      continue;
    }
    double ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return t0 <= t1;
}

}  // namespace

void render_raycast_frame(const Volume& volume, const MacrocellGrid* macrocells, const Camera& camera,
                          const Scene& scene, Image& image, FrameStats& stats) {
  reset_image(image, camera.width, camera.height);
  const Dims cells = volume.cell_dims();
  if (cells[0] == 0 || cells[1] == 0 || cells[2] == 0) {
    stats = {};
    return;
  }
  uint32_t all_surfaces = 0;
  for (size_t s = 0; s < scene.surfaces.size(); ++s) all_surfaces |= 1u << s;
  tbb::enumerable_thread_specific<FrameStats> local_stats;
  const double box_lo[3] = {0, 0, 0};
  const double box_hi[3] = {double(cells[0]), double(cells[1]), double(cells[2])};
  dispatch_voxel_type(volume.type(), [&](auto tag) {
    using T = decltype(tag);
    tbb::parallel_for(uint32_t(0), camera.height, [&](uint32_t j) {
      FrameStats& st = local_stats.local();
      CellShader<T> shader(volume, camera, scene);
      for (uint32_t i = 0; i < camera.width; ++i) {
        float* rgba = image.pixel(i, j);
        double* depth = image.depth.data() + uint64_t(j) * camera.width + i;
        const Vec3 o = camera.ray_origin(i, j);
        double t0, t1;
        if (!ray_box(o, camera.dir, box_lo, box_hi, t0, t1)) continue;
        auto cell_step = [&](int64_t x, int64_t y, int64_t z) {
          ++st.cells_visited;
          const uint32_t active = shader.load(uint32_t(x), uint32_t(y), uint32_t(z), all_surfaces);
          if (active) shader.shade_pixel(active, i, j, rgba, depth, st);
          return rgba[3] < scene.opaque_threshold;
        };
        const int64_t all_lo[3] = {0, 0, 0};
        const int64_t all_hi[3] = {int64_t(cells[0]), int64_t(cells[1]), int64_t(cells[2])};
        if (!macrocells) {
          Walker w;
          start_walk(o, camera.dir, t0, all_lo, all_hi, w);
          do {
            if (!cell_step(w.cell[0], w.cell[1], w.cell[2])) break;
          } while (advance(w, all_lo, all_hi));
          continue;
        }
        // Two levels: macrocells, then the cells of the non-empty ones.
        const int64_t size = macrocells->size();
        const auto& counts = macrocells->counts();
        const Vec3 od{o.x / size, o.y / size, o.z / size}, dd{camera.dir.x / size, camera.dir.y / size, camera.dir.z / size};
        const int64_t m_lo[3] = {0, 0, 0};
        const int64_t m_hi[3] = {int64_t(counts[0]), int64_t(counts[1]), int64_t(counts[2])};
        Walker mw;
        start_walk(od, dd, t0, m_lo, m_hi, mw);
        bool opaque = false;
        do {
          bool any = false;
          for (size_t s = 0; s < scene.surfaces.size() && !any; ++s)
            any = macrocells->spans(mw.cell[0], mw.cell[1], mw.cell[2], scene.surfaces[s].isovalue);
          if (!any) continue;
          int64_t lo[3], hi[3];
          double blo[3], bhi[3];
          for (int a = 0; a < 3; ++a) {
            lo[a] = mw.cell[a] * size;
            hi[a] = std::min<int64_t>(lo[a] + size, all_hi[a]);
            blo[a] = double(lo[a]);
            bhi[a] = double(hi[a]);
          }
          double m0, m1;
          if (!ray_box(o, camera.dir, blo, bhi, m0, m1)) continue;
          Walker w;
          start_walk(o, camera.dir, std::max(m0, t0), lo, hi, w);
          do {
            if (!cell_step(w.cell[0], w.cell[1], w.cell[2])) {
              opaque = true;
              break;
            }
          } while (advance(w, lo, hi));
        } while (!opaque && advance(mw, m_lo, m_hi));
      }
    });
  });
  FrameStats total;
  for (const FrameStats& s : local_stats) total.add(s);
  stats = total;
}

}  // namespace matryoshka
