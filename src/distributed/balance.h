// What the k-d split balances (formats/partition.md "balance"): cells, or per-brick estimates of
// the active cells of a set of isovalues, which is what a frame's work follows. No MPI here: the
// distributed preprocess deals the counting out to its ranks (mpi_render.cpp).
#pragma once
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "volume/volume.h"

namespace matryoshka {

enum class BalanceMode {
  cells,   // every cell weighs one (no isovalues needed)
  active,  // each brick weighs its active cells for the isovalues, counted from its voxels
  ranges,  // each brick weighs its cells times the isovalues its [min, max] (brick table) holds
};
bool parse_balance_mode(const std::string& name, BalanceMode& mode);
const char* balance_mode_name(BalanceMode mode);

// Bricks whose stored value range (the brick table's min and max, apron included) holds one of
// the isovalues, ascending: the only bricks that can own active cells. Reads no voxel.
std::vector<uint64_t> bricks_meeting(const Volume& volume, const std::vector<double>& isovalues);

// Per brick (index order): cells it owns times the isovalues its value range holds.
std::vector<uint64_t> range_weights(const Volume& volume, const std::vector<double>& isovalues);

// Active cells of each of `bricks` (in that order), summed over the isovalues: cells whose eight
// corners' min <= q <= max (tree/cell_range.h, the trees' own test). Reads those bricks, in parallel,
// with a progress meter on stderr when asked.
std::vector<uint64_t> count_active_cells(const Volume& volume, std::span<const uint64_t> bricks, const std::vector<double>& isovalues,
                                         bool show_progress = false);

// The whole per-brick active-cell weights in one process (the MPI preprocess splits this work).
std::vector<uint64_t> active_weights(const Volume& volume, const std::vector<double>& isovalues);

}  // namespace matryoshka
