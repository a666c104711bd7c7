// Builds the levels of detail of a volume (formats/levels.md): each level from the next finer
// one, brick by brick in bounded memory, then each level's tree, then the manifest. Level 0 is
// read once; level k+1 reads level k (an eighth of the bytes).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lod/level_files.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {

struct PyramidOptions {
  uint32_t levels = 0;  // 1..kMaxLevels
  DownsampleRule rule = DownsampleRule::subsample;
  // Options of the level trees; levels with more cells than compact_above_cells get compact trees.
  TreeBuildOptions tree;
  uint64_t compact_above_cells = uint64_t(1) << 24;
  uint64_t memory_budget = 0;  // 0 = default_memory_budget(); output bricks held per batch: a quarter
  bool show_progress = true;
};

struct PyramidLevelReport {
  uint32_t level = 0;
  Dims dims{1, 1, 1};
  uint64_t volume_bytes = 0, tree_bytes = 0;
  double downsample_seconds = 0, tree_seconds = 0;
  std::string tree_variant;
};

struct PyramidReport {
  std::string manifest;
  DownsampleRule rule = DownsampleRule::subsample;
  std::vector<PyramidLevelReport> levels;
  uint64_t level0_bytes = 0;
  double seconds = 0;
  uint64_t peak_resident_bytes = 0, bytes_read = 0, storage_bytes_read = 0;
  nlohmann::json to_json() const;
};

// Dims of levels 1..count of a volume; throws Error (exit 2) when a level would not be smaller.
std::vector<Dims> pyramid_dims(const Dims& level0, uint32_t count);

// Writes the level below `finer` to `output` (same type, brick edge and encoding; twice the
// spacing). Holds at most `memory_budget` / 4 bytes (and 4096) of output bricks; byte-identical output for
// any budget and thread count.
void downsample_volume(const Volume& finer, const std::string& output, DownsampleRule rule, uint64_t memory_budget,
                       bool show_progress = false);

// Levels 1..options.levels of `level0`, their trees and the manifest (written last; an old one
// is removed first, so an interrupted build leaves no manifest that lists half-built levels).
PyramidReport build_pyramid(const Volume& level0, const PyramidOptions& options);

}  // namespace matryoshka
