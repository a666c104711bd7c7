// Fuzz target: tree header + sections + node/bucket validation + queries against the fixed volume
// the seed trees were built from (generate noise --dims 9 8 7 --brick 4, deterministic).
#include <filesystem>

#include "core/error.h"
#include "fuzz_support.h"
#include "generate/procedural.h"
#include "tree/interval_tree.h"
#include "volume/volume.h"

using namespace matryoshka;

namespace {
const Volume& fixed_volume() {
  static const Volume* volume = [] {
    const std::string path = fuzz::scratch_directory() + "/tree-fuzz.vol";
    GenerateOptions g;
    g.field = Field::noise;
    g.dims = {9, 8, 7};
    g.brick_edge = 4;
    generate_volume(path, g);
    return new Volume(path);
  }();
  return *volume;
}
}  // namespace

extern "C" size_t LLVMFuzzerCustomMutator(uint8_t* data, size_t size, size_t max_size, unsigned int seed) {
  return fuzz::mutate_and_reseal(data, size, max_size, seed, fuzz::reseal_tree);
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const Volume& volume = fixed_volume();
  fuzz::MemoryFile file(data, size);
  try {
    IntervalTree tree(file.path());
    tree.check_volume(volume);
    uint64_t cells = 0;
    for (double iso : {volume.header().value_min, 0.5 * (volume.header().value_min + volume.header().value_max), 100.0,
                       volume.header().value_max}) {
      tree.query(volume, iso, [&](std::span<const ActiveCell> batch) { cells += batch.size(); });
    }
    tree.verify_all();
  } catch (const Error&) {
  }
  return 0;
}
