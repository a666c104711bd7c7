// generate, import, info.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <optional>

#include "commands.h"
#include "core/error.h"
#include "core/output_file.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "generate/procedural.h"
#include "import/import.h"
#include "volume/volume.h"
#include "volume/volume_info.h"

namespace matryoshka {

namespace {

VoxelType voxel_type_or_fail(const std::string& name) {
  const auto type = parse_voxel_type(name);
  if (!type) throw Error("unknown voxel type '" + name + "': expected u8, u16, i16, f32 or f64", 2);
  return *type;
}

BrickEncoding encoding_or_fail(const std::string& name) {
  if (name == "raw") return BrickEncoding::raw;
  if (name == "zstd") return BrickEncoding::zstd;
  throw Error("unknown encoding '" + name + "': expected raw or zstd", 2);
}

Dims dims_or_fail(const std::vector<uint64_t>& v) {
  if (v.size() != 3) throw Error("--dims takes three numbers X Y Z", 2);
  return {v[0], v[1], v[2]};
}

void add_layout_options(CLI::App* sub, uint32_t& brick_edge, std::string& encoding, int& level) {
  sub->add_option("--brick", brick_edge, "Brick edge in cells (power of two, 2..256)")->capture_default_str();
  sub->add_option("--encoding", encoding, "Brick encoding: raw (mapped in place) or zstd")->capture_default_str();
  sub->add_option("--zstd-level", level, "zstd compression level")->capture_default_str();
}

}  // namespace

void register_volume_commands(CLI::App& app, CommandSet& commands) {
  {
    auto* sub = app.add_subcommand("generate", "Write a procedural volume (sphere, torus, marschner-lobb, noise)");
    struct Args {
      std::string field, output, type = "u8", encoding = "raw";
      std::vector<uint64_t> dims{64, 64, 64};
      uint64_t seed = 1;
      uint32_t brick = kDefaultBrickEdge;
      int level = 3, threads = 0;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("field", args->field, "sphere | torus | marschner-lobb | noise")->required();
    sub->add_option("--dims", args->dims, "Voxels along x y z")->expected(3)->capture_default_str();
    sub->add_option("--type", args->type, "u8 | u16 | i16 | f32 | f64")->capture_default_str();
    sub->add_option("--seed", args->seed, "Seed (noise)")->capture_default_str();
    sub->add_option("-o,--output", args->output, "Output volume file")->required();
    sub->add_option("--threads", args->threads, "Worker threads (0 = all cores)");
    add_layout_options(sub, args->brick, args->encoding, args->level);
    commands.add(sub, [args] {
      ThreadLimit limit(args->threads);
      GenerateOptions o;
      const auto field = parse_field(args->field);
      if (!field) throw Error("unknown field '" + args->field + "': expected sphere, torus, marschner-lobb or noise", 2);
      o.field = *field;
      o.dims = dims_or_fail(args->dims);
      o.type = voxel_type_or_fail(args->type);
      o.seed = args->seed;
      o.brick_edge = args->brick;
      o.encoding = encoding_or_fail(args->encoding);
      o.zstd_level = args->level;
      generate_volume(args->output, o);
      std::fprintf(stderr, "wrote %s\n", args->output.c_str());
      return 0;
    });
  }
  {
    auto* sub = app.add_subcommand("import", "Convert raw, NRRD, Voreen, OpenVDB or HDF5 data to a volume file");
    struct Args {
      std::string input, output, format = "auto", type, endian = "little", encoding = "raw", grid, dataset,
                                 order = "zyx";
      std::vector<uint64_t> dims;
      std::vector<double> spacing, range;
      std::vector<int64_t> bbox;
      uint64_t skip = 0, memory = 1ull << 30;
      int64_t index = -1;
      uint32_t brick = kDefaultBrickEdge;
      int level = 3, threads = 0;
      bool magnitude = false, json = false, force = false, in_process = false;
      double time_limit = 3600;
      int progress_fd = -1;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("input", args->input, "Input file")->required();
    sub->add_option("-o,--output", args->output, "Output volume file")->required();
    sub->add_option("--format", args->format, "raw | nrrd | voreen | vdb | hdf5 (default: guessed)");
    sub->add_option("--dims", args->dims, "raw: voxels along x y z")->expected(3);
    sub->add_option("--type", args->type, "raw: input type; vdb: output type (f32, u16, u8)");
    sub->add_option("--endian", args->endian, "raw: little | big")->capture_default_str();
    sub->add_option("--spacing", args->spacing, "Voxel spacing x y z (overrides the file)")->expected(3);
    sub->add_option("--skip", args->skip, "raw: header bytes to skip");
    sub->add_option("--grid", args->grid, "vdb: grid name");
    sub->add_option("--bbox", args->bbox, "vdb: index box x0 y0 z0 x1 y1 z1 (inclusive)")->expected(6);
    sub->add_option("--range", args->range, "vdb: value range lo hi mapped onto u8/u16")->expected(2);
    sub->add_flag("--magnitude", args->magnitude, "vdb: convert a vec3 grid to its magnitude");
    sub->add_flag("--force", args->force,
                  "vdb: import an active box more than 1000x its active voxels and over 1 GiB (refused by default)");
    sub->add_option("--time-limit", args->time_limit,
                    "vdb, hdf5: seconds the library's reader may take (it runs in a child process; 0 = no limit)")
        ->capture_default_str();
    sub->add_flag("--in-process", args->in_process, "vdb, hdf5: read in this process (no child, no limits)");
    // How a parent (import_volume_in_child) hears this process's progress: "DONE TOTAL LABEL" lines.
    sub->add_option("--progress-fd", args->progress_fd, "Write progress lines \"DONE TOTAL LABEL\" to this file descriptor")
        ->group("");
    sub->add_option("--dataset", args->dataset, "hdf5: dataset path, e.g. /volumes/raw");
    sub->add_option("--order", args->order, "hdf5: zyx (last axis is x, default) | xyz (first axis is x)");
    sub->add_option("--index", args->index, "hdf5: index along the 4th axis of a 4D dataset");
    sub->add_option("--memory", args->memory, "Memory budget in bytes")->capture_default_str();
    sub->add_option("--threads", args->threads, "Worker threads (0 = all cores)");
    sub->add_flag("--json", args->json, "Print a JSON report");
    add_layout_options(sub, args->brick, args->encoding, args->level);
    commands.add(sub, [args] {
      ThreadLimit limit(args->threads);
      ImportOptions o;
      const auto format = parse_import_format(args->format);
      if (!format) throw Error("unknown format '" + args->format + "': expected raw, nrrd, voreen, vdb or hdf5", 2);
      o.format = *format;
      if (!args->dims.empty()) o.dims = dims_or_fail(args->dims);
      if (!args->type.empty()) o.type = voxel_type_or_fail(args->type);
      if (args->endian != "little" && args->endian != "big") throw Error("--endian takes little or big", 2);
      o.big_endian = args->endian == "big";
      if (!args->spacing.empty()) o.spacing = std::array<double, 3>{args->spacing[0], args->spacing[1], args->spacing[2]};
      o.skip_bytes = args->skip;
      o.grid = args->grid;
      if (!args->bbox.empty())
        o.bbox = std::array<int64_t, 6>{args->bbox[0], args->bbox[1], args->bbox[2], args->bbox[3], args->bbox[4], args->bbox[5]};
      if (!args->range.empty()) o.range = std::array<double, 2>{args->range[0], args->range[1]};
      o.magnitude = args->magnitude;
      o.force = args->force;
      o.dataset = args->dataset;
      if (args->order != "zyx" && args->order != "xyz") throw Error("--order takes zyx or xyz", 2);
      o.order_xyz = args->order == "xyz";
      if (args->index >= 0) o.index = uint64_t(args->index);
      o.memory_budget = args->memory;
      o.brick_edge = args->brick;
      o.encoding = encoding_or_fail(args->encoding);
      o.zstd_level = args->level;
      // libhdf5 and OpenVDB are not hardened against hostile files: run their import in a child
      // (this program again, with --in-process) so a crash or hang there is a clean error.
      ImportReport r;
      if (!args->in_process && import_reader_needs_child(import_format_of(args->input, o))) {
        r = import_volume_in_child("/proc/self/exe", args->input, args->output, o,
                                   import_child_limits(o, args->time_limit), args->threads);
      } else {
        std::optional<Progress::ObserverScope> report_progress;
        if (args->progress_fd >= 0) {
          const int fd = args->progress_fd;
          report_progress.emplace([fd](const std::string& label, uint64_t done, uint64_t total) {
            const std::string line = std::to_string(done) + " " + std::to_string(total) + " " + label + "\n";
            if (::write(fd, line.data(), line.size()) < 0) {
              // The parent is gone or stopped listening; the import's outcome still reaches it.
            }
          });
        }
        r = import_volume(args->input, args->output, o);
      }
      if (args->json) {
        print_json({{"input", r.input}, {"output", r.output}, {"format", import_format_name(r.format)},
                    {"dims", {r.dims[0], r.dims[1], r.dims[2]}}, {"type", voxel_type_name(r.type)},
                    {"bytes", r.bytes_written}, {"seconds", r.seconds}});
      } else {
        std::fprintf(stderr, "imported %s (%s) -> %s: %llux%llux%llu %s in %.2fs\n", r.input.c_str(),
                     import_format_name(r.format), r.output.c_str(), (unsigned long long)r.dims[0],
                     (unsigned long long)r.dims[1], (unsigned long long)r.dims[2], voxel_type_name(r.type), r.seconds);
      }
      return 0;
    });
  }
}

}  // namespace matryoshka
