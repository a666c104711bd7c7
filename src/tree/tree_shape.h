// The implicit binary search tree over codes 0..m-1: node p (1-based in-order position) holds
// centre code p - 1; a perfect tree of height h with positions past m left empty. Node level is
// ctz(p); children are p -/+ 2^(level-1). Nothing about the shape is stored in the file.
#pragma once
#include <algorithm>
#include <bit>
#include <cstdint>

namespace matryoshka {

struct TreeShape {
  uint32_t codes = 1;
  uint32_t root = 1;

  static TreeShape make(uint32_t code_count) {
    TreeShape s;
    s.codes = code_count;
    uint32_t r = 1;
    while ((uint64_t(r) << 1) - 1 < code_count) r <<= 1;
    s.root = r;
    return s;
  }
  static uint32_t level(uint32_t p) { return uint32_t(std::countr_zero(p)); }
  // The node an interval with codes [low, high] belongs to: the highest node whose centre it contains.
  static uint32_t node_of(uint32_t low, uint32_t high) {
    const uint32_t a = low + 1, b = high + 1;
    if (a == b) return a;
    const uint32_t k = 31u - uint32_t(std::countl_zero(a ^ b));
    if ((a & ((2u << k) - 1)) == 0) return a;
    return b & ~((1u << k) - 1);
  }
  // Codes an interval stored at node p can have: lower in [lowest_code(p), p-1], upper in [p-1, highest_code(p)].
  uint32_t lowest_code(uint32_t p) const {
    const uint32_t half = 1u << level(p);
    return p > half ? p - half : 0;
  }
  uint32_t highest_code(uint32_t p) const {
    const uint64_t top = uint64_t(p) + (1ull << level(p)) - 2;
    return uint32_t(std::min<uint64_t>(top, codes - 1));
  }
};

}  // namespace matryoshka
