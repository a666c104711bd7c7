// Maps voxel values to a small ordered set of codes (at most 65536) over which the interval tree is
// built. Integer volumes use the values themselves (exact); float volumes use quantile boundaries
// B_0 < ... < B_{m-1}, so a code interval always contains the cell's value interval.
#pragma once
#include <cmath>
#include <cstdint>
#include <vector>

#include "volume/voxel_type.h"

namespace matryoshka {

class Volume;

class ValueCodes {
 public:
  ValueCodes() = default;
  // Integer codes: value = code + offset, for codes 0..count-1.
  static ValueCodes integer(int64_t offset, uint32_t count);
  // Boundary codes: value(code) = boundaries[code], strictly increasing.
  static ValueCodes from_boundaries(std::vector<double> boundaries);
  // Codes for a volume: integers from the header range, floats from a sample of voxel values.
  static ValueCodes for_volume(const Volume& volume, uint32_t max_codes = 65536);

  bool exact() const { return exact_; }
  uint32_t count() const { return count_; }
  int64_t offset() const { return offset_; }
  const std::vector<double>& boundaries() const { return boundaries_; }
  double value(uint32_t code) const { return exact_ ? double(int64_t(code) + offset_) : boundaries_[code]; }

  // Largest code whose value is <= v (v must be >= value(0)).
  uint32_t lower(double v) const {
    if (exact_) return uint32_t(int64_t(std::floor(v)) - offset_);
    return lower_boundary(v);
  }
  // Smallest code whose value is >= v (v must be <= value(count-1)).
  uint32_t upper(double v) const {
    if (exact_) return uint32_t(int64_t(std::ceil(v)) - offset_);
    return upper_boundary(v);
  }

 private:
  uint32_t lower_boundary(double v) const;
  uint32_t upper_boundary(double v) const;
  bool exact_ = true;
  int64_t offset_ = 0;
  uint32_t count_ = 1;
  std::vector<double> boundaries_;
};

}  // namespace matryoshka
