// The baselines every tree is checked and timed against: a scan of the volume itself, and a scan
// of precomputed per-cell (min, max) arrays, both delivering the same cells as a query would.
#pragma once
#include <cstdint>
#include <vector>

#include "tree/active_cell.h"
#include "volume/volume.h"

namespace matryoshka {

// Reads every cell's 8 corners from the volume (brick by brick, in parallel when `threaded`);
// the cells of each brick are delivered in z, y, x order, bricks in file order.
uint64_t scan_volume_for_active_cells(const Volume& volume, double isovalue, const ActiveCellSink& sink);

// Per-cell min and max stored in the volume's type, x fastest over cell dims (2 values per cell:
// this is the memory the trees are there to avoid). Built once, scanned per isovalue.
class CellRangeTable {
 public:
  explicit CellRangeTable(const Volume& volume);
  uint64_t bytes() const { return minimum_.size() + maximum_.size(); }
  // Vectorisable scan: tests every cell, delivers active ones in x-fastest order.
  uint64_t scan(double isovalue, const ActiveCellSink& sink) const;
  uint64_t count(double isovalue) const;  // active cells without delivering them

 private:
  VoxelType type_;
  Dims cells_;
  std::vector<uint8_t> minimum_, maximum_;  // raw bytes of the typed arrays
};

}  // namespace matryoshka
