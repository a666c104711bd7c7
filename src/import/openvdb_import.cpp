// OpenVDB (.vdb) import: one scalar grid (or the magnitude of a vec3 grid) over its active bounding
// box or a given index box, streamed brick by brick into VolumeWriter. The only large thing held is
// the VDB tree itself; each brick is filled with copyToDense (tiles, inactive voxels and the
// background all come out as the tree defines them, so level sets keep their inside/outside sign).
//
// Supported grids: float (also half-stored), double, int32, int64; vec3s/vec3d/vec3i with
// --magnitude. Output type: f32 (default), f64, or u8/u16 quantised over --range or the grid's
// value range (all values the tree holds, background included; original = stored*scale + offset).
#include <openvdb/io/Compression.h>
#include <openvdb/io/File.h>
#include <openvdb/openvdb.h>
#include <openvdb/points/PointDataGrid.h>
#include <openvdb/tools/Dense.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <type_traits>

#include "core/disk_space.h"
#include "core/error.h"
#include "core/progress.h"
#include "import/buffer_meter.h"
#include "import/import.h"

namespace matryoshka {

namespace {

void initialize_openvdb() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

// Library messages can span lines or carry bytes read from a broken file; ours are one printable line.
std::string one_line(const std::string& text) {
  std::string s;
  for (char c : text) {
    const unsigned char u = static_cast<unsigned char>(c);
    if (u < 0x20 || u >= 0x7f) {
      if (s.empty() || s.back() != ' ') s += ' ';
    } else {
      s += c;
    }
  }
  while (!s.empty() && s.back() == ' ') s.pop_back();
  if (s.size() > 300) s = s.substr(0, 297) + "...";
  return s;
}

// Runs f, turning OpenVDB (and other library) exceptions into one-line Errors naming the file.
template <typename F>
auto guarded(const std::string& path, const std::string& what, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const Error&) {
    throw;
  } catch (const openvdb::Exception& e) {
    fail(path, what + ": " + one_line(e.what()));
  } catch (const std::bad_alloc&) {
    fail(path, what + ": out of memory (corrupted sizes or a tree too large for this machine)");
  } catch (const std::exception& e) {
    fail(path, what + ": " + one_line(e.what()));
  }
}

void check_vdb_layout(const std::string& path);

// The file exists, starts with the VDB magic and holds its grids whole, before OpenVDB sees it.
void check_vdb_file(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) fail(path, "no such file");
  if (std::filesystem::is_directory(path, ec)) fail(path, "is a directory, not an OpenVDB file");
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, "cannot open");
  unsigned char head[8] = {0};
  in.read(reinterpret_cast<char*>(head), 8);
  if (in.gcount() < 8) fail(path, "not an OpenVDB file (only " + std::to_string(in.gcount()) + " bytes)");
  uint64_t magic = 0;
  for (int i = 7; i >= 0; --i) magic = (magic << 8) | head[i];
  if ((magic & 0xffffffffull) != 0x56444220ull)
    fail(path, "not an OpenVDB file (no VDB magic 0x56444220 at byte 0)");
  in.close();
  check_vdb_layout(path);
}

// Walks the header and grid descriptors (formats of OpenVDB's Archive/File/GridDescriptor) and
// checks that every grid lies inside the file: OpenVDB itself reads truncated grids silently.
void check_vdb_layout(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  in.seekg(0, std::ios::end);
  const uint64_t size = uint64_t(in.tellg());
  in.seekg(0);
  uint64_t at = 0;
  auto corrupt = [&](const std::string& what) {
    fail(path, "corrupted or truncated OpenVDB file: " + what + " (at byte " + std::to_string(at) + " of " +
                   std::to_string(size) + ")");
  };
  auto bytes = [&](void* out, uint64_t n, const char* what) {
    if (at + n > size) corrupt(std::string("the file ends inside ") + what);
    in.read(static_cast<char*>(out), std::streamsize(n));
    if (!in) corrupt(std::string("cannot read ") + what);
    at += n;
  };
  auto u32 = [&](const char* what) {
    unsigned char b[4];
    bytes(b, 4, what);
    return uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 | uint32_t(b[3]) << 24;
  };
  auto i64 = [&](const char* what) {
    unsigned char b[8];
    bytes(b, 8, what);
    uint64_t v = 0;
    for (int i = 7; i >= 0; --i) v = (v << 8) | b[i];
    return int64_t(v);
  };
  auto text = [&](const char* what) {
    const uint32_t n = u32(what);
    if (n > size - std::min(size, at)) corrupt(std::string("impossible length of ") + what);
    std::string s(n, '\0');
    if (n) bytes(s.data(), n, what);
    return s;
  };
  auto skip = [&](uint64_t n, const char* what) {
    if (at + n > size) corrupt(std::string("the file ends inside ") + what);
    in.seekg(std::streamoff(n), std::ios::cur);
    at += n;
  };
  skip(8, "the magic number");
  const uint32_t version = u32("the file version");
  if (version < 222 || version > 300) return;  // older layouts: leave it to OpenVDB
  skip(8, "the library version");
  char offsets = 0;
  bytes(&offsets, 1, "the header");
  skip(36, "the file UUID");
  const uint32_t metadata = u32("the file metadata count");
  if (metadata > size) corrupt("impossible file metadata count");
  for (uint32_t i = 0; i < metadata; ++i) {
    text("a metadata name");
    text("a metadata type");
    skip(u32("a metadata size"), "a metadata value");
  }
  if (!offsets) return;
  const uint32_t grids = u32("the grid count");
  if (grids > size) corrupt("impossible grid count");
  for (uint32_t i = 0; i < grids; ++i) {
    const std::string name = one_line(text("a grid name"));
    text("a grid type");
    text("a grid's instance parent");
    const int64_t grid_pos = i64("a grid offset"), block_pos = i64("a grid offset"), end_pos = i64("a grid offset");
    if (grid_pos < int64_t(at) || block_pos < grid_pos || end_pos < block_pos)
      corrupt("grid '" + name + "' has inconsistent offsets");
    if (uint64_t(end_pos) > size)
      fail(path, "truncated OpenVDB file: grid '" + name + "' ends at byte " + std::to_string(end_pos) +
                     " but the file has only " + std::to_string(size) + " bytes");
    in.seekg(end_pos);
    at = uint64_t(end_pos);
  }
}

enum class GridKind { scalar, vec3, points, other };

GridKind kind_of(const openvdb::GridBase& g) {
  if (g.isType<openvdb::FloatGrid>() || g.isType<openvdb::DoubleGrid>() || g.isType<openvdb::Int32Grid>() ||
      g.isType<openvdb::Int64Grid>())
    return GridKind::scalar;
  if (g.isType<openvdb::Vec3SGrid>() || g.isType<openvdb::Vec3DGrid>() || g.isType<openvdb::Vec3IGrid>())
    return GridKind::vec3;
  if (g.isType<openvdb::points::PointDataGrid>()) return GridKind::points;
  return GridKind::other;
}

std::string grid_class_name(const openvdb::GridBase& g) {
  return openvdb::GridBase::gridClassToString(g.getGridClass());
}

// "density (float, fog volume)", for lists of grids in messages.
std::string grid_label(const openvdb::GridBase& g) {
  std::string s = "'" + g.getName() + "' (" + g.valueType();
  const auto cls = g.getGridClass();
  if (cls != openvdb::GRID_UNKNOWN) s += ", " + grid_class_name(g);
  if (kind_of(g) == GridKind::vec3) s += ", needs --magnitude";
  if (kind_of(g) == GridKind::points) s += ", points: not importable";
  if (kind_of(g) == GridKind::other) s += ", not importable";
  return s + ")";
}

std::string grid_list(const openvdb::GridPtrVec& grids) {
  std::string s;
  for (const auto& g : grids) s += (s.empty() ? "" : ", ") + grid_label(*g);
  return s.empty() ? "(none)" : s;
}

template <typename V>
double to_double(const V& v) {
  if constexpr (std::is_arithmetic_v<V>) {
    return double(v);
  } else {
    const double a = double(v[0]), b = double(v[1]), c = double(v[2]);
    return std::sqrt(a * a + b * b + c * c);
  }
}

nlohmann::json background_json(const openvdb::GridBase& g) {
  using namespace openvdb;
  if (auto p = dynamic_cast<const FloatGrid*>(&g)) return p->background();
  if (auto p = dynamic_cast<const DoubleGrid*>(&g)) return p->background();
  if (auto p = dynamic_cast<const Int32Grid*>(&g)) return p->background();
  if (auto p = dynamic_cast<const Int64Grid*>(&g)) return p->background();
  if (auto p = dynamic_cast<const BoolGrid*>(&g)) return p->background();
  auto vec = [](const auto& v) { return nlohmann::json::array({v[0], v[1], v[2]}); };
  if (auto p = dynamic_cast<const Vec3SGrid*>(&g)) return vec(p->background());
  if (auto p = dynamic_cast<const Vec3DGrid*>(&g)) return vec(p->background());
  if (auto p = dynamic_cast<const Vec3IGrid*>(&g)) return vec(p->background());
  return nullptr;
}

// Every value the tree can produce inside any box: its voxels (active or not), its tiles and the
// background (negated too, for level sets, whose inside is -background).
template <typename GridT>
std::array<double, 2> tree_value_range(const GridT& grid) {
  double lo = to_double(grid.background()), hi = lo;
  if (grid.getGridClass() == openvdb::GRID_LEVEL_SET) {
    lo = std::min(lo, -hi);
    hi = std::max(hi, -lo);
  }
  for (auto it = grid.tree().cbeginValueAll(); it; ++it) {
    const double v = to_double(*it);
    if (!std::isfinite(v)) return {v, v};
    lo = v < lo ? v : lo;
    hi = v > hi ? v : hi;
  }
  return {lo, hi};
}

struct Conversion {
  VoxelType type = VoxelType::f32;
  bool quantized = false;
  double scale = 1, offset = 0, code_max = 0;
};

template <typename Out>
void store_value(double v, const Conversion& c, Out* out) {
  if constexpr (std::is_floating_point_v<Out>) {
    *out = Out(v);
  } else {
    double code = std::nearbyint((v - c.offset) / c.scale);
    if (!(code >= 0)) code = 0;  // also NaN
    if (code > c.code_max) code = c.code_max;
    *out = Out(code);
  }
}

struct GridImport {
  std::string input, output, name;
  openvdb::CoordBBox box;
  Conversion conversion;
  const ImportOptions* options = nullptr;
};

template <typename GridT>
void convert_grid(const GridT& grid, const GridImport& job) {
  using V = typename GridT::ValueType;
  const ImportOptions& options = *job.options;
  Conversion conversion = job.conversion;

  VolumeDescription d;
  const openvdb::Coord dim = job.box.dim();
  for (int a = 0; a < 3; ++a) {
    if (dim[a] <= 0 || uint64_t(dim[a]) > kMaxAxis)
      fail(job.input, "grid '" + job.name + "': box extent " + std::to_string(dim[a]) + " along axis " +
                          std::to_string(a) + " is out of range");
    d.dims[a] = uint64_t(dim[a]);
  }
  const openvdb::Vec3d voxel = grid.transform().voxelSize();
  const openvdb::Vec3d origin = grid.transform().indexToWorld(job.box.min());
  for (int a = 0; a < 3; ++a) {
    d.spacing[a] = voxel[a];
    d.origin[a] = origin[a];
  }
  if (options.spacing) d.spacing = *options.spacing;
  d.type = conversion.type;
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;

  ImportStatistics* stats = options.statistics;
  if (conversion.quantized) {
    std::array<double, 2> range;
    if (options.range) {
      range = *options.range;
    } else {
      range = tree_value_range(grid);
      if (!std::isfinite(range[0]) || !std::isfinite(range[1]))
        fail(job.input, "grid '" + job.name + "' holds non-finite values (NaN or Inf); pass --range lo hi");
    }
    conversion.code_max = conversion.type == VoxelType::u8 ? 255.0 : 65535.0;
    conversion.offset = range[0];
    conversion.scale = range[1] > range[0] ? (range[1] - range[0]) / conversion.code_max : 1.0;
    d.quantized = true;
    d.quantization_scale = conversion.scale;
    d.quantization_offset = conversion.offset;
    if (stats) {
      stats->source_min = range[0];
      stats->source_max = range[1];
    }
  }
  validate_description(d, job.output);

  VolumeWriter writer(job.output, d);
  const BrickGrid& bricks = writer.grid();
  const uint64_t count = bricks.brick_count();
  const uint64_t out_size = voxel_size(d.type);
  uint64_t brick_voxels_max = 1;
  for (int a = 0; a < 3; ++a) brick_voxels_max *= std::min<uint64_t>(d.dims[a], uint64_t(bricks.edge) + 1);
  // A batch of bricks is filled in parallel, then written in order; its size follows the budget.
  const uint64_t per_brick = brick_voxels_max * (out_size + sizeof(V));
  const uint64_t batch = std::clamp<uint64_t>(options.memory_budget / 2 / std::max<uint64_t>(per_brick, 1), 1,
                                              std::min<uint64_t>(count, 64));
  BufferMeter meter;
  MeteredBuffer<uint8_t> out(meter, batch * brick_voxels_max * out_size);
  Progress progress("import " + job.input, count);
  uint64_t reads = 0;
  for (uint64_t first = 0; first < count; first += batch) {
    const uint64_t n = std::min(batch, count - first);
    tbb::parallel_for(uint64_t(0), n, [&](uint64_t i) {
      const auto c = bricks.coords(first + i);
      const auto e = bricks.extent(c[0], c[1], c[2]);
      const auto o = bricks.origin(c[0], c[1], c[2]);
      const openvdb::Coord lo = job.box.min() + openvdb::Coord(int(o[0]), int(o[1]), int(o[2]));
      const openvdb::Coord hi = lo + openvdb::Coord(int(e[0]) - 1, int(e[1]) - 1, int(e[2]) - 1);
      const uint64_t voxels = uint64_t(e[0]) * e[1] * e[2];
      MeteredBuffer<V> source(meter, voxels);
      openvdb::tools::Dense<V, openvdb::tools::LayoutXYZ> dense(openvdb::CoordBBox(lo, hi), source.data());
      openvdb::tools::copyToDense(grid.tree(), dense, /*serial=*/true);
      dispatch_voxel_type(d.type, [&](auto tag) {
        using Out = decltype(tag);
        Out* target = reinterpret_cast<Out*>(out.data() + i * brick_voxels_max * out_size);
        for (uint64_t k = 0; k < voxels; ++k) {
          const double value = to_double(source[k]);
          if (!std::isfinite(value)) {
            const openvdb::Coord at = lo + openvdb::Coord(int(k % e[0]), int(k / e[0] % e[1]), int(k / (uint64_t(e[0]) * e[1])));
            fail(job.input, "grid '" + job.name + "' holds " + std::to_string(value) + " at index (" +
                                std::to_string(at[0]) + ", " + std::to_string(at[1]) + ", " + std::to_string(at[2]) +
                                "): NaN and Inf voxels are refused");
          }
          store_value<Out>(value, conversion, target + k);
        }
      });
    });
    for (uint64_t i = 0; i < n; ++i) {
      const auto c = bricks.coords(first + i);
      writer.write_brick(c[0], c[1], c[2], out.data() + i * brick_voxels_max * out_size);
    }
    ++reads;
    progress.advance(n);
  }
  writer.finish();
  progress.finish();
  if (stats) {
    stats->peak_buffer_bytes = meter.peak();
    stats->planned_budget = options.memory_budget;
    stats->reads = reads;
    stats->object = job.name;
    stats->source_type = grid.valueType();
  }
}

template <typename GridT>
bool try_convert(const openvdb::GridBase::Ptr& grid, const GridImport& job) {
  auto typed = openvdb::GridBase::grid<GridT>(grid);
  if (!typed) return false;
  convert_grid(*typed, job);
  return true;
}

Conversion output_conversion(const std::string& input, const ImportOptions& options) {
  Conversion c;
  c.type = options.type.value_or(VoxelType::f32);
  if (c.type == VoxelType::i16)
    fail(input, "--type i16 is not an OpenVDB output type (use f32, f64, u16 or u8)");
  c.quantized = c.type == VoxelType::u8 || c.type == VoxelType::u16;
  if (options.range) {
    if (!c.quantized) fail(input, "--range applies to u8/u16 output (--type u8|u16)");
    const auto& r = *options.range;
    if (!(std::isfinite(r[0]) && std::isfinite(r[1]) && r[0] < r[1]))
      fail(input, "--range lo hi needs finite values with lo < hi");
  }
  return c;
}

}  // namespace

bool have_vdb_support() { return true; }

nlohmann::json describe_vdb(const std::string& path) {
  check_vdb_file(path);
  initialize_openvdb();
  return guarded(path, "cannot read OpenVDB file", [&] {
    openvdb::io::File file(path);
    file.open(/*delayLoad=*/true);  // topology only: leaf values stay on disk
    nlohmann::json j;
    j["kind"] = "vdb";
    j["path"] = path;
    j["file_version"] = file.fileVersion();
    j["library_version"] = std::to_string(file.libraryVersion().first) + "." +
                           std::to_string(file.libraryVersion().second);
    j["compression"] = openvdb::io::compressionToString(file.compression());
    nlohmann::json grids = nlohmann::json::array();
    const auto all = file.getGrids();
    for (const auto& g : *all) {
      nlohmann::json e;
      e["name"] = g->getName();
      e["value_type"] = g->valueType();
      e["class"] = grid_class_name(*g);
      e["active_voxels"] = g->activeVoxelCount();
      const openvdb::CoordBBox b = g->evalActiveVoxelBoundingBox();
      if (b.empty()) e["active_bbox"] = nullptr;
      else
        e["active_bbox"] = {{b.min()[0], b.min()[1], b.min()[2]}, {b.max()[0], b.max()[1], b.max()[2]}};
      const openvdb::Vec3d v = g->voxelSize();
      e["voxel_size"] = {v[0], v[1], v[2]};
      const openvdb::Vec3d o = g->transform().indexToWorld(openvdb::Coord(0, 0, 0));
      e["index_origin"] = {o[0], o[1], o[2]};  // world position of index (0,0,0)
      e["linear_transform"] = g->transform().isLinear();
      e["background"] = background_json(*g);
      e["saved_as_half"] = g->saveFloatAsHalf();
      const GridKind kind = kind_of(*g);
      e["importable"] = kind == GridKind::scalar ? "yes" : kind == GridKind::vec3 ? "with --magnitude" : "no";
      grids.push_back(e);
    }
    file.close();
    j["grids"] = grids;
    return j;
  });
}

// A few flipped bits in a sparse grid can place one voxel far away: the active bounding box then
// spans thousands of voxels per axis around a handful of active ones. Refuse a dense box more than
// 1000 times the active voxels and over 1 GiB unless the user asked for it (--bbox or --force).
void check_sparse_box(const std::string& input, const std::string& label, const openvdb::CoordBBox& box,
                      uint64_t active, uint64_t voxel_bytes, bool force) {
  const openvdb::Coord dim = box.dim();
  const unsigned __int128 voxels = (unsigned __int128)uint64_t(dim[0]) * uint64_t(dim[1]) * uint64_t(dim[2]);
  const unsigned __int128 bytes = voxels * voxel_bytes;
  if (force || bytes <= (unsigned __int128)(1) << 30 || voxels <= (unsigned __int128)active * 1000) return;
  const uint64_t shown = bytes > UINT64_MAX ? UINT64_MAX : uint64_t(bytes);
  fail(input, label + ": the active bounding box " + std::to_string(dim[0]) + " x " + std::to_string(dim[1]) + " x " +
                  std::to_string(dim[2]) + " (" + human_bytes(shown) + " dense) holds only " + std::to_string(active) +
                  " active voxels (a corrupt or very sparse grid); pass --bbox x0 y0 z0 x1 y1 z1 for the region "
                  "you want, or --force to import the whole box");
}

void import_vdb(const std::string& input, const std::string& output, const ImportOptions& options) {
  check_vdb_file(input);
  initialize_openvdb();
  GridImport job;
  job.input = input;
  job.output = output;
  job.options = &options;
  job.conversion = output_conversion(input, options);

  openvdb::io::File file(input);
  guarded(input, "cannot read OpenVDB file", [&] { file.open(/*delayLoad=*/false); });
  const openvdb::GridPtrVecPtr metadata =
      guarded(input, "cannot read OpenVDB grid descriptors", [&] { return file.readAllGridMetadata(); });
  if (metadata->empty()) fail(input, "the file holds no grids");

  // Which grid.
  openvdb::GridBase::Ptr chosen;
  if (!options.grid.empty()) {
    for (const auto& g : *metadata)
      if (g->getName() == options.grid) chosen = g;
    if (!chosen) fail(input, "no grid named '" + options.grid + "'; grids: " + grid_list(*metadata));
  } else if (metadata->size() == 1) {
    chosen = metadata->front();
  } else {
    std::vector<openvdb::GridBase::Ptr> candidates;
    for (const auto& g : *metadata)
      if (kind_of(*g) == (options.magnitude ? GridKind::vec3 : GridKind::scalar)) candidates.push_back(g);
    if (candidates.size() != 1)
      fail(input, std::to_string(metadata->size()) + " grids; choose one with --grid NAME: " + grid_list(*metadata));
    chosen = candidates.front();
  }
  job.name = chosen->getName();
  const GridKind kind = kind_of(*chosen);
  const std::string label = "grid '" + job.name + "'";
  if (kind == GridKind::points)
    fail(input, label + " is an OpenVDB points grid (" + chosen->valueType() +
                    "), not a volume; only scalar grids (float, double, int32, int64) or vec3 grids with "
                    "--magnitude can be imported");
  if (kind == GridKind::other)
    fail(input, label + " has value type '" + chosen->valueType() +
                    "', which is not importable; only scalar grids (float, double, int32, int64) or vec3 "
                    "grids with --magnitude can be");
  if (kind == GridKind::vec3 && !options.magnitude)
    fail(input, label + " holds " + chosen->valueType() +
                    " vectors; pass --magnitude to import |v|, or choose a scalar grid with --grid");
  if (kind == GridKind::scalar && options.magnitude)
    fail(input, "--magnitude applies to vec3 grids; " + label + " is a " + chosen->valueType() + " grid");
  if (!chosen->transform().isLinear())
    fail(input, label + " has a non-linear (frustum) transform, which a regular volume cannot represent");

  // Which voxels. A given box is read with a one-voxel margin (OpenVDB clips to world boxes).
  openvdb::GridBase::Ptr grid;
  if (options.bbox) {
    const auto& b = *options.bbox;
    for (int a = 0; a < 3; ++a) {
      if (b[a] > b[a + 3])
        fail(input, "--bbox: x0 y0 z0 must not exceed x1 y1 z1 (axis " + std::to_string(a) + ": " +
                        std::to_string(b[a]) + " > " + std::to_string(b[a + 3]) + ")");
      const int64_t limit = int64_t(std::numeric_limits<int32_t>::max()) - 2;
      if (b[a] < -limit || b[a + 3] > limit) fail(input, "--bbox: coordinates exceed OpenVDB's 32-bit index range");
    }
    job.box = openvdb::CoordBBox(openvdb::Coord(int(b[0]), int(b[1]), int(b[2])),
                                 openvdb::Coord(int(b[3]), int(b[4]), int(b[5])));
    openvdb::CoordBBox padded = job.box;
    padded.expand(1);
    const openvdb::BBoxd world = chosen->transform().indexToWorld(padded);
    grid = guarded(input, "cannot read " + label, [&] { return file.readGrid(job.name, world); });
  } else {
    grid = guarded(input, "cannot read " + label, [&] { return file.readGrid(job.name); });
    job.box = grid->evalActiveVoxelBoundingBox();
    if (job.box.empty())
      fail(input, label + " has no active voxels (empty active region); pass --bbox x0 y0 z0 x1 y1 z1 to import a box anyway");
    check_sparse_box(input, label, job.box, grid->activeVoxelCount(), voxel_size(job.conversion.type), options.force);
  }
  file.close();

  guarded(input, "cannot convert " + label, [&] {
    using namespace openvdb;
    if (try_convert<FloatGrid>(grid, job) || try_convert<DoubleGrid>(grid, job) ||
        try_convert<Int32Grid>(grid, job) || try_convert<Int64Grid>(grid, job) ||
        try_convert<Vec3SGrid>(grid, job) || try_convert<Vec3DGrid>(grid, job) ||
        try_convert<Vec3IGrid>(grid, job))
      return;
    fail(input, label + ": internal: unexpected grid type " + grid->type());
  });
}

}  // namespace matryoshka
