// Code construction. Float boundaries are quantiles of a strided voxel sample plus the exact
// volume min and max, so every cell's lower/upper code exists.
#include "tree/value_codes.h"

#include <algorithm>

#include "core/error.h"
#include "volume/volume.h"

namespace matryoshka {

ValueCodes ValueCodes::integer(int64_t offset, uint32_t count) {
  ValueCodes c;
  c.exact_ = true;
  c.offset_ = offset;
  c.count_ = count;
  return c;
}

ValueCodes ValueCodes::from_boundaries(std::vector<double> boundaries) {
  ValueCodes c;
  c.exact_ = false;
  c.count_ = uint32_t(boundaries.size());
  c.boundaries_ = std::move(boundaries);
  return c;
}

uint32_t ValueCodes::lower_boundary(double v) const {
  const auto it = std::upper_bound(boundaries_.begin(), boundaries_.end(), v);
  return uint32_t(std::max<std::ptrdiff_t>(0, (it - boundaries_.begin()) - 1));
}

uint32_t ValueCodes::upper_boundary(double v) const {
  const auto it = std::lower_bound(boundaries_.begin(), boundaries_.end(), v);
  return uint32_t(std::min<std::ptrdiff_t>(it - boundaries_.begin(), std::ptrdiff_t(count_) - 1));
}

ValueCodes ValueCodes::for_volume(const Volume& volume, uint32_t max_codes) {
  const VolumeHeader& h = volume.header();
  if (!is_float_type(h.type)) {
    const int64_t lo = int64_t(h.value_min), hi = int64_t(h.value_max);
    return integer(lo, uint32_t(hi - lo + 1));
  }
  // Sample about 2^22 voxels, one brick at a time, at a stride through each brick.
  const uint64_t voxels = volume.voxel_count();
  const uint64_t stride = std::max<uint64_t>(1, voxels / (1ull << 22));
  std::vector<double> sample;
  sample.reserve(std::min<uint64_t>(voxels, (1ull << 22) + volume.grid().brick_count()) + 2);
  const uint32_t vs = voxel_size(h.type);
  for (uint64_t b = 0; b < volume.grid().brick_count(); ++b) {
    if (!volume.brick_readable(b)) continue;  // a distributed block samples its own bricks
    const BrickView view = volume.brick(b);
    const uint64_t n = uint64_t(view.extent[0]) * view.extent[1] * view.extent[2];
    dispatch_voxel_type(h.type, [&](auto tag) {
      using T = decltype(tag);
      const T* v = reinterpret_cast<const T*>(view.data);
      for (uint64_t i = (b * 7919) % stride; i < n; i += stride) sample.push_back(double(v[i]));
    });
    (void)vs;
  }
  sample.push_back(h.value_min);
  sample.push_back(h.value_max);
  std::sort(sample.begin(), sample.end());
  sample.erase(std::unique(sample.begin(), sample.end()), sample.end());
  // Fewer codes for small volumes keep the code table small against the tree.
  const uint64_t wanted = std::clamp<uint64_t>(volume.cell_count() / 64, 2, max_codes);
  std::vector<double> boundaries;
  if (sample.size() <= wanted) {
    boundaries = sample;
  } else {
    boundaries.reserve(wanted);
    for (uint64_t i = 0; i < wanted; ++i)
      boundaries.push_back(sample[(i * (sample.size() - 1)) / (wanted - 1)]);
    boundaries.erase(std::unique(boundaries.begin(), boundaries.end()), boundaries.end());
  }
  if (boundaries.front() != h.value_min || boundaries.back() != h.value_max)
    throw Error(volume.path() + ": internal: code boundaries miss the value range");
  return from_boundaries(std::move(boundaries));
}

}  // namespace matryoshka
