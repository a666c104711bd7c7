// Raw import: the slice loop shared by raw, NRRD and Voreen inputs.
#include "import/raw_import.h"

#include <algorithm>
#include <filesystem>
#include <vector>

#include "core/error.h"
#include "core/progress.h"
#include "import/import.h"

namespace matryoshka {

namespace {
void swap_bytes(uint8_t* data, uint64_t count, uint32_t size) {
  for (uint64_t i = 0; i < count; ++i) std::reverse(data + i * size, data + (i + 1) * size);
}
}  // namespace

void import_raw_stream(ByteSource& source, VoxelType input_type, bool big_endian, const std::string& output,
                       const VolumeDescription& description) {
  if (input_type != description.type) fail(source.path(), "internal: raw import cannot convert types");
  const uint64_t slice_voxels = description.dims[0] * description.dims[1];
  const uint32_t size = voxel_size(input_type);
  VolumeWriter writer(output, description);  // refuses a volume larger than the free disk first
  std::vector<uint8_t> slice(slice_voxels * size);
  Progress progress("import " + source.path(), description.dims[2]);
  for (uint64_t z = 0; z < description.dims[2]; ++z) {
    source.read_exactly(slice.data(), slice.size());
    if (big_endian && size > 1) swap_bytes(slice.data(), slice_voxels, size);
    writer.write_slices(slice.data(), 1);
    progress.advance();
  }
  source.finish();
  writer.finish();
}

void import_raw(const std::string& input, const std::string& output, const ImportOptions& options) {
  if (!options.dims) fail(input, "raw input needs --dims X Y Z");
  if (!options.type) fail(input, "raw input needs --type u8|u16|i16|f32|f64");
  VolumeDescription d;
  d.dims = *options.dims;
  d.type = *options.type;
  if (options.spacing) d.spacing = *options.spacing;
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;
  validate_description(d, output);
  uint64_t needed = 0;
  if (__builtin_mul_overflow(d.dims[0] * d.dims[1] * d.dims[2], uint64_t(voxel_size(d.type)), &needed))
    fail(input, "--dims " + std::to_string(d.dims[0]) + " " + std::to_string(d.dims[1]) + " " + std::to_string(d.dims[2]) +
                    " of " + voxel_type_name(d.type) + " is more than 2^64 bytes");
  // Headerless data carry no size of their own: a file longer than --dims/--type/--skip describe is
  // as surely a mistake as a shorter one (open_file_source refuses the shorter).
  std::error_code ec;
  const uint64_t file_bytes = std::filesystem::file_size(input, ec);
  if (!ec && file_bytes > options.skip_bytes && file_bytes - options.skip_bytes > needed)
    fail(input, "file has " + std::to_string(file_bytes) + " bytes; --dims and --type describe " +
                    std::to_string(needed) + " bytes of voxels after byte " + std::to_string(options.skip_bytes) +
                    " (wrong dims, type or skip?)");
  auto source = open_file_source(input, options.skip_bytes, needed);
  import_raw_stream(*source, d.type, options.big_endian, output, d);
}

}  // namespace matryoshka
