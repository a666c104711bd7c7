// Ghost files (formats/partition.md): the voxels next to a block that its rank needs for central
// differences but that lie in other ranks' bricks, sent by their owners at preprocess time.
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "distributed/partition.h"
#include "volume/volume.h"

namespace matryoshka {

// A ghost part's voxels, copied out of the owner's brick (x fastest over the part's extent).
std::vector<uint8_t> extract_ghost_part(const Volume& volume, const GhostPart& part);

// Writes block r's ghost file from its parts (in ghost_parts() order) and their voxels.
void write_ghost_file(const std::string& path, uint32_t block, const Volume& volume, const std::vector<GhostPart>& parts,
                      const std::vector<std::vector<uint8_t>>& voxels);

// Reads block r's ghost file, checks it against the partition and the volume (magic, sizes,
// checksums, exactly the parts ghost_parts() names) and returns the fence that confines `volume`
// to the block: its own bricks from the file, the ghost parts from memory (views indexed as the
// whole brick would be, BrickFence::ghosts).
std::shared_ptr<BrickFence> read_ghost_file(const std::string& path, uint32_t block, const Volume& volume,
                                            const Partition& partition);

}  // namespace matryoshka
