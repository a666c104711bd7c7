// `matryoshka bench lod`: the same views drawn at every level of detail, each level's time per
// frame and active cells against its error relative to level 0 (PSNR, pixels off by more than
// 2/255, silhouette mismatch, depth error in level-0 voxel widths), and the level --lod auto picks.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/image_io.h"
#include "render/scene.h"

namespace matryoshka {

struct LodBenchOptions {
  std::string volume, tree;       // tree: default VOLUME.tree (built, compact, when missing)
  std::vector<double> isovalues;  // one opaque surface per row group
  uint32_t size = 512;
  uint32_t views = 4;
  int repeats = 3;  // frames per view; the median is kept
  int threads = 0;
  double zoom = 1;
  double lod_pixels = 1;
  uint32_t build_levels = 0;  // build this many levels first when the volume has no levels file
  std::string plot;           // .png or .svg: error against time per frame
};

nlohmann::json run_lod_bench(const LodBenchOptions& options);

// Differences of a level's frame against level 0's frame of the same view.
struct FrameDifference {
  double psnr = 0;                     // dB over the 8-bit RGB as written to PNG (inf when equal)
  uint64_t pixels = 0;
  uint64_t pixels_over_2 = 0;          // some channel differs by more than 2/255
  uint64_t silhouette_mismatch = 0;    // hit in one frame and not the other
  uint64_t largest_missing_region = 0;  // largest 4-connected set of pixels hit at level 0 only
  std::vector<double> depth_errors;    // |dt| in level-0 voxel widths where both hit
};
FrameDifference compare_frames(const Image& level0, const Image& other, const float background[4],
                               double voxel_widths_per_t);

}  // namespace matryoshka
