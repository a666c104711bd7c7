#include "volume/volume_info.h"

namespace matryoshka {

nlohmann::json describe_volume(const Volume& volume) {
  const VolumeHeader& h = volume.header();
  uint64_t raw = 0, zstd = 0, stored = 0;
  for (uint64_t i = 0; i < h.brick_count; ++i) {
    const BrickEntry e = volume.brick_entry(i);
    (e.encoding == BrickEncoding::zstd ? zstd : raw) += 1;
    stored += e.stored_bytes;
  }
  nlohmann::json j;
  j["kind"] = "volume";
  j["path"] = volume.path();
  j["format_version"] = std::to_string(h.version_major) + "." + std::to_string(h.version_minor);
  j["dims"] = {h.dims[0], h.dims[1], h.dims[2]};
  j["type"] = voxel_type_name(h.type);
  j["spacing"] = {h.spacing[0], h.spacing[1], h.spacing[2]};
  j["origin"] = {h.origin[0], h.origin[1], h.origin[2]};
  j["min"] = h.value_min;
  j["max"] = h.value_max;
  j["mean"] = h.value_mean;
  j["bytes"] = volume.file_size();
  j["voxels"] = volume.voxel_count();
  j["cells"] = volume.cell_count();
  j["brick_edge"] = h.brick_edge;
  j["bricks"] = h.brick_count;
  j["bricks_raw"] = raw;
  j["bricks_zstd"] = zstd;
  j["brick_bytes_stored"] = stored;
  j["quantized"] = (h.flags & kFlagQuantized) != 0;
  if (h.flags & kFlagQuantized) {
    j["quantization_scale"] = h.quantization_scale;
    j["quantization_offset"] = h.quantization_offset;
  }
  return j;
}

}  // namespace matryoshka
