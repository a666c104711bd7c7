// The levels of detail of a volume on disk (formats/levels.md): where the level files are, the
// levels manifest that ties them to level 0, and the checks that refuse missing, stale or
// corrupt levels.
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "tree/interval_tree.h"
#include "volume/volume.h"

namespace matryoshka {

// How a level's voxel is made from the finer level's voxels around it (formats/levels.md).
enum class DownsampleRule { subsample, average, max };
bool parse_downsample_rule(const std::string& name, DownsampleRule& out);
const char* downsample_rule_name(DownsampleRule rule);

constexpr uint32_t kLevelsFormatVersion = 1;
constexpr uint32_t kMaxLevels = 16;

// VOLUME with its extension replaced by ".levels".
std::string levels_manifest_path(const std::string& volume_path);
// VOLUME with its extension replaced by ".L<k>.vol" / ".L<k>.tree".
std::string level_volume_path(const std::string& volume_path, uint32_t level);
std::string level_tree_path(const std::string& volume_path, uint32_t level);
// Voxel dims of the level below `dims`: half the cells per axis, rounded up (one voxel stays one).
Dims coarser_dims(const Dims& dims);

struct LevelEntry {
  uint32_t level = 0;
  uint32_t scale = 1;  // level-0 voxel widths per voxel of this level: 2^level
  Dims dims{1, 1, 1};
  std::string volume_file, tree_file;  // as written in the manifest: relative to its directory
  uint64_t volume_fingerprint = 0;
  std::string tree_variant;
};

struct LevelsManifest {
  std::string volume_file;
  uint64_t volume_fingerprint = 0;
  Dims volume_dims{1, 1, 1};
  DownsampleRule rule = DownsampleRule::subsample;
  std::vector<LevelEntry> levels;  // levels 1..n in order
  nlohmann::json to_json() const;
};

// Parses and validates a manifest's fields; throws FormatError naming the field.
LevelsManifest parse_levels_manifest(const nlohmann::json& json, const std::string& path);
// Reads the manifest file; throws Error (missing) or FormatError (not JSON, bad field).
LevelsManifest read_levels_manifest(const std::string& path);

// One usable level above 0: its mapped volume and (for the Matryoshka renderer) tree.
struct OpenLevel {
  uint32_t level = 0, scale = 1;
  std::unique_ptr<Volume> volume;
  std::unique_ptr<IntervalTree> tree;
};

// The levels of a volume that pass every check. Levels from the first bad one up are dropped,
// with one warning saying which file, what is wrong and how to rebuild; no manifest means no
// levels and no warning.
struct LevelStack {
  std::string manifest_path;
  bool manifest_present = false;
  std::vector<OpenLevel> levels;  // levels[i].level == i + 1
  std::vector<std::string> warnings;
  uint32_t count() const { return uint32_t(levels.size()) + 1; }  // level 0 included
};
LevelStack open_levels(const Volume& level0, bool with_trees);

}  // namespace matryoshka
