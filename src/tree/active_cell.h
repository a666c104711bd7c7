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

}  // namespace matryoshka
