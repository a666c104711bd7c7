// Builds an interval tree file from a volume in bounded memory: a counting pass fixes every entry's
// final position, then scatter passes fill windows of the output that fit the budget. The output
// is byte-identical whatever the budget or thread count.
#pragma once
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "tree/tree_format.h"
#include "volume/volume.h"

namespace matryoshka {

struct TreeBuildOptions {
  TreeVariant variant = TreeVariant::ordered;
  uint64_t memory_budget = 0;  // 0 = default_memory_budget()
  int threads = 0;             // 0 = all cores
  uint32_t metacell_edge = 0;  // compact trees: cells per metacell edge (0 = kDefaultMetacellEdge)
  std::optional<double> range_low, range_high;  // keep only records active somewhere in [low, high]
  bool show_progress = true;
  // When not empty, one flag per brick index: only the cells of bricks flagged 1 are indexed (a
  // block of `matryoshka-mpi preprocess`; the other bricks are never read).
  std::vector<uint8_t> bricks;
};

struct TreeBuildReport {
  std::string output;
  TreeVariant variant = TreeVariant::normal;
  uint64_t cells = 0, records = 0, nodes = 0, buckets = 0;
  uint32_t metacell_edge = 0;  // compact trees
  uint64_t tree_bytes = 0;
  uint32_t scatter_passes = 0;
  uint32_t volume_passes = 0;  // reads of the whole volume (1 when the records were kept in memory)
  uint64_t memory_budget = 0;
  double seconds = 0;
  uint64_t peak_resident_bytes = 0;
  uint64_t bytes_read = 0, bytes_written = 0;
  uint64_t storage_bytes_read = 0;  // what reached the block device (0 when all was cached)
  nlohmann::json to_json() const;
};

TreeBuildReport build_tree(const Volume& volume, const std::string& output, const TreeBuildOptions& options);
// `matryoshka preprocess VOLUME -o OUTPUT`: opens the volume with its zstd brick cache counted
// against the budget (decompressed bricks are memory too), then builds.
TreeBuildReport build_tree_file(const std::string& volume_path, const std::string& output,
                                const TreeBuildOptions& options);

uint64_t default_memory_budget();  // a quarter of the memory available (RAM, or the cgroup's limit)

}  // namespace matryoshka
