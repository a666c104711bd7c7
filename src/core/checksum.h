// CRC-32 (the zlib/PNG polynomial) for headers, tables, bricks and tree chunks.
#pragma once
#include <cstddef>
#include <cstdint>

namespace matryoshka {

uint32_t crc32(const void* data, size_t size, uint32_t seed = 0);

}  // namespace matryoshka
