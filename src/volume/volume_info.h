// What `matryoshka info` reports about a volume file, as JSON.
#pragma once
#include <nlohmann/json.hpp>

#include "volume/volume.h"

namespace matryoshka {

// dims, type, spacing, origin, min, max, mean, bytes, voxels, bricks, brick_edge, encodings, ...
nlohmann::json describe_volume(const Volume& volume);

}  // namespace matryoshka
