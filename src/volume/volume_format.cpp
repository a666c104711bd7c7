// Byte-level encoding and validation of volume headers and brick table entries.
#include "volume/volume_format.h"

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "core/byte_order.h"
#include "core/checksum.h"
#include "core/error.h"

namespace matryoshka {

BrickGrid::BrickGrid(const Dims& volume_dims, uint32_t brick_edge) : dims(volume_dims), edge(brick_edge) {
  shift = 0;
  while ((1u << shift) < edge) ++shift;
  for (int a = 0; a < 3; ++a) {
    const uint64_t cells = dims[a] > 0 ? dims[a] - 1 : 0;
    counts[a] = cells == 0 ? 1 : (cells + edge - 1) / edge;
  }
}

std::array<uint64_t, 3> BrickGrid::coords(uint64_t index) const {
  return {index % counts[0], (index / counts[0]) % counts[1], index / (counts[0] * counts[1])};
}

uint64_t BrickGrid::brick_voxels(uint64_t index) const {
  const auto c = coords(index);
  const auto e = extent(c[0], c[1], c[2]);
  return uint64_t(e[0]) * e[1] * e[2];
}

namespace {
// Field offsets, as tabled in formats/volume.md.
enum : uint32_t {
  kOffMagic = 0, kOffMajor = 8, kOffMinor = 10, kOffHeaderSize = 12, kOffType = 16,
  kOffBrickEdge = 20, kOffDims = 24, kOffSpacing = 48, kOffOrigin = 72, kOffMin = 96,
  kOffMax = 104, kOffMean = 112, kOffBrickCount = 120, kOffTableOffset = 128,
  kOffTableBytes = 136, kOffTableCrc = 144, kOffFlags = 148, kOffQuantScale = 152,
  kOffQuantOffset = 160, kOffFileSize = 168, kOffReserved = 176, kOffHeaderCrc = 252,
};

std::string hex(uint64_t v) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "0x%llx", static_cast<unsigned long long>(v));
  return buffer;
}
std::string num(double v) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.17g", v);
  return buffer;
}
}  // namespace

std::string spacing_problem(const std::array<double, 3>& spacing) {
  for (int a = 0; a < 3; ++a)
    if (!(spacing[a] >= kMinSpacing && spacing[a] <= kMaxSpacing))
      return std::string("spacing[") + char('0' + a) + "] is " + num(spacing[a]) + ", expected 1e-100..1e100";
  const double lo = std::min({spacing[0], spacing[1], spacing[2]});
  const double hi = std::max({spacing[0], spacing[1], spacing[2]});
  if (hi > kMaxSpacingRatio * lo)
    return "spacing " + num(spacing[0]) + ", " + num(spacing[1]) + ", " + num(spacing[2]) +
           ": the largest is more than 1e6 times the smallest";
  return "";
}

bool values_fit_type(VoxelType type, double min, double max) {
  double lo = 0, hi = 0;
  switch (type) {
    case VoxelType::u8: hi = 255; break;
    case VoxelType::u16: hi = 65535; break;
    case VoxelType::i16: lo = -32768; hi = 32767; break;
    case VoxelType::f32: lo = -double(FLT_MAX); hi = double(FLT_MAX); break;
    case VoxelType::f64: lo = -DBL_MAX; hi = DBL_MAX; break;
  }
  if (!(min >= lo && max <= hi && min <= max)) return false;
  return is_float_type(type) || (std::floor(min) == min && std::floor(max) == max);
}

void encode_volume_header(const VolumeHeader& h, uint8_t out[kVolumeHeaderSize]) {
  std::memset(out, 0, kVolumeHeaderSize);
  std::memcpy(out + kOffMagic, kVolumeMagic, 8);
  store_le<uint16_t>(out + kOffMajor, h.version_major);
  store_le<uint16_t>(out + kOffMinor, h.version_minor);
  store_le<uint32_t>(out + kOffHeaderSize, kVolumeHeaderSize);
  store_le<uint32_t>(out + kOffType, static_cast<uint32_t>(h.type));
  store_le<uint32_t>(out + kOffBrickEdge, h.brick_edge);
  for (int a = 0; a < 3; ++a) {
    store_le<uint64_t>(out + kOffDims + 8 * a, h.dims[a]);
    store_le<double>(out + kOffSpacing + 8 * a, h.spacing[a]);
    store_le<double>(out + kOffOrigin + 8 * a, h.origin[a]);
  }
  store_le<double>(out + kOffMin, h.value_min);
  store_le<double>(out + kOffMax, h.value_max);
  store_le<double>(out + kOffMean, h.value_mean);
  store_le<uint64_t>(out + kOffBrickCount, h.brick_count);
  store_le<uint64_t>(out + kOffTableOffset, h.brick_table_offset);
  store_le<uint64_t>(out + kOffTableBytes, h.brick_table_bytes);
  store_le<uint32_t>(out + kOffTableCrc, h.brick_table_crc);
  store_le<uint32_t>(out + kOffFlags, h.flags);
  store_le<double>(out + kOffQuantScale, h.quantization_scale);
  store_le<double>(out + kOffQuantOffset, h.quantization_offset);
  store_le<uint64_t>(out + kOffFileSize, h.file_size);
  store_le<uint32_t>(out + kOffHeaderCrc, crc32(out, kOffHeaderCrc));
}

VolumeHeader decode_volume_header(const uint8_t* p, uint64_t available, const std::string& file) {
  if (available < kVolumeHeaderSize)
    fail_format(file, "header", 0, std::to_string(kVolumeHeaderSize) + " bytes",
                std::to_string(available) + " bytes (file too short to be a volume)");
  if (std::memcmp(p, kVolumeMagic, 8) != 0)
    fail_format(file, "magic", kOffMagic, "\"MATRYVOL\"", "other bytes (not a Matryoshka volume)");
  VolumeHeader h;
  h.version_major = load_le<uint16_t>(p + kOffMajor);
  h.version_minor = load_le<uint16_t>(p + kOffMinor);
  if (h.version_major != kVolumeVersionMajor)
    fail_format(file, "version_major", kOffMajor, std::to_string(kVolumeVersionMajor),
                std::to_string(h.version_major));
  const uint32_t header_size = load_le<uint32_t>(p + kOffHeaderSize);
  if (header_size != kVolumeHeaderSize)
    fail_format(file, "header_size", kOffHeaderSize, std::to_string(kVolumeHeaderSize),
                std::to_string(header_size));
  const uint32_t stored_crc = load_le<uint32_t>(p + kOffHeaderCrc);
  const uint32_t actual_crc = crc32(p, kOffHeaderCrc);
  if (stored_crc != actual_crc)
    fail_format(file, "header_crc", kOffHeaderCrc, hex(actual_crc) + " (CRC-32 of bytes 0..251)",
                hex(stored_crc) + " (header corrupted)");
  h.header_crc = stored_crc;
  const uint32_t type = load_le<uint32_t>(p + kOffType);
  if (!is_valid_voxel_type(type))
    fail_format(file, "voxel_type", kOffType, "1..5 (u8,u16,i16,f32,f64)", std::to_string(type));
  h.type = static_cast<VoxelType>(type);
  h.brick_edge = load_le<uint32_t>(p + kOffBrickEdge);
  if (h.brick_edge < kMinBrickEdge || h.brick_edge > kMaxBrickEdge || (h.brick_edge & (h.brick_edge - 1)))
    fail_format(file, "brick_edge", kOffBrickEdge, "a power of two in [2, 256]",
                std::to_string(h.brick_edge));
  for (int a = 0; a < 3; ++a) {
    h.dims[a] = load_le<uint64_t>(p + kOffDims + 8 * a);
    if (h.dims[a] < 1 || h.dims[a] > kMaxAxis)
      fail_format(file, std::string("dims[") + char('0' + a) + "]", kOffDims + 8 * a,
                  "1..2^31-1", std::to_string(h.dims[a]));
    h.spacing[a] = load_le<double>(p + kOffSpacing + 8 * a);
    if (!(std::isfinite(h.spacing[a]) && h.spacing[a] > 0))
      fail_format(file, std::string("spacing[") + char('0' + a) + "]", kOffSpacing + 8 * a,
                  "a finite positive number", num(h.spacing[a]));
    if (!(h.spacing[a] >= kMinSpacing && h.spacing[a] <= kMaxSpacing))
      fail_format(file, std::string("spacing[") + char('0' + a) + "]", kOffSpacing + 8 * a,
                  "1e-100 .. 1e100 (see Limits)", num(h.spacing[a]));
    h.origin[a] = load_le<double>(p + kOffOrigin + 8 * a);
    if (!std::isfinite(h.origin[a]))
      fail_format(file, std::string("origin[") + char('0' + a) + "]", kOffOrigin + 8 * a,
                  "a finite number", num(h.origin[a]));
  }
  if (!spacing_problem(h.spacing).empty())
    fail_format(file, "spacing", kOffSpacing, "largest spacing at most 1e6 x the smallest (see Limits)",
                num(h.spacing[0]) + ", " + num(h.spacing[1]) + ", " + num(h.spacing[2]));
  uint64_t voxel_count = 0;
  if (__builtin_mul_overflow(h.dims[0], h.dims[1], &voxel_count) ||
      __builtin_mul_overflow(voxel_count, h.dims[2], &voxel_count))
    fail_format(file, "dims", kOffDims, "dims whose product (the voxel count) fits in 64 bits",
                std::to_string(h.dims[0]) + " x " + std::to_string(h.dims[1]) + " x " + std::to_string(h.dims[2]));
  h.value_min = load_le<double>(p + kOffMin);
  h.value_max = load_le<double>(p + kOffMax);
  h.value_mean = load_le<double>(p + kOffMean);
  if (!(std::isfinite(h.value_min) && std::isfinite(h.value_max) && h.value_min <= h.value_max))
    fail_format(file, "value_min/value_max", kOffMin, "finite with min <= max",
                num(h.value_min) + " / " + num(h.value_max));
  if (!values_fit_type(h.type, h.value_min, h.value_max))
    fail_format(file, "value_min/value_max", kOffMin,
                std::string("values of the voxel type (") + voxel_type_name(h.type) + ")",
                num(h.value_min) + " / " + num(h.value_max));
  h.brick_count = load_le<uint64_t>(p + kOffBrickCount);
  const BrickGrid grid(h.dims, h.brick_edge);
  if (h.brick_count != grid.brick_count())
    fail_format(file, "brick_count", kOffBrickCount, std::to_string(grid.brick_count()) + " for these dims",
                std::to_string(h.brick_count));
  h.brick_table_offset = load_le<uint64_t>(p + kOffTableOffset);
  h.brick_table_bytes = load_le<uint64_t>(p + kOffTableBytes);
  h.brick_table_crc = load_le<uint32_t>(p + kOffTableCrc);
  h.flags = load_le<uint32_t>(p + kOffFlags);
  if (h.flags & ~kFlagQuantized)
    fail_format(file, "flags", kOffFlags, "only bit 0 may be set", hex(h.flags));
  h.quantization_scale = load_le<double>(p + kOffQuantScale);
  h.quantization_offset = load_le<double>(p + kOffQuantOffset);
  if (!(std::isfinite(h.quantization_scale) && h.quantization_scale != 0 &&
        std::isfinite(h.quantization_offset)))
    fail_format(file, "quantization", kOffQuantScale, "finite scale != 0 and finite offset",
                num(h.quantization_scale) + " / " + num(h.quantization_offset));
  h.file_size = load_le<uint64_t>(p + kOffFileSize);
  // Reserved bytes must be zero in the versions this reader knows; a newer minor version may
  // have put fields there, which this reader ignores (they are still covered by header_crc).
  if (h.version_minor <= kVolumeVersionMinor)
    for (uint32_t i = kOffReserved; i < kOffHeaderCrc; ++i)
      if (p[i] != 0) fail_format(file, "reserved", i, "0", std::to_string(p[i]));
  if (h.file_size != available)
    fail_format(file, "file_size", kOffFileSize, std::to_string(h.file_size) + " bytes on disk",
                std::to_string(available) + " (file truncated or extended)");
  uint64_t expected_table = 0;
  if (__builtin_mul_overflow(h.brick_count, uint64_t(kBrickEntrySize), &expected_table))
    fail_format(file, "brick_count", kOffBrickCount, "a brick table (48 bytes per brick) whose size fits in 64 bits",
                std::to_string(h.brick_count));
  if (h.brick_table_bytes != expected_table)
    fail_format(file, "brick_table_bytes", kOffTableBytes, std::to_string(expected_table),
                std::to_string(h.brick_table_bytes));
  if (h.brick_table_offset < kVolumeHeaderSize || h.brick_table_offset % kTableAlignment != 0 ||
      h.brick_table_offset > available || h.brick_table_bytes > available - h.brick_table_offset)
    fail_format(file, "brick_table_offset", kOffTableOffset,
                "a 64-byte aligned offset with the table inside the file", std::to_string(h.brick_table_offset));
  return h;
}

void encode_brick_entry(const BrickEntry& e, uint8_t out[kBrickEntrySize]) {
  std::memset(out, 0, kBrickEntrySize);
  store_le<uint64_t>(out + 0, e.offset);
  store_le<uint64_t>(out + 8, e.stored_bytes);
  store_le<double>(out + 16, e.value_min);
  store_le<double>(out + 24, e.value_max);
  store_le<uint32_t>(out + 32, static_cast<uint32_t>(e.encoding));
  store_le<uint32_t>(out + 36, e.crc);
}

BrickEntry decode_brick_entry(const uint8_t* p) {
  BrickEntry e;
  e.offset = load_le<uint64_t>(p + 0);
  e.stored_bytes = load_le<uint64_t>(p + 8);
  e.value_min = load_le<double>(p + 16);
  e.value_max = load_le<double>(p + 24);
  e.encoding = static_cast<BrickEncoding>(load_le<uint32_t>(p + 32));
  e.crc = load_le<uint32_t>(p + 36);
  return e;
}

}  // namespace matryoshka
