// Little-endian loads and stores for on-disk structures (our formats are little-endian everywhere).
#pragma once
#include <cstdint>
#include <cstring>

namespace matryoshka {

template <typename T>
inline T load_le(const void* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));  // x86-64 and aarch64 Linux are little-endian; we build for those.
  return v;
}
template <typename T>
inline void store_le(void* p, T v) {
  std::memcpy(p, &v, sizeof(T));
}

// An unsigned integer of `bytes` (1..8) bytes, little-endian.
inline uint64_t load_uint(const uint8_t* p, unsigned bytes) {
  uint64_t v = 0;
  std::memcpy(&v, p, bytes);
  return v;
}
inline void store_uint(uint8_t* p, uint64_t v, unsigned bytes) { std::memcpy(p, &v, bytes); }

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "Matryoshka assumes a little-endian host");

}  // namespace matryoshka
