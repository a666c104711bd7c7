// A histogram of a volume's voxel values over [value_min, value_max], read brick by brick from the
// mapped file. Large volumes are sampled: whole bricks spread evenly over the grid up to a byte
// budget, so a 4096^3 volume costs a bounded read, not 64 GB.
#pragma once
#include <cstdint>
#include <vector>

#include <nlohmann/json.hpp>

#include "volume/volume.h"

namespace matryoshka {

struct VolumeHistogram {
  double low = 0, high = 0;     // the range the bins cover (the header's value range)
  std::vector<uint64_t> counts;  // bin k holds values in [low + k w, low + (k+1) w), the last one closed
  uint64_t voxels = 0;           // voxels counted
  uint64_t bricks_read = 0, bricks_total = 0;
  bool sampled() const { return bricks_read < bricks_total; }
  nlohmann::json to_json() const;
};

// `bins` >= 1; reads every brick when their voxels fit `byte_budget`, else an even subset of them.
VolumeHistogram compute_histogram(const Volume& volume, uint32_t bins, uint64_t byte_budget = 256ull << 20);

}  // namespace matryoshka
