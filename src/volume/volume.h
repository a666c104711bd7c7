// The mapped volume reader: validates the file before touching bricks, verifies each brick's
// checksum on first use, serves raw bricks in place and zstd bricks through a bounded cache.
#pragma once
#include <array>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "core/mapped_file.h"
#include "volume/volume_format.h"

namespace matryoshka {

class BrickCache;

// A brick's voxels (x fastest over `extent`), valid while the handle lives.
struct BrickView {
  const uint8_t* data = nullptr;
  std::array<uint32_t, 3> extent{0, 0, 0};
  std::array<uint64_t, 3> origin{0, 0, 0};  // first voxel
  std::shared_ptr<const void> keep_alive;    // holds a decompressed brick in memory
};

// The zstd brick cache a process with `memory_bytes` to spend gets: an eighth, at most 256 MiB.
inline uint64_t brick_cache_bytes_for(uint64_t memory_bytes) {
  return memory_bytes / 8 < (256ull << 20) ? memory_bytes / 8 : (256ull << 20);
}

// Limits what brick() serves to one block of bricks (a rank of `matryoshka-mpi`, src/distributed/):
// a brick outside it comes from `ghosts` (the voxels its owner sent: the planes next to the block
// that central differences read) or is refused, so a rank provably reads only its own bricks.
struct BrickFence {
  std::vector<uint8_t> owned;                      // per brick index: 1 = read from the file
  std::unordered_map<uint64_t, BrickView> ghosts;  // part of a brick, indexed as the brick (ghost_file.cpp)
  std::string owner;                               // for errors, e.g. "rank 3's block"
};

struct VolumeOpenOptions {
  // Bound on decompressed zstd bricks held at once; 0 = brick_cache_bytes_for(the memory available:
  // RAM or the cgroup's limit).
  uint64_t cache_bytes = 0;
};

class Volume {
 public:
  explicit Volume(const std::string& path, const VolumeOpenOptions& options = {});
  ~Volume();
  Volume(const Volume&) = delete;
  Volume& operator=(const Volume&) = delete;

  const std::string& path() const { return file_.path(); }
  const VolumeHeader& header() const { return header_; }
  const Dims& dims() const { return header_.dims; }
  Dims cell_dims() const;  // dims - 1 per axis (0 when an axis has one voxel)
  uint64_t cell_count() const;
  uint64_t voxel_count() const { return header_.dims[0] * header_.dims[1] * header_.dims[2]; }
  VoxelType type() const { return header_.type; }
  const BrickGrid& grid() const { return grid_; }
  uint64_t file_size() const { return file_.size(); }
  // Identity used by trees to refuse a volume they were not built from.
  uint64_t fingerprint() const { return (uint64_t(header_.header_crc) << 32) | header_.brick_table_crc; }

  BrickEntry brick_entry(uint64_t index) const;
  // The brick's voxels, checksum-verified (once per brick per process).
  BrickView brick(uint64_t index) const;
  BrickView brick(uint64_t bx, uint64_t by, uint64_t bz) const { return brick(grid_.index(bx, by, bz)); }

  // One voxel, as a double: a slow path for tools and tests, not for inner loops.
  double voxel(uint64_t x, uint64_t y, uint64_t z) const;

  // Confines brick() to the fence (before the volume is shared between threads); nullptr lifts it.
  void set_fence(std::shared_ptr<const BrickFence> fence) { fence_ = std::move(fence); }
  bool brick_readable(uint64_t index) const { return !fence_ || fence_->owned[index]; }
  // Indices of the bricks served from the file so far (each verified once), ascending.
  std::vector<uint64_t> touched_bricks() const;

  // Checks every brick's checksum and decodability; throws FormatError on the first bad one.
  void verify_all() const;

  // Bytes of bricks served so far (each brick counted once): what the caller touched.
  uint64_t bytes_touched() const { return bytes_touched_.load(); }
  uint64_t bricks_touched() const { return bricks_touched_.load(); }
  void advise_sequential() const { file_.advise_sequential(); }
  void advise_random() const { file_.advise_random(); }
  void prefetch_brick(uint64_t index) const;
  // Where a raw brick's voxels are in the map (nullptr for compressed bricks), for prefetch
  // hints only: nothing read through it is verified.
  const uint8_t* raw_brick_address(uint64_t index) const {
    const uint8_t* e = table_ + index * kBrickEntrySize;
    uint64_t offset;
    uint32_t encoding;
    std::memcpy(&offset, e, 8);
    std::memcpy(&encoding, e + 32, 4);
    return encoding == uint32_t(BrickEncoding::raw) ? file_.data() + offset : nullptr;
  }
  const MappedFile& file() const { return file_; }

 private:
  void verify_brick(uint64_t index, const uint8_t* stored) const;
  MappedFile file_;
  VolumeHeader header_;
  BrickGrid grid_;
  const uint8_t* table_ = nullptr;
  std::unique_ptr<BrickCache> cache_;
  mutable std::unique_ptr<std::atomic<uint8_t>[]> verified_;
  mutable std::atomic<uint64_t> bytes_touched_{0};
  mutable std::atomic<uint64_t> bricks_touched_{0};
  std::shared_ptr<const BrickFence> fence_;
};

// Typed reads that cross brick boundaries: one voxel or a box, via the brick grid.
template <typename T>
T read_voxel(const Volume& volume, uint64_t x, uint64_t y, uint64_t z);

}  // namespace matryoshka
