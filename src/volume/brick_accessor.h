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
      if (slot == size_t((last_index_ ^ (last_index_ >> 7)) & (kSlots - 1))) forget_last();  // evicted
      views_[slot] = volume_->brick(index);
      keys_[slot] = index;
    }
    return views_[slot];
  }
  const BrickView& get(uint64_t bx, uint64_t by, uint64_t bz) { return get(volume_->grid().index(bx, by, bz)); }

  // The brick holding cell (x, y, z) — all eight corners are in it, thanks to the apron.
  // Consecutive cells mostly share a brick, so the last one's cell range is checked first (three
  // unsigned compares, no index arithmetic) before the table.
  const BrickView& brick_of_cell(uint64_t x, uint64_t y, uint64_t z) {
    if (x - last_low_[0] < last_width_[0] && y - last_low_[1] < last_width_[1] && z - last_low_[2] < last_width_[2])
      return *last_view_;
    return brick_of_cell_slow(x, y, z);
  }

 private:
  __attribute__((noinline)) const BrickView& brick_of_cell_slow(uint64_t x, uint64_t y, uint64_t z) {
    const BrickGrid& g = volume_->grid();
    const uint64_t b[3] = {g.brick_of(0, x), g.brick_of(1, y), g.brick_of(2, z)};
    const uint64_t index = g.index(b[0], b[1], b[2]);
    last_view_ = &get(index);
    last_index_ = index;
    // The cells whose brick this is: the brick's span, open-ended for the last brick of an axis
    // (brick_of clamps onto it; the width stops short of wrapping, so lower cells stay out).
    for (int a = 0; a < 3; ++a) {
      last_low_[a] = b[a] << g.shift;
      last_width_[a] = b[a] + 1 == g.counts[a] ? ~0ull - last_low_[a] : uint64_t(1) << g.shift;
    }
    return *last_view_;
  }
  void forget_last() {
    last_index_ = ~0ull;
    last_width_ = {0, 0, 0};
  }

  static constexpr size_t kSlots = 256;
  const Volume* volume_;
  std::array<uint64_t, kSlots> keys_;
  std::array<BrickView, kSlots> views_;
  uint64_t last_index_ = ~0ull;  // brick_of_cell's last brick, whose view is *last_view_
  const BrickView* last_view_ = nullptr;
  std::array<uint64_t, 3> last_low_{0, 0, 0}, last_width_{0, 0, 0};  // its cells: low <= c < low + width
};

}  // namespace matryoshka
