// Reading a box of voxels out of a mapped volume into one contiguous buffer, touching only the
// bricks that hold the box (what Python's v[z0:z1, y0:y1, x0:x1] and other array front ends call).
#pragma once
#include <array>
#include <cstdint>

#include "volume/volume.h"

namespace matryoshka {

// A half-open voxel box [begin, end) per axis (x, y, z).
struct VoxelBox {
  std::array<uint64_t, 3> begin{0, 0, 0}, end{0, 0, 0};
  uint64_t voxels() const { return (end[0] - begin[0]) * (end[1] - begin[1]) * (end[2] - begin[2]); }
};

// Throws Error naming the volume when the box is empty-inverted (end < begin) or leaves the volume.
void check_region(const Volume& volume, const VoxelBox& box);

// Copies the box's voxels, in the volume's type, to `out` (x fastest, then y, then z; room for
// box.voxels() voxels). Each voxel is read from the one brick that owns it, so the bricks read are
// exactly those whose owned cells' voxels meet the box; bricks are read in parallel.
void read_region(const Volume& volume, const VoxelBox& box, void* out);

// The bricks read_region reads for `box`, in file order (for tests and for prefetching).
std::vector<uint64_t> region_bricks(const Volume& volume, const VoxelBox& box);

}  // namespace matryoshka
