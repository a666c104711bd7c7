// Per-brick active-cell weights for the k-d split: from the brick table alone ("ranges") or by
// counting the active cells of the bricks the table says can hold any ("active").
#include "distributed/balance.h"

#include <tbb/parallel_for.h>

#include <memory>

#include "core/progress.h"
#include "distributed/partition.h"
#include "tree/cell_range.h"
#include "volume/voxel_type.h"

namespace matryoshka {

bool parse_balance_mode(const std::string& name, BalanceMode& mode) {
  if (name == "cells") mode = BalanceMode::cells;
  else if (name == "active") mode = BalanceMode::active;
  else if (name == "ranges") mode = BalanceMode::ranges;
  else return false;
  return true;
}

const char* balance_mode_name(BalanceMode mode) {
  switch (mode) {
    case BalanceMode::cells: return "cells";
    case BalanceMode::active: return "active";
    case BalanceMode::ranges: return "ranges";
  }
  return "cells";
}

namespace {

uint32_t isovalues_in_range(const BrickEntry& e, const std::vector<double>& isovalues) {
  uint32_t n = 0;
  for (double q : isovalues) n += e.value_min <= q && q <= e.value_max;
  return n;
}

}  // namespace

std::vector<uint64_t> bricks_meeting(const Volume& volume, const std::vector<double>& isovalues) {
  std::vector<uint64_t> out;
  for (uint64_t b = 0; b < volume.grid().brick_count(); ++b)
    if (isovalues_in_range(volume.brick_entry(b), isovalues) > 0) out.push_back(b);
  return out;
}

std::vector<uint64_t> range_weights(const Volume& volume, const std::vector<double>& isovalues) {
  const BrickGrid& grid = volume.grid();
  std::vector<uint64_t> w(grid.brick_count(), 0);
  for (uint64_t b = 0; b < w.size(); ++b) {
    const auto c = grid.coords(b);
    w[b] = owned_cell_count(grid, c[0], c[1], c[2]) * isovalues_in_range(volume.brick_entry(b), isovalues);
  }
  return w;
}

std::vector<uint64_t> count_active_cells(const Volume& volume, std::span<const uint64_t> bricks, const std::vector<double>& isovalues,
                                         bool show_progress) {
  std::vector<uint64_t> counts(bricks.size(), 0);
  std::unique_ptr<Progress> progress;
  if (show_progress) progress = std::make_unique<Progress>("counting active cells", bricks.size());
  const Dims cells = volume.cell_dims();
  const uint32_t edge = volume.grid().edge;
  dispatch_voxel_type(volume.type(), [&](auto tag) {
    using T = decltype(tag);
    tbb::parallel_for(size_t(0), bricks.size(), [&](size_t i) {
      uint64_t n = 0;
      for_each_owned_cell<T>(volume.brick(bricks[i]), edge, cells, [&](uint64_t, uint64_t, uint64_t, CellRange<T> r) {
        for (double q : isovalues) n += double(r.min) <= q && q <= double(r.max);
      });
      counts[i] = n;
      if (progress) progress->advance();
    });
  });
  if (progress) progress->finish();
  return counts;
}

std::vector<uint64_t> active_weights(const Volume& volume, const std::vector<double>& isovalues) {
  std::vector<uint64_t> w(volume.grid().brick_count(), 0);
  const std::vector<uint64_t> bricks = bricks_meeting(volume, isovalues);
  const std::vector<uint64_t> counts = count_active_cells(volume, bricks, isovalues);
  for (size_t i = 0; i < bricks.size(); ++i) w[bricks[i]] = counts[i];
  return w;
}

}  // namespace matryoshka
