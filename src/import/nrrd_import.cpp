// NRRD (.nrrd attached, .nhdr detached): the header fields that volumes use, raw and gzip encodings.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "core/error.h"
#include "import/byte_source.h"
#include "import/import.h"
#include "import/raw_import.h"

namespace matryoshka {

namespace {

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r");
  return s.substr(b, e - b + 1);
}

std::vector<std::string> words(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  std::string w;
  while (in >> w) out.push_back(w);
  return out;
}

double parse_number(const std::string& file, const std::string& field, const std::string& text) {
  try {
    size_t used = 0;
    const double v = std::stod(text, &used);
    if (used != text.size()) throw std::invalid_argument(text);
    return v;
  } catch (const std::exception&) {
    fail(file, "field '" + field + "': expected a number, found '" + text + "'");
  }
}

}  // namespace

void import_nrrd(const std::string& input, const std::string& output, const ImportOptions& options) {
  std::ifstream in(input, std::ios::binary);
  if (!in) fail(input, "cannot open");
  std::string line;
  std::getline(in, line);
  if (line.rfind("NRRD", 0) != 0) fail(input, "field 'magic': expected a first line 'NRRD000N', found '" + trim(line.substr(0, 16)) + "'");
  std::map<std::string, std::string> fields;
  uint64_t header_end = 0;
  while (std::getline(in, line)) {
    const std::string t = trim(line);
    if (t.empty()) {
      header_end = static_cast<uint64_t>(in.tellg());
      break;
    }
    if (t[0] == '#') continue;
    const auto colon = t.find(':');
    if (colon == std::string::npos) continue;
    // "key:=value" lines are key/value pairs, not fields.
    if (colon + 1 < t.size() && t[colon + 1] == '=') continue;
    std::string key = trim(t.substr(0, colon));
    for (auto& c : key) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    fields[key] = trim(t.substr(colon + 1));
  }
  auto need = [&](const std::string& key) -> const std::string& {
    auto it = fields.find(key);
    if (it == fields.end()) fail(input, "NRRD header has no '" + key + "' field");
    return it->second;
  };
  const auto type = parse_voxel_type(need("type"));
  if (!type) fail(input, "field 'type': expected uint8, uint16, int16, float or double, found '" + need("type") + "'");
  const std::string dimension = need("dimension");
  const auto sizes = words(need("sizes"));
  if (dimension != "3" || sizes.size() != 3)
    fail(input, "field 'dimension': expected 3 (a scalar volume), found '" + dimension + "'");
  VolumeDescription d;
  d.type = *type;
  for (int a = 0; a < 3; ++a) {
    const double v = parse_number(input, "sizes", sizes[a]);
    if (!(v >= 1 && v <= double(kMaxAxis) && v == std::floor(v)))
      fail(input, "field 'sizes': expected positive integers, found '" + need("sizes") + "'");
    d.dims[a] = static_cast<uint64_t>(v);
  }
  if (fields.count("spacings")) {
    const auto s = words(fields["spacings"]);
    if (s.size() != 3) fail(input, "field 'spacings': expected 3 values, found '" + fields["spacings"] + "'");
    for (int a = 0; a < 3; ++a) {
      const double v = s[a] == "nan" ? 1.0 : parse_number(input, "spacings", s[a]);
      if (!(v > 0 && std::isfinite(v))) fail(input, "field 'spacings': expected positive values, found '" + fields["spacings"] + "'");
      d.spacing[a] = v;
    }
  } else if (fields.count("space directions")) {
    // "(sx,0,0) (0,sy,0) (0,0,sz)": axis-aligned directions give the spacing as their lengths.
    std::string text = fields["space directions"];
    for (auto& c : text)
      if (c == '(' || c == ')' || c == ',') c = ' ';
    const auto v = words(text);
    if (v.size() == 9)
      for (int a = 0; a < 3; ++a) {
        double length = 0;
        for (int k = 0; k < 3; ++k) {
          const double x = parse_number(input, "space directions", v[3 * a + k]);
          length += x * x;
        }
        if (length > 0) d.spacing[a] = std::sqrt(length);
      }
  }
  if (fields.count("space origin")) {
    std::string text = fields["space origin"];
    for (auto& c : text)
      if (c == '(' || c == ')' || c == ',') c = ' ';
    const auto v = words(text);
    if (v.size() == 3)
      for (int a = 0; a < 3; ++a) d.origin[a] = parse_number(input, "space origin", v[a]);
  }
  if (options.spacing) d.spacing = *options.spacing;
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;
  validate_description(d, output);

  bool big_endian = false;
  if (fields.count("endian")) {
    const std::string e = fields["endian"];
    if (e == "big") big_endian = true;
    else if (e != "little") fail(input, "field 'endian': expected little or big, found '" + e + "'");
  }
  std::string encoding = fields.count("encoding") ? fields["encoding"] : "raw";
  if (encoding == "gz") encoding = "gzip";
  if (encoding != "raw" && encoding != "gzip")
    fail(input, "field 'encoding': expected raw or gzip, found '" + encoding + "'");

  std::string data_path = input;
  uint64_t offset = header_end;
  std::string data_file;
  if (fields.count("data file")) data_file = fields["data file"];
  else if (fields.count("datafile")) data_file = fields["datafile"];
  if (!data_file.empty()) {
    if (data_file.rfind("LIST", 0) == 0 || words(data_file).size() > 1)
      fail(input, "field 'data file': multi-file data ('" + data_file + "') is not supported; concatenate the slices");
    const std::filesystem::path p(data_file);
    data_path = p.is_absolute() ? data_file : (std::filesystem::path(input).parent_path() / p).string();
    offset = 0;
  } else if (header_end == 0) {
    fail(input, "attached NRRD header has no blank line before the data");
  }
  const uint64_t line_skip = fields.count("line skip") ? uint64_t(parse_number(input, "line skip", fields["line skip"])) : 0;
  int64_t byte_skip = fields.count("byte skip") ? int64_t(parse_number(input, "byte skip", fields["byte skip"])) : 0;
  const uint64_t voxels = checked_multiply(checked_multiply(d.dims[0], d.dims[1], "voxels"), d.dims[2], "voxels");
  const uint64_t bytes = checked_multiply(voxels, voxel_size(d.type), "bytes");
  if (line_skip > 0) {
    std::ifstream data(data_path, std::ios::binary);
    data.seekg(static_cast<std::streamoff>(offset));
    for (uint64_t i = 0; i < line_skip; ++i) std::getline(data, line);
    if (!data) fail(data_path, "fewer lines than 'line skip' says");
    offset = static_cast<uint64_t>(data.tellg());
  }
  std::unique_ptr<ByteSource> source;
  if (encoding == "raw") {
    if (byte_skip == -1) {
      // -1: the data are the last `bytes` bytes of the file.
      const uint64_t size = std::filesystem::file_size(data_path);
      if (size < bytes) fail(data_path, "file is shorter than the " + std::to_string(bytes) + " data bytes the header describes");
      offset = size - bytes;
    } else {
      offset += static_cast<uint64_t>(byte_skip);
    }
    source = open_file_source(data_path, offset, bytes);
  } else {
    source = open_gzip_source(data_path, offset);
    if (byte_skip > 0) source->skip(static_cast<uint64_t>(byte_skip));
  }
  import_raw_stream(*source, d.type, big_endian, output, d);
}

}  // namespace matryoshka
