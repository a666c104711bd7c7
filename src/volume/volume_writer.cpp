// Brick assembly, optional zstd compression (bricks of a slab compressed in parallel), statistics
// over each voxel exactly once, and the final table and header.
#include "volume/volume_writer.h"

#include <tbb/parallel_for.h>
#include <zstd.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>

#include "core/checksum.h"
#include "core/disk_space.h"
#include "core/error.h"

namespace matryoshka {

struct VolumeWriter::Statistics {
  std::mutex mutex;
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();
  long double sum = 0;
  uint64_t count = 0;
};

void validate_description(const VolumeDescription& d, const std::string& path) {
  for (int a = 0; a < 3; ++a) {
    if (d.dims[a] < 1 || d.dims[a] > kMaxAxis)
      fail(path, "dimension " + std::to_string(a) + " is " + std::to_string(d.dims[a]) +
                     ", expected 1..2147483647");
    if (!(std::isfinite(d.spacing[a]) && d.spacing[a] > 0))
      fail(path, "spacing must be finite and positive");
    if (!std::isfinite(d.origin[a])) fail(path, "origin must be finite");
  }
  if (const std::string problem = spacing_problem(d.spacing); !problem.empty()) fail(path, problem);
  uint64_t voxels = 0;
  if (__builtin_mul_overflow(d.dims[0], d.dims[1], &voxels) || __builtin_mul_overflow(voxels, d.dims[2], &voxels))
    fail(path, "dimensions " + std::to_string(d.dims[0]) + " x " + std::to_string(d.dims[1]) + " x " +
                   std::to_string(d.dims[2]) + " have more voxels than fit in 64 bits");
  if (d.brick_edge < kMinBrickEdge || d.brick_edge > kMaxBrickEdge || (d.brick_edge & (d.brick_edge - 1)))
    fail(path, "brick edge " + std::to_string(d.brick_edge) + " is not a power of two in [2, 256]");
  if (d.zstd_level < 1 || d.zstd_level > ZSTD_maxCLevel())
    fail(path, "zstd level must be 1.." + std::to_string(ZSTD_maxCLevel()));
  if (d.quantized && !(std::isfinite(d.quantization_scale) && d.quantization_scale != 0 &&
                       std::isfinite(d.quantization_offset)))
    fail(path, "quantization scale and offset must be finite, scale non-zero");
}

uint64_t raw_volume_file_bytes(const VolumeDescription& d) {
  const BrickGrid grid(d.dims, d.brick_edge);
  // Per axis the bricks have at most two extents: the full one (E+1) and the last one.
  uint64_t count[3][2], extent[3][2];
  for (int a = 0; a < 3; ++a) {
    const uint64_t last = grid.counts[a] - 1;
    extent[a][0] = grid.extent(0, 0, 0)[a];
    extent[a][1] = grid.extent(a == 0 ? last : 0, a == 1 ? last : 0, a == 2 ? last : 0)[a];
    count[a][0] = last;
    count[a][1] = 1;
  }
  // Saturating: a description this large is refused either way.
  unsigned __int128 total = kRawBrickAlignment;
  const uint64_t vs = voxel_size(d.type);
  for (int i = 0; i < 8; ++i) {
    const int x = i & 1, y = (i >> 1) & 1, z = i >> 2;
    const unsigned __int128 bricks = (unsigned __int128)count[0][x] * count[1][y] * count[2][z];
    const unsigned __int128 bytes = (unsigned __int128)extent[0][x] * extent[1][y] * extent[2][z] * vs;
    total += bricks * ((bytes + kRawBrickAlignment - 1) / kRawBrickAlignment * kRawBrickAlignment);
  }
  // The brick written last is followed by the table, padded only to 64 bytes; in index order
  // (slice mode) that is the all-last brick.
  const uint64_t last = extent[0][1] * extent[1][1] * extent[2][1] * vs;
  total -= (last + kRawBrickAlignment - 1) / kRawBrickAlignment * kRawBrickAlignment -
           (last + kTableAlignment - 1) / kTableAlignment * kTableAlignment;
  total += (unsigned __int128)grid.brick_count() * kBrickEntrySize;
  return total > UINT64_MAX ? UINT64_MAX : uint64_t(total);
}

namespace {
const VolumeDescription& checked(const VolumeDescription& d, const std::string& path) {
  validate_description(d, path);
  if (d.encoding == BrickEncoding::raw)
    require_disk_space(path, raw_volume_file_bytes(d),
                       "a " + std::to_string(d.dims[0]) + " x " + std::to_string(d.dims[1]) + " x " +
                           std::to_string(d.dims[2]) + " " + voxel_type_name(d.type) + " volume",
                       "free space, write elsewhere, use --encoding zstd, or import a smaller box (--bbox)");
  return d;
}
}  // namespace

VolumeWriter::VolumeWriter(const std::string& path, const VolumeDescription& description)
    : path_(path),
      description_(checked(description, path)),
      grid_(description.dims, description.brick_edge),
      output_(path),
      statistics_(std::make_unique<Statistics>()) {
  entries_.resize(grid_.brick_count());
  written_.assign(grid_.brick_count(), 0);
  std::vector<uint8_t> zeros(kRawBrickAlignment, 0);  // header placeholder, rewritten by finish()
  output_.append(zeros.data(), zeros.size());
}

VolumeWriter::~VolumeWriter() = default;

namespace {

template <typename T>
void brick_minmax(const uint8_t* bytes, uint64_t n, double& lo, double& hi, const std::string& path) {
  const T* v = reinterpret_cast<const T*>(bytes);
  T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
  for (uint64_t i = 0; i < n; ++i) {
    if constexpr (std::is_floating_point_v<T>) {
      if (!std::isfinite(v[i]))
        fail(path, "voxel value " + std::to_string(double(v[i])) +
                       " is not finite (NaN and Inf voxels are refused; clean the data first)");
    }
    mn = v[i] < mn ? v[i] : mn;
    mx = v[i] > mx ? v[i] : mx;
  }
  lo = double(mn);
  hi = double(mx);
}

// Statistics over the voxels of `count` values (each counted once by the caller's choice of range).
template <typename T>
void range_statistics(const T* v, uint64_t count, double& mn, double& mx, long double& sum) {
  double local_min = mn, local_max = mx;
  double partial = 0;
  long double total = 0;
  for (uint64_t i = 0; i < count; ++i) {
    const double x = double(v[i]);
    local_min = x < local_min ? x : local_min;
    local_max = x > local_max ? x : local_max;
    partial += x;
    if ((i & 4095) == 4095) {
      total += partial;
      partial = 0;
    }
  }
  total += partial;
  mn = local_min;
  mx = local_max;
  sum += total;
}

}  // namespace

void VolumeWriter::account(uint64_t index, const uint8_t* voxels, bool whole_brick_owned) {
  // Only the voxels this brick owns (not its apron) count toward the volume's statistics.
  const auto c = grid_.coords(index);
  const auto e = grid_.extent(c[0], c[1], c[2]);
  uint32_t owned[3];
  for (int a = 0; a < 3; ++a) {
    const bool last = c[a] + 1 == grid_.counts[a];
    owned[a] = last ? e[a] : std::min<uint32_t>(e[a], grid_.edge);
  }
  double mn = std::numeric_limits<double>::infinity(), mx = -mn;
  long double sum = 0;
  const uint32_t vs = voxel_size(description_.type);
  dispatch_voxel_type(description_.type, [&](auto tag) {
    using T = decltype(tag);
    const T* v = reinterpret_cast<const T*>(voxels);
    for (uint32_t z = 0; z < owned[2]; ++z)
      for (uint32_t y = 0; y < owned[1]; ++y)
        range_statistics<T>(v + (uint64_t(z) * e[1] + y) * e[0], owned[0], mn, mx, sum);
  });
  (void)vs;
  (void)whole_brick_owned;
  std::lock_guard<std::mutex> lock(statistics_->mutex);
  statistics_->min = std::min(statistics_->min, mn);
  statistics_->max = std::max(statistics_->max, mx);
  statistics_->sum += sum;
  statistics_->count += uint64_t(owned[0]) * owned[1] * owned[2];
}

void VolumeWriter::store_brick(uint64_t index, const uint8_t* voxels, bool account_statistics) {
  // Single brick path (brick mode); slab flushes use the same encoding in parallel.
  const uint64_t n = grid_.brick_voxels(index);
  const uint64_t raw_bytes = n * voxel_size(description_.type);
  BrickEntry& entry = entries_[index];
  dispatch_voxel_type(description_.type, [&](auto tag) {
    brick_minmax<decltype(tag)>(voxels, n, entry.value_min, entry.value_max, path_);
  });
  if (account_statistics) account(index, voxels, false);
  if (description_.encoding == BrickEncoding::zstd) {
    std::vector<uint8_t> compressed(ZSTD_compressBound(raw_bytes));
    const size_t size = ZSTD_compress(compressed.data(), compressed.size(), voxels, raw_bytes,
                                      description_.zstd_level);
    if (ZSTD_isError(size)) fail(path_, std::string("zstd compression failed: ") + ZSTD_getErrorName(size));
    output_.pad_to(kTableAlignment);
    entry.encoding = BrickEncoding::zstd;
    entry.stored_bytes = size;
    entry.crc = crc32(compressed.data(), size);
    entry.offset = output_.append(compressed.data(), size);
  } else {
    output_.pad_to(kRawBrickAlignment);
    entry.encoding = BrickEncoding::raw;
    entry.stored_bytes = raw_bytes;
    entry.crc = crc32(voxels, raw_bytes);
    entry.offset = output_.append(voxels, raw_bytes);
  }
  written_[index] = 1;
}

void VolumeWriter::write_brick(uint64_t bx, uint64_t by, uint64_t bz, const void* voxels) {
  if (slice_mode_) fail(path_, "internal: write_brick after write_slices");
  brick_mode_ = true;
  if (bx >= grid_.counts[0] || by >= grid_.counts[1] || bz >= grid_.counts[2])
    fail(path_, "internal: brick index out of range");
  const uint64_t index = grid_.index(bx, by, bz);
  if (written_[index]) fail(path_, "internal: brick written twice");
  store_brick(index, static_cast<const uint8_t*>(voxels), true);
}

void VolumeWriter::write_slices(const void* voxels, uint64_t count) {
  if (brick_mode_) fail(path_, "internal: write_slices after write_brick");
  slice_mode_ = true;
  const uint64_t vs = voxel_size(description_.type);
  const uint64_t slice_bytes = description_.dims[0] * description_.dims[1] * vs;
  const uint64_t edge = grid_.edge;
  if (slab_buffer_.empty()) slab_buffer_.resize(slice_bytes * std::min<uint64_t>(edge + 1, description_.dims[2]));
  const auto* p = static_cast<const uint8_t*>(voxels);
  for (uint64_t s = 0; s < count; ++s) {
    if (slices_received_ >= description_.dims[2]) fail(path_, "internal: more slices than dims.z");
    // Statistics: each slice counted once, as it arrives.
    double mn = std::numeric_limits<double>::infinity(), mx = -mn;
    long double sum = 0;
    dispatch_voxel_type(description_.type, [&](auto tag) {
      using T = decltype(tag);
      const T* v = reinterpret_cast<const T*>(p);
      if constexpr (std::is_floating_point_v<T>) {
        for (uint64_t i = 0; i < slice_bytes / vs; ++i)
          if (!std::isfinite(v[i])) {
            const uint64_t x = i % description_.dims[0], y = i / description_.dims[0];
            fail(path_, "voxel (" + std::to_string(x) + ", " + std::to_string(y) + ", " +
                            std::to_string(slices_received_) + ") is " + std::to_string(double(v[i])) +
                            ": NaN and Inf voxels are refused");
          }
      }
      range_statistics<T>(v, slice_bytes / vs, mn, mx, sum);
    });
    statistics_->min = std::min(statistics_->min, mn);
    statistics_->max = std::max(statistics_->max, mx);
    statistics_->sum += sum;
    statistics_->count += slice_bytes / vs;

    std::memcpy(slab_buffer_.data() + slices_in_buffer_ * slice_bytes, p, slice_bytes);
    ++slices_in_buffer_;
    ++slices_received_;
    p += slice_bytes;
    const uint64_t slab = slab_first_slice_ / edge;
    const bool last_slab = slab + 1 == grid_.counts[2];
    const uint64_t needed = last_slab ? description_.dims[2] - slab_first_slice_
                                      : edge + 1;
    if (slices_in_buffer_ == needed) {
      flush_slab(slab, slices_in_buffer_);
      // The top slice is the apron of this slab and the first slice of the next one.
      std::memmove(slab_buffer_.data(), slab_buffer_.data() + (slices_in_buffer_ - 1) * slice_bytes,
                   slice_bytes);
      slices_in_buffer_ = 1;
      slab_first_slice_ += edge;
    }
  }
}

void VolumeWriter::flush_slab(uint64_t bz, uint64_t slices) {
  const uint64_t vs = voxel_size(description_.type);
  const uint64_t dx = description_.dims[0], dy = description_.dims[1];
  const uint64_t per_slab = grid_.counts[0] * grid_.counts[1];
  struct Encoded {
    std::vector<uint8_t> bytes;
  };
  std::vector<Encoded> encoded(per_slab);
  tbb::parallel_for(uint64_t(0), per_slab, [&](uint64_t i) {
    const uint64_t bx = i % grid_.counts[0], by = i / grid_.counts[0];
    const auto e = grid_.extent(bx, by, bz);
    const auto o = grid_.origin(bx, by, bz);
    std::vector<uint8_t> brick(uint64_t(e[0]) * e[1] * e[2] * vs);
    for (uint32_t z = 0; z < e[2]; ++z)
      for (uint32_t y = 0; y < e[1]; ++y)
        std::memcpy(brick.data() + ((uint64_t(z) * e[1] + y) * e[0]) * vs,
                    slab_buffer_.data() + ((uint64_t(z) * dy + (o[1] + y)) * dx + o[0]) * vs, e[0] * vs);
    const uint64_t index = grid_.index(bx, by, bz);
    BrickEntry& entry = entries_[index];
    dispatch_voxel_type(description_.type, [&](auto tag) {
      brick_minmax<decltype(tag)>(brick.data(), brick.size() / vs, entry.value_min, entry.value_max, path_);
    });
    entry.crc = 0;
    if (description_.encoding == BrickEncoding::zstd) {
      std::vector<uint8_t> compressed(ZSTD_compressBound(brick.size()));
      const size_t size = ZSTD_compress(compressed.data(), compressed.size(), brick.data(), brick.size(),
                                        description_.zstd_level);
      if (ZSTD_isError(size)) fail(path_, std::string("zstd compression failed: ") + ZSTD_getErrorName(size));
      compressed.resize(size);
      encoded[i].bytes = std::move(compressed);
      entry.encoding = BrickEncoding::zstd;
    } else {
      encoded[i].bytes = std::move(brick);
      entry.encoding = BrickEncoding::raw;
    }
    entry.stored_bytes = encoded[i].bytes.size();
    entry.crc = crc32(encoded[i].bytes.data(), encoded[i].bytes.size());
  });
  (void)slices;
  for (uint64_t i = 0; i < per_slab; ++i) {
    const uint64_t index = grid_.index(i % grid_.counts[0], i / grid_.counts[0], bz);
    output_.pad_to(description_.encoding == BrickEncoding::raw ? kRawBrickAlignment : kTableAlignment);
    entries_[index].offset = output_.append(encoded[i].bytes.data(), encoded[i].bytes.size());
    written_[index] = 1;
  }
}

void VolumeWriter::finish() {
  if (finished_) return;
  if (slice_mode_ && slices_received_ != description_.dims[2])
    fail(path_, "input ended after " + std::to_string(slices_received_) + " of " +
                    std::to_string(description_.dims[2]) + " slices");
  for (uint64_t i = 0; i < written_.size(); ++i)
    if (!written_[i]) fail(path_, "internal: brick " + std::to_string(i) + " never written");
  if (!slice_mode_ && !brick_mode_) fail(path_, "no voxels were written");

  std::vector<uint8_t> table(entries_.size() * kBrickEntrySize);
  for (uint64_t i = 0; i < entries_.size(); ++i) encode_brick_entry(entries_[i], table.data() + i * kBrickEntrySize);
  output_.pad_to(kTableAlignment);
  VolumeHeader h;
  h.type = description_.type;
  h.brick_edge = description_.brick_edge;
  h.dims = description_.dims;
  h.spacing = description_.spacing;
  h.origin = description_.origin;
  h.value_min = statistics_->min;
  h.value_max = statistics_->max;
  h.value_mean = statistics_->count ? double(statistics_->sum / statistics_->count) : 0.0;
  h.brick_count = entries_.size();
  h.brick_table_offset = output_.append(table.data(), table.size());
  h.brick_table_bytes = table.size();
  h.brick_table_crc = crc32(table.data(), table.size());
  if (description_.quantized) {
    h.flags |= kFlagQuantized;
    h.quantization_scale = description_.quantization_scale;
    h.quantization_offset = description_.quantization_offset;
  }
  h.file_size = output_.size();
  uint8_t header[kVolumeHeaderSize];
  encode_volume_header(h, header);
  output_.write_at(0, header, sizeof header);
  output_.commit();
  finished_ = true;
}

void write_volume(const std::string& path, const VolumeDescription& description, const void* voxels) {
  VolumeWriter writer(path, description);
  writer.write_slices(voxels, description.dims[2]);
  writer.finish();
}

}  // namespace matryoshka
