// Fuzz target: volume header + brick table + every brick decoded (raw and zstd), voxel reads.
#include <cmath>

#include "core/error.h"
#include "fuzz_support.h"
#include "volume/volume.h"

using namespace matryoshka;

extern "C" size_t LLVMFuzzerCustomMutator(uint8_t* data, size_t size, size_t max_size, unsigned int seed) {
  return fuzz::mutate_and_reseal(data, size, max_size, seed, fuzz::reseal_volume);
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::MemoryFile file(data, size);
  try {
    Volume volume(file.path());
    const uint64_t bricks = volume.grid().brick_count();
    double sum = 0;
    for (uint64_t b = 0; b < bricks && b < 4096; ++b) {
      const BrickView view = volume.brick(b);
      const uint64_t n = uint64_t(view.extent[0]) * view.extent[1] * view.extent[2];
      const uint64_t bytes = n * voxel_size(volume.type());
      for (uint64_t i = 0; i < bytes; i += 61) sum += view.data[i];  // touch the decoded brick
    }
    const Dims d = volume.dims();
    sum += volume.voxel(d[0] - 1, d[1] - 1, d[2] - 1) + volume.voxel(0, 0, 0);
    if (std::isnan(sum)) return 0;
  } catch (const Error&) {
  }
  return 0;
}
