// `matryoshka bench scale`: the whole pipeline at a size chosen against a memory cap. Every step
// (generate, preprocess, query, one render per isovalue) runs as a separate child process of the
// matryoshka binary inside a memory cgroup of `budget` bytes (heap and page cache together), and
// reports wall time, throughput, the cgroup's peak, the child's I/O and the disk its files take.
// Each render is repeated without a cap and the images compared byte for byte.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "volume/volume_format.h"

namespace matryoshka {

struct ScaleBenchOptions {
  Dims dims{256, 256, 256};
  uint64_t budget = 256ull << 20;  // the memory cap of every step, bytes
  // The preprocess step's --memory, as a fraction of the cap (the rest is page cache and slack).
  double tree_budget_fraction = 0.5;
  std::string tree = "compact";
  std::string encoding = "raw";        // generate --encoding: raw bricks (mapped in place) or zstd        // preprocess --tree: the index meant for volumes of this size
  std::string field = "noise";         // a procedural field (generate's names); u8 voxels
  uint64_t seed = 1;
  std::vector<double> isovalues;       // default: two values of the field (see scale_bench.cpp)
  uint32_t size = 512;                 // image side
  uint32_t views = 4;                  // orbit frames per isovalue
  int threads = 0;                     // passed to the children (0 = all cores)
  uint32_t levels = 0;                 // > 0: then build that many levels of detail (matryoshka pyramid) and render --lod auto
  std::string keep_directory;          // keep the files here; "" = a temporary directory, removed
  std::string executable;              // the matryoshka binary; "" = this process's (/proc/self/exe)
  bool print_table = true;
};

nlohmann::json run_scale_bench(const ScaleBenchOptions& options);

}  // namespace matryoshka
