// `matryoshka bench render`: the paper's Table 2 (opaque isosurfaces one at a time, time per frame
// over several generic views) and Table 3 (several surfaces with opacities in one frame), with
// the ray-casting baseline timed on the same frames in the same run.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/scene.h"

namespace matryoshka {

struct RenderBenchOptions {
  std::string volume, tree;            // tree: default VOLUME.tree, built (ordered) when missing
  std::vector<double> isovalues;       // Table 2
  std::vector<Surface> multi;          // Table 3 (empty: skipped)
  uint32_t size = 512;
  uint32_t views = 6;
  int repeats = 3;                     // frames per view; the median is kept
  int threads = 0;
  bool baseline = true;
  // The mesh peer (flying edges + Embree): compare.sh or its directory; "" looks in
  // ../shared/peers/embree. Skipped with a note when it is missing or cannot run.
  std::string peer;
  bool use_peer = true;
  uint32_t peer_views = 8;
  int peer_rounds = 3;                 // alternating runs of ours and the peer; the median ratio is kept
  std::string scratch_directory = "/tmp/matryoshka-bench";
};

nlohmann::json run_render_bench(const RenderBenchOptions& options);

// Views neither parallel nor perpendicular to any axis (the paper's worst case).
std::vector<CameraSpec> generic_views(uint32_t count, uint32_t size);

}  // namespace matryoshka
