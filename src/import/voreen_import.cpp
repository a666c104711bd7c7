// Voreen .dat: a small text header ("ObjectFileName:", "Resolution:", "SliceThickness:", "Format:")
// beside a raw file.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "core/error.h"
#include "import/import.h"
#include "import/raw_import.h"

namespace matryoshka {

void import_voreen(const std::string& input, const std::string& output, const ImportOptions& options) {
  std::ifstream in(input);
  if (!in) fail(input, "cannot open");
  std::map<std::string, std::string> fields;
  std::string line;
  int lines = 0;
  while (std::getline(in, line) && lines++ < 1000) {
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    std::string key = line.substr(0, colon);
    std::string value = line.substr(colon + 1);
    auto trim = [](std::string s) {
      const auto b = s.find_first_not_of(" \t\r");
      if (b == std::string::npos) return std::string();
      return s.substr(b, s.find_last_not_of(" \t\r") - b + 1);
    };
    fields[trim(key)] = trim(value);
  }
  auto need = [&](const std::string& key) -> const std::string& {
    auto it = fields.find(key);
    if (it == fields.end()) fail(input, "Voreen header has no '" + key + "' field");
    return it->second;
  };
  VolumeDescription d;
  {
    std::istringstream r(need("Resolution"));
    for (int a = 0; a < 3; ++a) {
      long long v = 0;
      if (!(r >> v) || v < 1 || uint64_t(v) > kMaxAxis)
        fail(input, "field 'Resolution': expected three positive integers, found '" + need("Resolution") + "'");
      d.dims[a] = uint64_t(v);
    }
  }
  if (fields.count("SliceThickness")) {
    std::istringstream r(fields["SliceThickness"]);
    for (int a = 0; a < 3; ++a) {
      double v = 1;
      if (!(r >> v) || !(v > 0 && std::isfinite(v)))
        fail(input, "field 'SliceThickness': expected three positive numbers, found '" + fields["SliceThickness"] + "'");
      d.spacing[a] = v;
    }
  }
  const std::string format = need("Format");
  std::optional<VoxelType> type;
  if (format == "UCHAR") type = VoxelType::u8;
  else if (format == "USHORT" || format == "USHORT_12") type = VoxelType::u16;
  else if (format == "SHORT") type = VoxelType::i16;
  else if (format == "FLOAT") type = VoxelType::f32;
  else if (format == "DOUBLE") type = VoxelType::f64;
  if (!type) fail(input, "field 'Format': expected UCHAR, USHORT, SHORT, FLOAT or DOUBLE, found '" + format + "'");
  d.type = *type;
  if (options.spacing) d.spacing = *options.spacing;
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;
  validate_description(d, output);
  const std::filesystem::path object(need("ObjectFileName"));
  const std::string data_path =
      object.is_absolute() ? object.string() : (std::filesystem::path(input).parent_path() / object).string();
  const uint64_t bytes = checked_multiply(
      checked_multiply(checked_multiply(d.dims[0], d.dims[1], "voxels"), d.dims[2], "voxels"), voxel_size(d.type),
      "bytes");
  auto source = open_file_source(data_path, 0, bytes);
  import_raw_stream(*source, d.type, false, output, d);
}

}  // namespace matryoshka
