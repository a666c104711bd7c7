// The on-disk layout of a volume file (formats/volume.md): header, brick table entry, brick grid.
// Reader and writer both go through these functions, so the spec lives in one place in code.
#pragma once
#include <array>
#include <cstdint>
#include <string>

#include "volume/voxel_type.h"

namespace matryoshka {

constexpr char kVolumeMagic[8] = {'M', 'A', 'T', 'R', 'Y', 'V', 'O', 'L'};
constexpr uint16_t kVolumeVersionMajor = 1;
constexpr uint16_t kVolumeVersionMinor = 0;
constexpr uint32_t kVolumeHeaderSize = 256;
constexpr uint32_t kBrickEntrySize = 48;
constexpr uint64_t kRawBrickAlignment = 4096;  // raw bricks start on a page so mmap serves them
constexpr uint64_t kTableAlignment = 64;
constexpr uint64_t kMaxAxis = (1ull << 31) - 1;
constexpr uint32_t kMinBrickEdge = 2;
constexpr uint32_t kMaxBrickEdge = 256;
constexpr uint32_t kDefaultBrickEdge = 32;
// Spacing limits (formats/volume.md, Limits): every spacing in [1e-100, 1e100] and the largest at
// most 1e6 times the smallest. The renderer works in voxel-index coordinates, dividing world
// vectors by the spacing and squaring extents of up to 2^31 spacings; these bounds keep all of it
// finite and normal in double, and keep a projected cell from degenerating to a sliver whose
// hull and pixel tests would lose all precision.
constexpr double kMinSpacing = 1e-100;
constexpr double kMaxSpacing = 1e100;
constexpr double kMaxSpacingRatio = 1e6;

enum class BrickEncoding : uint32_t { raw = 0, zstd = 1 };
constexpr uint32_t kFlagQuantized = 1u << 0;

using Dims = std::array<uint64_t, 3>;

struct VolumeHeader {
  uint16_t version_major = kVolumeVersionMajor;
  uint16_t version_minor = kVolumeVersionMinor;
  VoxelType type = VoxelType::u8;
  uint32_t brick_edge = kDefaultBrickEdge;
  Dims dims{1, 1, 1};
  std::array<double, 3> spacing{1, 1, 1};
  std::array<double, 3> origin{0, 0, 0};
  double value_min = 0, value_max = 0, value_mean = 0;
  uint64_t brick_count = 0;
  uint64_t brick_table_offset = 0;
  uint64_t brick_table_bytes = 0;
  uint32_t brick_table_crc = 0;
  uint32_t flags = 0;
  double quantization_scale = 1, quantization_offset = 0;  // original = stored*scale + offset
  uint64_t file_size = 0;
  uint32_t header_crc = 0;  // filled by encode, checked by decode
};

struct BrickEntry {
  uint64_t offset = 0;
  uint64_t stored_bytes = 0;
  double value_min = 0, value_max = 0;  // over the brick's voxels, apron included
  BrickEncoding encoding = BrickEncoding::raw;
  uint32_t crc = 0;
};

// Bricks tile the *cells*: brick b on an axis owns cells [b*E, b*E+E) and stores voxels
// [b*E, min(b*E+E, dim-1)], so each brick repeats one voxel plane of its upper neighbour (the apron)
// and every cell lies wholly inside one brick.
struct BrickGrid {
  Dims dims{1, 1, 1};
  uint32_t edge = kDefaultBrickEdge;
  uint32_t shift = 5;  // log2(edge): brick edges are powers of two, so lookups shift, never divide
  Dims counts{1, 1, 1};

  BrickGrid() = default;
  BrickGrid(const Dims& volume_dims, uint32_t brick_edge);
  uint64_t brick_count() const { return counts[0] * counts[1] * counts[2]; }
  uint64_t index(uint64_t bx, uint64_t by, uint64_t bz) const { return bx + counts[0] * (by + counts[1] * bz); }
  std::array<uint64_t, 3> coords(uint64_t index) const;
  // First voxel and voxel extent of a brick.
  std::array<uint64_t, 3> origin(uint64_t bx, uint64_t by, uint64_t bz) const {
    return {bx * edge, by * edge, bz * edge};
  }
  std::array<uint32_t, 3> extent(uint64_t bx, uint64_t by, uint64_t bz) const {
    const uint64_t b[3] = {bx, by, bz};
    std::array<uint32_t, 3> e;
    for (int a = 0; a < 3; ++a) {
      const uint64_t remaining = dims[a] - (b[a] << shift);
      e[a] = static_cast<uint32_t>(remaining < uint64_t(edge) + 1 ? remaining : uint64_t(edge) + 1);
    }
    return e;
  }
  uint64_t brick_voxels(uint64_t index) const;
  // The brick a voxel or cell coordinate is read from along one axis.
  uint64_t brick_of(int axis, uint64_t coordinate) const {
    const uint64_t b = coordinate >> shift;
    return b < counts[axis] ? b : counts[axis] - 1;
  }
};

// "" when the spacing is usable, else what is wrong with it (for an error message).
std::string spacing_problem(const std::array<double, 3>& spacing);
// Whether [min, max] lies in the voxel type's range (integers for the integer types).
bool values_fit_type(VoxelType type, double min, double max);

void encode_volume_header(const VolumeHeader& header, uint8_t out[kVolumeHeaderSize]);
// Parses and validates every header field; throws FormatError naming the field.
VolumeHeader decode_volume_header(const uint8_t* bytes, uint64_t available, const std::string& file);

void encode_brick_entry(const BrickEntry& entry, uint8_t out[kBrickEntrySize]);
BrickEntry decode_brick_entry(const uint8_t* bytes);

}  // namespace matryoshka
