// Error message formatting and overflow-checked arithmetic.
#include "core/error.h"

namespace matryoshka {

FormatError::FormatError(const std::string& file, const std::string& field, uint64_t offset,
                         const std::string& expected, const std::string& found)
    : Error(file + ": field '" + field + "' at byte " + std::to_string(offset) +
            ": expected " + expected + ", found " + found) {}

void fail(const std::string& file, const std::string& what) { throw Error(file + ": " + what); }

uint64_t checked_multiply(uint64_t a, uint64_t b, const char* what) {
  uint64_t product;
  if (__builtin_mul_overflow(a, b, &product))
    throw Error(std::string("size overflow computing ") + what);
  return product;
}

uint64_t checked_add(uint64_t a, uint64_t b, const char* what) {
  uint64_t sum;
  if (__builtin_add_overflow(a, b, &sum)) throw Error(std::string("size overflow computing ") + what);
  return sum;
}

}  // namespace matryoshka
