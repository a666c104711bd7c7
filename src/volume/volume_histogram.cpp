// Histogram of the voxels each brick owns (its apron belongs to the neighbour), sampled by brick.
#include "volume/volume_histogram.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "volume/voxel_type.h"

namespace matryoshka {

nlohmann::json VolumeHistogram::to_json() const {
  return {{"low", low}, {"high", high}, {"counts", counts}, {"voxels", voxels},
          {"bricks_read", bricks_read}, {"bricks_total", bricks_total}, {"sampled", sampled()}};
}

VolumeHistogram compute_histogram(const Volume& volume, uint32_t bins, uint64_t byte_budget) {
  if (bins == 0) throw Error("a histogram needs at least one bin", 2);
  VolumeHistogram h;
  h.low = volume.header().value_min;
  h.high = volume.header().value_max;
  h.counts.assign(bins, 0);
  const BrickGrid& grid = volume.grid();
  h.bricks_total = grid.brick_count();
  const uint64_t brick_bytes = uint64_t(grid.edge) * grid.edge * grid.edge * voxel_size(volume.type());
  const uint64_t wanted = std::max<uint64_t>(1, byte_budget / std::max<uint64_t>(1, brick_bytes));
  // Every stride-th brick in index order: an even spread over z, y and x.
  const double stride = h.bricks_total <= wanted ? 1.0 : double(h.bricks_total) / double(wanted);
  const double width = h.high > h.low ? (h.high - h.low) / bins : 1.0;
  dispatch_voxel_type(volume.type(), [&](auto zero) {
    using T = decltype(zero);
    for (double next = 0; next < double(h.bricks_total); next += stride) {
      const uint64_t index = uint64_t(next);
      const auto c = grid.coords(index);
      const BrickView view = volume.brick(index);
      uint32_t owned[3];
      for (int a = 0; a < 3; ++a)
        owned[a] = c[a] + 1 == grid.counts[a] ? view.extent[a] : std::min<uint32_t>(view.extent[a], grid.edge);
      const T* data = reinterpret_cast<const T*>(view.data);
      for (uint32_t z = 0; z < owned[2]; ++z)
        for (uint32_t y = 0; y < owned[1]; ++y) {
          const T* row = data + (uint64_t(z) * view.extent[1] + y) * view.extent[0];
          for (uint32_t x = 0; x < owned[0]; ++x) {
            const double v = double(row[x]);
            if (!(v >= h.low && v <= h.high)) continue;  // NaN, or outside the header's range
            const uint64_t bin = std::min<uint64_t>(bins - 1, uint64_t((v - h.low) / width));
            ++h.counts[bin];
          }
        }
      h.voxels += uint64_t(owned[0]) * owned[1] * owned[2];
      ++h.bricks_read;
    }
  });
  return h;
}

}  // namespace matryoshka
