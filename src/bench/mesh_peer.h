// The mesh peer that frame times are measured against: VTK flying edges + Embree ray tracing of
// the mesh, what OSPRay users run (../shared/peers/embree, outside this repository). This runs
// its compare.sh on a raw copy of the volume and reads the JSON line it prints; where the peer or
// its packages are missing, the result says why and benchmarks print that note instead.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/scene.h"

namespace matryoshka {

class Volume;

struct MeshPeerResult {
  bool available = false;
  std::string note;                 // why not, when unavailable
  double seconds_per_frame = 0;     // median over its passes of the views
  double first_frame_seconds = 0;
  double extract_seconds = 0;       // flying edges, median
  double bvh_seconds = 0;           // BVH build, median
  uint64_t triangles = 0;
  uint64_t bvh_bytes = 0;
  nlohmann::json report;            // everything compare.sh printed
};

// compare.sh under `hint` (a directory or the script), else under ../shared/peers/embree from
// the working directory; "" when there is none.
std::string find_mesh_peer(const std::string& hint);

// The peer's views, which ours must match to compare: orthographic at elevation 25 and azimuths
// 30 + 360 k / count, framed on the volume's box with a 3% margin (make_camera frames the same).
std::vector<CameraSpec> mesh_peer_views(uint32_t count, uint32_t size);

// Writes the volume as raw u8 (u8 volumes) or f32 (others) for the peer; returns the path. A
// cached copy newer than the volume is reused. Refuses volumes over `max_bytes` of raw data.
std::string write_raw_for_peer(const Volume& volume, const std::string& volume_path, const std::string& directory,
                               uint64_t max_bytes = uint64_t(2) << 30);

MeshPeerResult run_mesh_peer(const std::string& script, const std::string& raw, const Volume& volume, double isovalue,
                             uint32_t size, uint32_t views);

}  // namespace matryoshka
