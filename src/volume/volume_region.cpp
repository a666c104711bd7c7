// Region reads: brick b on an axis owns voxels [b*E, (b+1)*E), the last brick also its top plane,
// so every voxel of the box comes from exactly one brick and no apron is read twice.
#include "volume/volume_region.h"

#include <tbb/parallel_for.h>

#include <cstring>
#include <vector>

#include "core/error.h"

namespace matryoshka {

namespace {
// Voxels brick b owns along `axis`: [first, last).
std::array<uint64_t, 2> owned_voxels(const BrickGrid& g, int axis, uint64_t b) {
  const uint64_t first = b << g.shift;
  const uint64_t last = b + 1 == g.counts[axis] ? g.dims[axis] : first + g.edge;
  return {first, last};
}
}  // namespace

void check_region(const Volume& volume, const VoxelBox& box) {
  static const char* axis_name[3] = {"x", "y", "z"};
  for (int a = 0; a < 3; ++a)
    if (box.begin[a] > box.end[a] || box.end[a] > volume.dims()[a])
      throw Error(volume.path() + ": region " + axis_name[a] + " [" + std::to_string(box.begin[a]) + ", " +
                      std::to_string(box.end[a]) + ") is not inside [0, " + std::to_string(volume.dims()[a]) + ")",
                  2);
}

std::vector<uint64_t> region_bricks(const Volume& volume, const VoxelBox& box) {
  check_region(volume, box);
  std::vector<uint64_t> bricks;
  if (box.voxels() == 0) return bricks;
  const BrickGrid& g = volume.grid();
  uint64_t lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = g.brick_of(a, box.begin[a]);
    hi[a] = g.brick_of(a, box.end[a] - 1);
  }
  for (uint64_t bz = lo[2]; bz <= hi[2]; ++bz)
    for (uint64_t by = lo[1]; by <= hi[1]; ++by)
      for (uint64_t bx = lo[0]; bx <= hi[0]; ++bx) bricks.push_back(g.index(bx, by, bz));
  return bricks;
}

void read_region(const Volume& volume, const VoxelBox& box, void* out) {
  const std::vector<uint64_t> bricks = region_bricks(volume, box);
  const BrickGrid& g = volume.grid();
  const uint64_t vs = voxel_size(volume.type());
  const uint64_t nx = box.end[0] - box.begin[0], ny = box.end[1] - box.begin[1];
  auto* dst = static_cast<uint8_t*>(out);
  for (uint64_t b : bricks) volume.prefetch_brick(b);  // one read-ahead hint per brick, not a fault per page
  tbb::parallel_for(size_t(0), bricks.size(), [&](size_t k) {
    const BrickView b = volume.brick(bricks[k]);
    const auto c = g.coords(bricks[k]);
    uint64_t lo[3], hi[3];
    for (int a = 0; a < 3; ++a) {
      const auto owned = owned_voxels(g, a, c[a]);
      lo[a] = std::max(owned[0], box.begin[a]);
      hi[a] = std::min(owned[1], box.end[a]);
    }
    const uint64_t row_bytes = (hi[0] - lo[0]) * vs;
    for (uint64_t z = lo[2]; z < hi[2]; ++z)
      for (uint64_t y = lo[1]; y < hi[1]; ++y) {
        const uint8_t* src =
            b.data + (((z - b.origin[2]) * b.extent[1] + (y - b.origin[1])) * b.extent[0] + (lo[0] - b.origin[0])) * vs;
        uint8_t* to = dst + (((z - box.begin[2]) * ny + (y - box.begin[1])) * nx + (lo[0] - box.begin[0])) * vs;
        std::memcpy(to, src, row_bytes);
      }
  });
}

}  // namespace matryoshka
