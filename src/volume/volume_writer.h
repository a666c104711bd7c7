// Streams a volume file to disk: voxels arrive as z-slices or as bricks, and never all at once.
// The file appears at its path only when finish() succeeds (temporary name + rename).
#pragma once
#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/output_file.h"
#include "volume/volume_format.h"

namespace matryoshka {

struct VolumeDescription {
  Dims dims{1, 1, 1};
  VoxelType type = VoxelType::u8;
  std::array<double, 3> spacing{1, 1, 1};
  std::array<double, 3> origin{0, 0, 0};
  uint32_t brick_edge = kDefaultBrickEdge;
  BrickEncoding encoding = BrickEncoding::raw;
  int zstd_level = 3;
  bool quantized = false;  // stored = (original - offset) / scale, rounded
  double quantization_scale = 1, quantization_offset = 0;
};

// Checks a description before anything is written; throws Error naming the bad field.
void validate_description(const VolumeDescription& description, const std::string& path);

// The length of the file a raw-encoded volume of this description takes (header page,
// page-aligned bricks, table): exact when bricks arrive in index order (slice mode), within 4 KiB
// otherwise. What the free disk must hold before writing starts.
uint64_t raw_volume_file_bytes(const VolumeDescription& description);

class VolumeWriter {
 public:
  // Refuses (Error, before creating anything) a raw volume larger than the free disk space.
  VolumeWriter(const std::string& path, const VolumeDescription& description);
  ~VolumeWriter();

  // Slice mode: `count` whole z-slices, in order from z = 0, x fastest, in the volume's type.
  // Buffers brick_edge+1 slices (dims.x * dims.y * (E+1) voxels), nothing more.
  void write_slices(const void* voxels, uint64_t count);
  // Brick mode: bricks in any order, each exactly once, filling grid().extent(...) x fastest.
  // A brick includes its apron (the first voxel plane of its upper neighbours).
  void write_brick(uint64_t bx, uint64_t by, uint64_t bz, const void* voxels);
  // Writes the brick table and header, syncs and renames into place.
  void finish();

  const BrickGrid& grid() const { return grid_; }
  const VolumeDescription& description() const { return description_; }
  uint64_t bytes_written() const { return output_.bytes_written(); }

 private:
  struct Statistics;
  void flush_slab(uint64_t slab, uint64_t slices_in_buffer);
  void store_brick(uint64_t index, const uint8_t* voxels, bool account_statistics);
  void account(uint64_t index, const uint8_t* voxels, bool whole_brick_owned);

  std::string path_;
  VolumeDescription description_;
  BrickGrid grid_;
  OutputFile output_;
  std::vector<BrickEntry> entries_;
  std::vector<uint8_t> written_;      // one flag per brick
  std::vector<uint8_t> slab_buffer_;  // slice mode: up to E+1 slices
  uint64_t slices_received_ = 0;
  uint64_t slices_in_buffer_ = 0;
  uint64_t slab_first_slice_ = 0;
  bool slice_mode_ = false, brick_mode_ = false, finished_ = false;
  std::unique_ptr<Statistics> statistics_;
};

// Convenience for tools and tests that do hold a whole volume: writes it in one call.
void write_volume(const std::string& path, const VolumeDescription& description, const void* voxels);

}  // namespace matryoshka
