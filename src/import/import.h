// Turning foreign files into our volume format. Each importer reads its input in bounded memory
// and feeds VolumeWriter; this header is the one entry point the CLI calls.
#pragma once
#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/isolation.h"
#include "volume/volume_writer.h"

namespace matryoshka {

enum class ImportFormat { automatic, raw, nrrd, voreen, vdb, hdf5 };
std::optional<ImportFormat> parse_import_format(const std::string& name);
const char* import_format_name(ImportFormat format);
// Guesses from the extension, then from the first bytes (NRRD magic, HDF5 signature, VDB magic).
ImportFormat detect_import_format(const std::string& path);

// What the OpenVDB and HDF5 importers did, for tests and benchmarks (ImportOptions::statistics).
struct ImportStatistics {
  uint64_t peak_buffer_bytes = 0;  // most bytes of importer-held voxel buffers alive at once
  uint64_t planned_budget = 0;     // the memory budget the importer planned against
  uint64_t reads = 0;              // hyperslab reads (HDF5) or brick batches (OpenVDB)
  uint64_t most_chunks_per_read = 0;  // HDF5: most dataset chunks one read touched (0: contiguous)
  std::string object;              // the grid or dataset imported
  std::string source_type;         // e.g. "float", "vec3s", "u64 little-endian"
  double source_min = 0, source_max = 0;  // quantisation range used (OpenVDB u8/u16 output)
};

struct ImportOptions {
  ImportFormat format = ImportFormat::automatic;
  // Output layout.
  uint32_t brick_edge = kDefaultBrickEdge;
  BrickEncoding encoding = BrickEncoding::raw;
  int zstd_level = 3;
  uint64_t memory_budget = 1ull << 30;  // bytes the importer may hold at once
  // Headerless raw input.
  std::optional<Dims> dims;
  std::optional<VoxelType> type;  // raw: the input type; vdb: the output type
  bool big_endian = false;
  std::optional<std::array<double, 3>> spacing;  // overrides what the file says
  uint64_t skip_bytes = 0;
  // OpenVDB.
  std::string grid;  // empty = the only scalar grid, or an error listing them
  std::optional<std::array<int64_t, 6>> bbox;  // inclusive index box x0 y0 z0 x1 y1 z1
  std::optional<std::array<double, 2>> range;  // quantisation range for u8/u16 output
  bool magnitude = false;                      // vec3 grids: convert |v|
  bool force = false;  // import an absurdly sparse active box anyway (see check in openvdb_import)
  // HDF5.
  std::string dataset;
  bool order_xyz = false;  // first HDF5 axis is x (default: last axis is x)
  std::optional<uint64_t> index;  // 4D datasets: the component / time index
  // When set, the OpenVDB and HDF5 importers report what they did here.
  ImportStatistics* statistics = nullptr;
};

struct ImportReport {
  std::string input, output;
  ImportFormat format = ImportFormat::automatic;
  Dims dims{0, 0, 0};
  VoxelType type = VoxelType::u8;
  uint64_t bytes_written = 0;
  double seconds = 0;
};

ImportReport import_volume(const std::string& input, const std::string& output, const ImportOptions& options);
// The format `options` reads `input` as: the one it names, or else the one detected.
ImportFormat import_format_of(const std::string& input, const ImportOptions& options);
// Whether the format's reader (libhdf5, OpenVDB) is not hardened against hostile files, so the CLI
// and the Python module run it through import_volume_in_child.
inline bool import_reader_needs_child(ImportFormat format) {
  return format == ImportFormat::vdb || format == ImportFormat::hdf5;
}

// import_volume in a child process under `limits` (core/isolation.h), for readers that can crash
// or hang on hostile files (libhdf5, OpenVDB): `program` is the matryoshka executable, run as
// `program` + import_arguments(...). A crash, hang or error there is an Error naming the file
// (the child's own message and exit code when it has one); the child's progress drives a
// Progress meter on the calling thread. `options.statistics` is not filled in (another process).
ImportReport import_volume_in_child(const std::string& program, const std::string& input, const std::string& output,
                                    const ImportOptions& options, const IsolationLimits& limits, int threads = 0);
// The limits `import` gives its child: `seconds` of wall clock (0 = none) and a data limit past
// what the budget and this machine's free memory can explain (a runaway allocation, not a big file).
IsolationLimits import_child_limits(const ImportOptions& options, double seconds);
// The `import` command line (after the program name) that runs `options` in this process with a
// JSON report on stdout and progress lines "DONE TOTAL LABEL" on fd 3.
std::vector<std::string> import_arguments(const std::string& input, const std::string& output,
                                          const ImportOptions& options, int threads = 0);

// Importer entry points (one per format, in <format>_import.cpp).
void import_raw(const std::string& input, const std::string& output, const ImportOptions& options);
void import_nrrd(const std::string& input, const std::string& output, const ImportOptions& options);
void import_voreen(const std::string& input, const std::string& output, const ImportOptions& options);
void import_vdb(const std::string& input, const std::string& output, const ImportOptions& options);
void import_hdf5(const std::string& input, const std::string& output, const ImportOptions& options);

// `matryoshka info` for foreign containers: the grids of a .vdb, the datasets of an .h5.
nlohmann::json describe_vdb(const std::string& path);
nlohmann::json describe_hdf5(const std::string& path);
bool have_vdb_support();
bool have_hdf5_support();

}  // namespace matryoshka
