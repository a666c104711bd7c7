// zlib's crc32 is vectorised on x86-64; we call it in chunks because its length is 32-bit.
#include "core/checksum.h"

#include <zlib.h>

namespace matryoshka {

uint32_t crc32(const void* data, size_t size, uint32_t seed) {
  const auto* p = static_cast<const Bytef*>(data);
  uLong crc = seed;
  while (size > 0) {
    const size_t chunk = size > (1u << 30) ? (1u << 30) : size;
    crc = ::crc32(crc, p, static_cast<uInt>(chunk));
    p += chunk;
    size -= chunk;
  }
  return static_cast<uint32_t>(crc);
}

}  // namespace matryoshka
