// A per-thread front for Volume::brick(): keeps the last few brick views so that inner loops
// touching neighbouring cells pay for the brick lookup (and any decompression) once.
#pragma once
#include <array>
#include <cstdint>

#include "volume/volume.h"

namespace matryoshka {

class BrickAccessor {
 public:
  explicit BrickAccessor(const Volume& volume) : volume_(&volume) { keys_.fill(~0ull); }
  const Volume& volume() const { return *volume_; }

  const BrickView& get(uint64_t index) {
    const size_t slot = (index ^ (index >> 7)) & (kSlots - 1);
    if (keys_[slot] != index) {
      if (slot == size_t((last_index_ ^ (last_index_ >> 7)) & (kSlots - 1))) last_index_ = ~0ull;  // evicted
      views_[slot] = volume_->brick(index);
      keys_[slot] = index;
    }
    return views_[slot];
  }
  const BrickView& get(uint64_t bx, uint64_t by, uint64_t bz) { return get(volume_->grid().index(bx, by, bz)); }

  // The brick holding cell (x, y, z) — all eight corners are in it, thanks to the apron.
  // Consecutive cells mostly share a brick, so the last one is checked before the table.
  const BrickView& brick_of_cell(uint64_t x, uint64_t y, uint64_t z) {
    const BrickGrid& g = volume_->grid();
    const uint64_t index = g.index(g.brick_of(0, x), g.brick_of(1, y), g.brick_of(2, z));
    if (index == last_index_) return *last_view_;
    last_view_ = &get(index);
    last_index_ = index;
    return *last_view_;
  }

 private:
  static constexpr size_t kSlots = 256;
  const Volume* volume_;
  std::array<uint64_t, kSlots> keys_;
  std::array<BrickView, kSlots> views_;
  uint64_t last_index_ = ~0ull;  // brick_of_cell's last brick, whose view is *last_view_
  const BrickView* last_view_ = nullptr;
};

}  // namespace matryoshka
