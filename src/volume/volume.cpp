// Volume reader. All sizes and offsets from the file are checked against the file length before
// any brick is touched.
#include "volume/volume.h"

#include <zstd.h>

#include <cstring>

#include "core/checksum.h"
#include "core/error.h"
#include "core/memory_cap.h"
#include "volume/brick_cache.h"

namespace matryoshka {

Volume::Volume(const std::string& path, const VolumeOpenOptions& options) : file_(path) {
  header_ = decode_volume_header(file_.data(), file_.size(), path);
  grid_ = BrickGrid(header_.dims, header_.brick_edge);
  table_ = file_.data() + header_.brick_table_offset;
  const uint32_t table_crc = crc32(table_, header_.brick_table_bytes);
  if (table_crc != header_.brick_table_crc)
    fail_format(path, "brick_table_crc", 144, "CRC of the brick table", "a mismatch (brick table corrupted)");
  const uint32_t vs = voxel_size(header_.type);
  for (uint64_t i = 0; i < header_.brick_count; ++i) {
    const BrickEntry e = brick_entry(i);
    const uint64_t at = header_.brick_table_offset + i * kBrickEntrySize;
    const uint64_t raw_bytes = grid_.brick_voxels(i) * vs;
    if (e.offset < kVolumeHeaderSize || e.offset > file_.size() || e.stored_bytes > file_.size() - e.offset)
      fail_format(path, "brick[" + std::to_string(i) + "].offset", at,
                  "a brick inside the file", "offset " + std::to_string(e.offset) + " + " +
                                                std::to_string(e.stored_bytes) + " bytes");
    if (e.encoding == BrickEncoding::raw) {
      if (e.stored_bytes != raw_bytes)
        fail_format(path, "brick[" + std::to_string(i) + "].stored_bytes", at + 8,
                    std::to_string(raw_bytes) + " for a raw brick", std::to_string(e.stored_bytes));
      if (e.offset % kRawBrickAlignment != 0)
        fail_format(path, "brick[" + std::to_string(i) + "].offset", at, "a multiple of 4096 for a raw brick",
                    std::to_string(e.offset));
    } else if (e.encoding == BrickEncoding::zstd) {
      if (e.stored_bytes == 0 || e.stored_bytes > ZSTD_compressBound(raw_bytes))
        fail_format(path, "brick[" + std::to_string(i) + "].stored_bytes", at + 8,
                    "1.." + std::to_string(ZSTD_compressBound(raw_bytes)) + " for a zstd brick",
                    std::to_string(e.stored_bytes));
    } else {
      fail_format(path, "brick[" + std::to_string(i) + "].encoding", at + 32, "0 (raw) or 1 (zstd)",
                  std::to_string(uint32_t(e.encoding)));
    }
    if (!(e.value_min <= e.value_max))
      fail_format(path, "brick[" + std::to_string(i) + "].value_min", at + 16, "min <= max", "min > max or NaN");
    for (int k = 40; k < 48; ++k)
      if (header_.version_minor <= kVolumeVersionMinor && table_[i * kBrickEntrySize + k] != 0)
        fail_format(path, "brick[" + std::to_string(i) + "].reserved", at + k, "0", "non-zero");
  }
  verified_ = std::make_unique<std::atomic<uint8_t>[]>(header_.brick_count);
  for (uint64_t i = 0; i < header_.brick_count; ++i) verified_[i].store(0, std::memory_order_relaxed);
  cache_ = std::make_unique<BrickCache>(options.cache_bytes ? options.cache_bytes
                                                            : brick_cache_bytes_for(available_memory_bytes()));
}

Volume::~Volume() = default;

Dims Volume::cell_dims() const {
  return {header_.dims[0] - 1, header_.dims[1] - 1, header_.dims[2] - 1};
}

uint64_t Volume::cell_count() const {
  const Dims c = cell_dims();
  return c[0] * c[1] * c[2];
}

BrickEntry Volume::brick_entry(uint64_t index) const {
  return decode_brick_entry(table_ + index * kBrickEntrySize);
}

void Volume::verify_brick(uint64_t index, const uint8_t* stored) const {
  if (verified_[index].load(std::memory_order_acquire)) return;
  const BrickEntry e = brick_entry(index);
  if (crc32(stored, e.stored_bytes) != e.crc)
    fail_format(path(), "brick[" + std::to_string(index) + "].crc",
                header_.brick_table_offset + index * kBrickEntrySize + 36, "the CRC of the brick's bytes",
                "a mismatch (brick data corrupted)");
  if (!verified_[index].exchange(1)) {
    bytes_touched_.fetch_add(e.stored_bytes);
    bricks_touched_.fetch_add(1);
  }
}

BrickView Volume::brick(uint64_t index) const {
  if (fence_ && index < fence_->owned.size() && !fence_->owned[index]) {
    const auto ghost = fence_->ghosts.find(index);
    if (ghost != fence_->ghosts.end()) return ghost->second;
    fail(path(), "brick " + std::to_string(index) + " lies outside " + fence_->owner +
                     " and is not one of its ghost bricks (a rank read another rank's brick)");
  }
  const BrickEntry e = brick_entry(index);
  const auto c = grid_.coords(index);
  BrickView view;
  view.extent = grid_.extent(c[0], c[1], c[2]);
  view.origin = grid_.origin(c[0], c[1], c[2]);
  const uint8_t* stored = file_.data() + e.offset;
  if (e.encoding == BrickEncoding::raw) {
    verify_brick(index, stored);
    view.data = stored;
    return view;
  }
  if (auto cached = cache_->find(index)) {
    view.data = cached->data();
    view.keep_alive = cached;
    return view;
  }
  verify_brick(index, stored);
  const uint64_t raw_bytes = grid_.brick_voxels(index) * voxel_size(header_.type);
  auto decoded = std::make_shared<std::vector<uint8_t>>(raw_bytes);
  const size_t n = ZSTD_decompress(decoded->data(), raw_bytes, stored, e.stored_bytes);
  if (ZSTD_isError(n) || n != raw_bytes)
    fail_format(path(), "brick[" + std::to_string(index) + "] zstd frame", e.offset,
                std::to_string(raw_bytes) + " decoded bytes",
                ZSTD_isError(n) ? std::string(ZSTD_getErrorName(n)) : std::to_string(n) + " bytes");
  auto held = cache_->insert(index, std::move(decoded));
  view.data = held->data();
  view.keep_alive = held;
  return view;
}

void Volume::prefetch_brick(uint64_t index) const {
  const BrickEntry e = brick_entry(index);
  file_.advise_will_need(e.offset, e.stored_bytes);
}

template <typename T>
T read_voxel(const Volume& volume, uint64_t x, uint64_t y, uint64_t z) {
  const BrickGrid& g = volume.grid();
  const uint64_t bx = g.brick_of(0, x), by = g.brick_of(1, y), bz = g.brick_of(2, z);
  const BrickView b = volume.brick(bx, by, bz);
  const uint64_t lx = x - b.origin[0], ly = y - b.origin[1], lz = z - b.origin[2];
  T v;
  std::memcpy(&v, b.data + ((lz * b.extent[1] + ly) * b.extent[0] + lx) * sizeof(T), sizeof(T));
  return v;
}
template uint8_t read_voxel<uint8_t>(const Volume&, uint64_t, uint64_t, uint64_t);
template uint16_t read_voxel<uint16_t>(const Volume&, uint64_t, uint64_t, uint64_t);
template int16_t read_voxel<int16_t>(const Volume&, uint64_t, uint64_t, uint64_t);
template float read_voxel<float>(const Volume&, uint64_t, uint64_t, uint64_t);
template double read_voxel<double>(const Volume&, uint64_t, uint64_t, uint64_t);

double Volume::voxel(uint64_t x, uint64_t y, uint64_t z) const {
  if (x >= header_.dims[0] || y >= header_.dims[1] || z >= header_.dims[2])
    throw Error(path() + ": voxel (" + std::to_string(x) + ", " + std::to_string(y) + ", " +
                std::to_string(z) + ") is outside the volume");
  return dispatch_voxel_type(header_.type, [&](auto tag) {
    return double(read_voxel<decltype(tag)>(*this, x, y, z));
  });
}

std::vector<uint64_t> Volume::touched_bricks() const {
  std::vector<uint64_t> out;
  for (uint64_t b = 0; b < grid_.brick_count(); ++b)
    if (verified_[b].load(std::memory_order_relaxed)) out.push_back(b);
  return out;
}

void Volume::verify_all() const {
  for (uint64_t i = 0; i < header_.brick_count; ++i) brick(i);
}

}  // namespace matryoshka
