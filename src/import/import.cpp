// Format detection and dispatch to the importers.
#include "import/import.h"

#include <algorithm>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "volume/volume.h"

namespace matryoshka {

std::optional<ImportFormat> parse_import_format(const std::string& name) {
  if (name == "raw") return ImportFormat::raw;
  if (name == "nrrd" || name == "nhdr") return ImportFormat::nrrd;
  if (name == "voreen" || name == "dat") return ImportFormat::voreen;
  if (name == "vdb" || name == "openvdb") return ImportFormat::vdb;
  if (name == "hdf5" || name == "h5") return ImportFormat::hdf5;
  if (name == "auto") return ImportFormat::automatic;
  return std::nullopt;
}

const char* import_format_name(ImportFormat format) {
  switch (format) {
    case ImportFormat::automatic: return "auto";
    case ImportFormat::raw: return "raw";
    case ImportFormat::nrrd: return "nrrd";
    case ImportFormat::voreen: return "voreen";
    case ImportFormat::vdb: return "vdb";
    case ImportFormat::hdf5: return "hdf5";
  }
  return "?";
}

ImportFormat detect_import_format(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) fail(path, "no such file");
  std::ifstream in(path, std::ios::binary);
  char head[16] = {0};
  in.read(head, sizeof head);
  const auto got = in.gcount();
  if (got >= 4 && std::memcmp(head, "NRRD", 4) == 0) return ImportFormat::nrrd;
  static const unsigned char hdf5_signature[8] = {0x89, 'H', 'D', 'F', '\r', '\n', 0x1a, '\n'};
  if (got >= 8 && std::memcmp(head, hdf5_signature, 8) == 0) return ImportFormat::hdf5;
  // OpenVDB files start with the 64-bit magic 0x56444220 ("VDB " little-endian).
  if (got >= 8 && static_cast<unsigned char>(head[0]) == 0x20 && head[1] == 'B' && head[2] == 'D' && head[3] == 'V')
    return ImportFormat::vdb;
  std::string extension = std::filesystem::path(path).extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(), ::tolower);
  if (extension == ".nhdr" || extension == ".nrrd") return ImportFormat::nrrd;
  if (extension == ".vdb") return ImportFormat::vdb;
  if (extension == ".h5" || extension == ".hdf5" || extension == ".hdf" || extension == ".he5")
    return ImportFormat::hdf5;
  if (extension == ".dat") {
    // Voreen .dat headers are text with "ObjectFileName:"; the lobster's .dat is headerless raw.
    std::string text(head, static_cast<size_t>(got));
    if (text.find("Object") != std::string::npos || text.find("Resolution") != std::string::npos)
      return ImportFormat::voreen;
  }
  return ImportFormat::raw;
}

ImportFormat import_format_of(const std::string& input, const ImportOptions& options) {
  return options.format == ImportFormat::automatic ? detect_import_format(input) : options.format;
}

ImportReport import_volume(const std::string& input, const std::string& output, const ImportOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  ImportReport report;
  report.input = input;
  report.output = output;
  report.format = import_format_of(input, options);
  switch (report.format) {
    case ImportFormat::raw: import_raw(input, output, options); break;
    case ImportFormat::nrrd: import_nrrd(input, output, options); break;
    case ImportFormat::voreen: import_voreen(input, output, options); break;
    case ImportFormat::vdb: import_vdb(input, output, options); break;
    case ImportFormat::hdf5: import_hdf5(input, output, options); break;
    case ImportFormat::automatic: break;
  }
  Volume result(output);
  report.dims = result.dims();
  report.type = result.type();
  report.bytes_written = result.file_size();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace matryoshka
