// The unit that flows from extraction to rendering: one active cell, named by its lowest corner.
#pragma once
#include <cstdint>
#include <functional>
#include <span>

namespace matryoshka {

struct ActiveCell {
  uint32_t x, y, z;
  friend bool operator==(const ActiveCell&, const ActiveCell&) = default;
};

// Receives active cells in batches (a few thousand at a time) as the query finds them.
using ActiveCellSink = std::function<void(std::span<const ActiveCell>)>;
// The same from several threads at once; `slot` names the thread's share (see
// IntervalTree::query_per_thread).
using ActiveCellSlotSink = std::function<void(std::span<const ActiveCell>, uint32_t slot)>;

// An order-independent sum over a set of cells (each coordinate in its own bits), so deliveries
// in any order and from any number of threads can be compared.
inline uint64_t cell_checksum(std::span<const ActiveCell> cells) {
  uint64_t sum = 0;
  for (const ActiveCell& c : cells) sum += c.x ^ (uint64_t(c.y) << 21) ^ (uint64_t(c.z) << 42);
  return sum;
}

}  // namespace matryoshka
