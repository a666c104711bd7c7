// HDF5 import through the C API: one 3D dataset (or one index of a 4D one), any integer or float
// type and byte order (HDF5 converts into a native memory type), read in chunk-aligned slabs that
// fit ImportOptions::memory_budget and written brick by brick.
//
// Axes. Default (zyx): the LAST (fastest) HDF5 axis is x, so (z, y, x) datasets such as CREMI come
// out unchanged. --order xyz: the FIRST axis is x (openPMD "C"-ordered meshes with axisLabels x,y,z);
// the importer transposes while cutting bricks, never holding more than its window.
// 4D: the component/time axis is whichever end axis is shorter (the first on ties), i.e. (c,z,y,x)
// or (z,y,x,c); --index picks the entry (optional when that axis has extent 1).
//
// Types (lossless where possible): u8 -> u8; i8 -> i16; u16 -> u16; i16 -> i16;
// u32, i32 -> f64 (exact); u64, i64 -> f64 when every value has |v| <= 2^53 (else refused, naming the
// first value that is not exact); f16, f32 -> f32; f64 -> f64; wider floats -> f64 (rounded).
// NaN/Inf, strings, compounds, enums and other classes are refused; --type is refused (the output
// type always follows the dataset).
//
// Spacing: --spacing, else the first of element_size_um, resolution, gridSpacing found on the dataset
// or its parent groups (values per dataset axis, mapped to x,y,z with the axis order). Origin: the
// openPMD gridGlobalOffset (+ position * spacing) when present.
//
// Memory. The window holds E + T planes of the slowest spatial axis (E = brick edge, T = planes per
// read, a multiple of the chunk extent so each chunk is decompressed once) over a column of brick
// rows along y; when even one full-width column does not fit the budget, columns narrow to fewer
// brick rows (chunks on a column border are then read twice). HDF5 keeps a one-chunk cache (so
// each chunk is one pread) plus its conversion buffer; both count against the budget. Unfiltered
// chunked datasets whose chunk layers exceed the budget fall back to plane-wise reads, no cache.
// A read is cut at chunk borders so no H5Dread touches more than a few hundred chunks: libhdf5
// keeps per-chunk bookkeeping for every chunk of a read, and that too counts against the budget.
// Bricks are cut from the window in parallel and written with VolumeWriter::write_brick.
#include <hdf5.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <limits>
#include <mutex>

#include "core/error.h"
#include "core/progress.h"
#include "import/buffer_meter.h"
#include "import/import.h"

namespace matryoshka {

namespace {

// Owns one HDF5 identifier.
class Handle {
 public:
  Handle() = default;
  Handle(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  ~Handle() { reset(); }
  Handle(Handle&& o) noexcept : id_(o.id_), close_(o.close_) { o.id_ = -1; }
  Handle& operator=(Handle&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = o.id_;
      close_ = o.close_;
      o.id_ = -1;
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  hid_t get() const { return id_; }
  operator hid_t() const { return id_; }
  bool valid() const { return id_ >= 0; }
  void reset() {
    if (id_ >= 0 && close_) close_(id_);
    id_ = -1;
  }

 private:
  hid_t id_ = -1;
  herr_t (*close_)(hid_t) = nullptr;
};

void silence_hdf5() {
  static std::once_flag once;
  std::call_once(once, [] { H5open(); });
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);  // per thread in thread-safe builds
}

// The innermost message of HDF5's error stack (where the error was detected), then clears it.
std::string hdf5_message() {
  struct Walk {
    std::string text;
  } walk;
  H5Ewalk2(
      H5E_DEFAULT, H5E_WALK_UPWARD,
      [](unsigned n, const H5E_error2_t* e, void* data) -> herr_t {
        auto* w = static_cast<Walk*>(data);
        if (n == 0 && e) {
          std::string desc = e->desc ? e->desc : "";
          char minor[256] = {0};
          if (H5Eget_msg(e->min_num, nullptr, minor, sizeof minor) > 0 && desc.find(minor) == std::string::npos)
            desc = desc.empty() ? std::string(minor) : desc + " (" + minor + ")";
          w->text = desc;
        }
        return 0;
      },
      &walk);
  H5Eclear2(H5E_DEFAULT);
  for (auto& c : walk.text)
    if (c == '\n' || c == '\r') c = ' ';
  return walk.text.empty() ? "HDF5 error" : walk.text;
}

hid_t check(hid_t id, const std::string& file, const std::string& what) {
  if (id < 0) fail(file, what + ": " + hdf5_message());
  return id;
}
void check_status(herr_t status, const std::string& file, const std::string& what) {
  if (status < 0) fail(file, what + ": " + hdf5_message());
}

Handle open_file(const std::string& path) {
  silence_hdf5();
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) fail(path, "no such file");
  if (std::filesystem::is_directory(path, ec)) fail(path, "is a directory, not an HDF5 file");
  const htri_t is_hdf5 = H5Fis_hdf5(path.c_str());
  if (is_hdf5 <= 0) {
    H5Eclear2(H5E_DEFAULT);
    fail(path, "not an HDF5 file (no HDF5 signature)");
  }
  return Handle(check(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), path, "cannot open HDF5 file"),
                H5Fclose);
}

bool object_is(hid_t loc, const char* name, H5O_type_t type) {
#if H5_VERSION_GE(1, 12, 0)
  H5O_info2_t info;
  if (H5Oget_info_by_name3(loc, name, &info, H5O_INFO_BASIC, H5P_DEFAULT) < 0) {
#else
  H5O_info_t info;
  if (H5Oget_info_by_name2(loc, name, &info, H5O_INFO_BASIC, H5P_DEFAULT) < 0) {
#endif
    H5Eclear2(H5E_DEFAULT);
    return false;
  }
  return info.type == type;
}

// Every dataset in the file, by path, in name order.
std::vector<std::string> dataset_paths(hid_t file) {
  std::vector<std::string> paths;
#if H5_VERSION_GE(1, 12, 0)
  auto visit = [](hid_t, const char* name, const H5O_info2_t* info, void* data) -> herr_t {
#else
  auto visit = [](hid_t, const char* name, const H5O_info_t* info, void* data) -> herr_t {
#endif
    if (info->type == H5O_TYPE_DATASET) static_cast<std::vector<std::string>*>(data)->push_back(std::string("/") + name);
    return 0;
  };
#if H5_VERSION_GE(1, 12, 0)
  H5Ovisit3(file, H5_INDEX_NAME, H5_ITER_INC, visit, &paths, H5O_INFO_BASIC);
#else
  H5Ovisit2(file, H5_INDEX_NAME, H5_ITER_INC, visit, &paths, H5O_INFO_BASIC);
#endif
  H5Eclear2(H5E_DEFAULT);
  return paths;
}

std::string type_name(hid_t type) {
  const H5T_class_t cls = H5Tget_class(type);
  const size_t size = H5Tget_size(type);
  const auto order = [&] {
    if (size <= 1) return std::string();
    const H5T_order_t o = H5Tget_order(type);
    return std::string(o == H5T_ORDER_BE ? " big-endian" : o == H5T_ORDER_LE ? " little-endian" : " mixed-endian");
  };
  switch (cls) {
    case H5T_INTEGER:
      return std::string(H5Tget_sign(type) == H5T_SGN_NONE ? "u" : "i") + std::to_string(size * 8) + order();
    case H5T_FLOAT: return std::string("f").append(std::to_string(size * 8)).append(order());
    case H5T_STRING: return "string";
    case H5T_COMPOUND: return "compound";
    case H5T_ENUM: return "enum";
    case H5T_ARRAY: return "array";
    case H5T_VLEN: return "vlen";
    case H5T_OPAQUE: return "opaque";
    case H5T_BITFIELD: return "bitfield";
    case H5T_REFERENCE: return "reference";
    case H5T_TIME: return "time";
    default: return "unknown";
  }
}

struct DatasetInfo {
  std::string path;
  std::vector<hsize_t> shape;
  std::string type;
  std::vector<hsize_t> chunks;  // empty: not chunked
  std::vector<std::string> filters;
  std::vector<std::string> missing_filters;  // mandatory filters this HDF5 library lacks
  bool simple = true;
};

DatasetInfo inspect(hid_t dataset, const std::string& path) {
  DatasetInfo info;
  info.path = path;
  Handle space(H5Dget_space(dataset), H5Sclose);
  if (space.valid()) {
    info.simple = H5Sget_simple_extent_type(space) == H5S_SIMPLE;
    const int rank = H5Sget_simple_extent_ndims(space);
    if (rank > 0) {
      info.shape.resize(size_t(rank));
      H5Sget_simple_extent_dims(space, info.shape.data(), nullptr);
    }
  }
  Handle type(H5Dget_type(dataset), H5Tclose);
  info.type = type.valid() ? type_name(type) : "unknown";
  Handle dcpl(H5Dget_create_plist(dataset), H5Pclose);
  if (dcpl.valid()) {
    if (H5Pget_layout(dcpl) == H5D_CHUNKED && !info.shape.empty()) {
      info.chunks.resize(info.shape.size());
      if (H5Pget_chunk(dcpl, int(info.chunks.size()), info.chunks.data()) < 0) info.chunks.clear();
    }
    const int n = H5Pget_nfilters(dcpl);
    for (int i = 0; i < n; ++i) {
      unsigned flags = 0, config = 0;
      size_t elements = 0;
      char name[128] = {0};
      const H5Z_filter_t id = H5Pget_filter2(dcpl, unsigned(i), &flags, &elements, nullptr, sizeof name, name, &config);
      std::string label = name[0] ? name : "filter " + std::to_string(id);
      if (id >= 0 && H5Zfilter_avail(id) <= 0) {
        if (!(flags & H5Z_FLAG_OPTIONAL)) info.missing_filters.push_back(label + " (id " + std::to_string(id) + ")");
        label += " (unavailable)";
      }
      info.filters.push_back(label);
    }
  }
  H5Eclear2(H5E_DEFAULT);
  return info;
}

std::string shape_text(const std::vector<hsize_t>& shape) {
  if (shape.empty()) return "scalar";
  std::string s;
  for (size_t i = 0; i < shape.size(); ++i) {
    if (i) s += 'x';
    s += std::to_string(shape[i]);
  }
  return s;
}

// "/volumes/raw (5x500x500 u8), ...": the 3D and 4D datasets first, at most a dozen.
std::string dataset_list(hid_t file) {
  std::vector<std::string> volumes, others;
  for (const auto& p : dataset_paths(file)) {
    Handle d(H5Dopen2(file, p.c_str(), H5P_DEFAULT), H5Dclose);
    if (!d.valid()) {
      H5Eclear2(H5E_DEFAULT);
      continue;
    }
    const DatasetInfo info = inspect(d, p);
    const std::string label = p + " (" + shape_text(info.shape) + " " + info.type + ")";
    (info.shape.size() == 3 || info.shape.size() == 4 ? volumes : others).push_back(label);
  }
  std::vector<std::string> all = volumes;
  all.insert(all.end(), others.begin(), others.end());
  if (all.empty()) return "(the file holds no datasets)";
  std::string s;
  const size_t shown = std::min<size_t>(all.size(), 12);
  for (size_t i = 0; i < shown; ++i) s += (i ? ", " : "") + all[i];
  if (all.size() > shown) s += ", ... and " + std::to_string(all.size() - shown) + " more";
  return s;
}

// A numeric attribute of `count` values on `object`, read as doubles; empty when absent or unfit.
std::vector<double> numeric_attribute(hid_t object, const char* name) {
  if (H5Aexists(object, name) <= 0) {
    H5Eclear2(H5E_DEFAULT);
    return {};
  }
  Handle attribute(H5Aopen(object, name, H5P_DEFAULT), H5Aclose);
  if (!attribute.valid()) return {};
  Handle type(H5Aget_type(attribute), H5Tclose);
  const H5T_class_t cls = H5Tget_class(type);
  if (cls != H5T_INTEGER && cls != H5T_FLOAT) return {};
  Handle space(H5Aget_space(attribute), H5Sclose);
  const hssize_t n = H5Sget_simple_extent_npoints(space);
  if (n <= 0 || n > 16) return {};
  std::vector<double> values(static_cast<size_t>(n));
  if (H5Aread(attribute, H5T_NATIVE_DOUBLE, values.data()) < 0) {
    H5Eclear2(H5E_DEFAULT);
    return {};
  }
  return values;
}

std::string parent_path(const std::string& path) {
  const auto slash = path.find_last_of('/');
  if (slash == 0 || slash == std::string::npos) return "/";
  return path.substr(0, slash);
}

// The attribute on the dataset or the nearest parent group that has it.
std::vector<double> inherited_attribute(hid_t file, hid_t dataset, const std::string& path, const char* name,
                                        size_t count, size_t alternative_count) {
  auto fits = [&](const std::vector<double>& v) { return v.size() == count || v.size() == alternative_count; };
  auto v = numeric_attribute(dataset, name);
  if (fits(v)) return v;
  std::string group = path;
  while (group != "/") {
    group = parent_path(group);
    Handle g(H5Oopen(file, group.c_str(), H5P_DEFAULT), H5Oclose);
    if (!g.valid()) {
      H5Eclear2(H5E_DEFAULT);
      break;
    }
    v = numeric_attribute(g, name);
    if (fits(v)) return v;
  }
  return {};
}

struct TypePlan {
  VoxelType output = VoxelType::u8;
  hid_t memory = -1;              // what HDF5 converts into
  bool int64_to_double = false;  // memory holds 64-bit integers, checked and converted in place
  bool is_signed = false;
  bool check_finite = false;
};

TypePlan plan_type(hid_t type, const std::string& input, const std::string& object) {
  TypePlan p;
  const H5T_class_t cls = H5Tget_class(type);
  const size_t size = H5Tget_size(type);
  const bool is_signed = cls == H5T_INTEGER && H5Tget_sign(type) != H5T_SGN_NONE;
  if (cls == H5T_INTEGER) {
    if (size == 1 && !is_signed) p = {VoxelType::u8, H5T_NATIVE_UINT8};
    else if (size == 1 || (size == 2 && is_signed)) p = {VoxelType::i16, H5T_NATIVE_INT16};
    else if (size == 2) p = {VoxelType::u16, H5T_NATIVE_UINT16};
    else if (size <= 4) p = {VoxelType::f64, H5T_NATIVE_DOUBLE};
    else if (size <= 8) p = {VoxelType::f64, is_signed ? H5T_NATIVE_INT64 : H5T_NATIVE_UINT64, true, is_signed};
    else fail(input, "dataset '" + object + "' has " + std::to_string(size * 8) + "-bit integers, which are not supported");
    return p;
  }
  if (cls == H5T_FLOAT) {
    if (size <= 4) p = {VoxelType::f32, H5T_NATIVE_FLOAT};
    else p = {VoxelType::f64, H5T_NATIVE_DOUBLE};
    p.check_finite = true;
    return p;
  }
  fail(input, "dataset '" + object + "' holds " + type_name(type) +
                  " values; only integer and floating-point datasets can be imported");
}

// Copies bricks of one size class (element bytes) out of the window.
template <typename Word>
void cut_brick(const uint8_t* window, uint64_t window_first, uint64_t column_first, uint64_t column_rows,
               uint64_t row_length, bool order_xyz, const std::array<uint64_t, 3>& origin,
               const std::array<uint32_t, 3>& extent, uint8_t* brick_bytes) {
  const Word* w = reinterpret_cast<const Word*>(window);
  Word* b = reinterpret_cast<Word*>(brick_bytes);
  const uint64_t ex = extent[0], ey = extent[1], ez = extent[2];
  if (!order_xyz) {
    // Window planes are z, rows y, x contiguous: one memcpy per brick row.
    for (uint64_t z = 0; z < ez; ++z)
      for (uint64_t y = 0; y < ey; ++y) {
        const Word* src = w + ((origin[2] + z - window_first) * column_rows + (origin[1] + y - column_first)) * row_length + origin[0];
        std::memcpy(b + (z * ey + y) * ex, src, ex * sizeof(Word));
      }
  } else {
    // Window planes are x, rows y, z contiguous: a transpose, read side contiguous.
    for (uint64_t x = 0; x < ex; ++x)
      for (uint64_t y = 0; y < ey; ++y) {
        const Word* src = w + ((origin[0] + x - window_first) * column_rows + (origin[1] + y - column_first)) * row_length + origin[2];
        Word* dst = b + y * ex + x;
        const uint64_t stride = ey * ex;
        for (uint64_t z = 0; z < ez; ++z) dst[z * stride] = src[z];
      }
  }
}

struct Axes {
  int spatial[3];        // dataset axes of the three spatial axes, slowest first
  int component = -1;    // 4D: the index axis
  int output_axis[3];    // output axis (0=x,1=y,2=z) of spatial[i]
};

}  // namespace

bool have_hdf5_support() { return true; }

nlohmann::json describe_hdf5(const std::string& path) {
  Handle file = open_file(path);
  nlohmann::json j;
  j["kind"] = "hdf5";
  j["path"] = path;
  nlohmann::json list = nlohmann::json::array();
  for (const auto& p : dataset_paths(file)) {
    Handle d(H5Dopen2(file, p.c_str(), H5P_DEFAULT), H5Dclose);
    if (!d.valid()) {
      list.push_back({{"path", p}, {"error", hdf5_message()}});
      continue;
    }
    const DatasetInfo info = inspect(d, p);
    nlohmann::json e;
    e["path"] = p;
    e["rank"] = info.shape.size();
    e["shape"] = info.shape;
    e["type"] = info.type;
    e["chunks"] = info.chunks.empty() ? nlohmann::json(nullptr) : nlohmann::json(info.chunks);
    e["filters"] = info.filters;
    list.push_back(e);
  }
  j["datasets"] = list;
  return j;
}

void import_hdf5(const std::string& input, const std::string& output, const ImportOptions& options) {
  if (options.type)
    fail(input, "--type does not apply to HDF5 input: the output type follows the dataset's type "
                "(u8, i16, u16, f32 or f64, chosen losslessly)");
  Handle file = open_file(input);

  // Which dataset.
  std::string path = options.dataset;
  if (path.empty()) {
    std::vector<std::string> volumes;
    for (const auto& p : dataset_paths(file)) {
      Handle d(H5Dopen2(file, p.c_str(), H5P_DEFAULT), H5Dclose);
      if (d.valid() && inspect(d, p).shape.size() == 3) volumes.push_back(p);
      H5Eclear2(H5E_DEFAULT);
    }
    if (volumes.size() != 1)
      fail(input, "choose a dataset with --dataset PATH; datasets: " + dataset_list(file));
    path = volumes.front();
  }
  if (path.front() != '/') path = "/" + path;
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  {
    // Each link on the way must exist (H5Lexists on a deep path fails when a parent is missing).
    bool exists = true;
    for (size_t pos = 1; exists && pos <= path.size(); ++pos) {
      if (pos == path.size() || path[pos] == '/') {
        const std::string prefix = path.substr(0, pos);
        exists = H5Lexists(file, prefix.c_str(), H5P_DEFAULT) > 0;
        H5Eclear2(H5E_DEFAULT);
      }
    }
    if (!exists) fail(input, "no dataset '" + path + "'; datasets: " + dataset_list(file));
  }
  if (!object_is(file, path.c_str(), H5O_TYPE_DATASET)) {
    std::string what = "'" + path + "' is not a dataset";
    if (object_is(file, path.c_str(), H5O_TYPE_GROUP)) {
      what = "'" + path + "' is a group, not a dataset";
      Handle g(H5Oopen(file, path.c_str(), H5P_DEFAULT), H5Oclose);
      if (g.valid()) {
        const auto value = numeric_attribute(g, "value");
        if (value.size() == 1)
          what += " (an openPMD constant record component, value = " + std::to_string(value[0]) + ", no voxel data)";
      }
    }
    fail(input, what + "; datasets: " + dataset_list(file));
  }

  const std::string object = "dataset '" + path + "'";
  Handle dataset(check(H5Dopen2(file, path.c_str(), H5P_DEFAULT), input, "cannot open " + object), H5Dclose);
  const DatasetInfo info = inspect(dataset, path);
  const int rank = int(info.shape.size());
  if (!info.simple || (rank != 3 && rank != 4))
    fail(input, object + " has shape " + shape_text(info.shape) + " (rank " + std::to_string(rank) +
                    "); expected a 3D volume, or a 4D dataset with --index");
  for (hsize_t s : info.shape)
    if (s == 0) fail(input, object + " is empty (shape " + shape_text(info.shape) + ")");
  if (!info.missing_filters.empty())
    fail(input, object + " needs HDF5 filter " + info.missing_filters.front() +
                    ", which this HDF5 library does not have (install its plugin and set HDF5_PLUGIN_PATH)");

  Axes axes{};
  if (rank == 4) {
    axes.component = info.shape[3] < info.shape[0] ? 3 : 0;
    if (!options.index && info.shape[size_t(axes.component)] != 1)
      fail(input, object + " is 4D (shape " + shape_text(info.shape) + "): pass --index N (0.." +
                      std::to_string(info.shape[size_t(axes.component)] - 1) + ") to pick an entry along axis " +
                      std::to_string(axes.component) + (axes.component == 0 ? " (the first)" : " (the last)"));
    if (options.index && *options.index >= info.shape[size_t(axes.component)])
      fail(input, "--index " + std::to_string(*options.index) + " is out of range: " + object + " axis " +
                      std::to_string(axes.component) + " has " + std::to_string(info.shape[size_t(axes.component)]) +
                      " entries");
  } else if (options.index) {
    fail(input, "--index applies to 4D datasets; " + object + " is 3D (shape " + shape_text(info.shape) + ")");
  }
  {
    int k = 0;
    for (int a = 0; a < rank; ++a)
      if (a != axes.component) axes.spatial[k++] = a;
  }
  // Output axis of each spatial axis (slowest first): zyx -> z,y,x; xyz -> x,y,z.
  for (int i = 0; i < 3; ++i) axes.output_axis[i] = options.order_xyz ? i : 2 - i;
  const uint64_t n0 = info.shape[size_t(axes.spatial[0])], n1 = info.shape[size_t(axes.spatial[1])],
                 n2 = info.shape[size_t(axes.spatial[2])];

  Handle file_type(H5Dget_type(dataset), H5Tclose);
  const TypePlan types = plan_type(file_type, input, path);

  VolumeDescription d;
  d.type = types.output;
  for (int i = 0; i < 3; ++i) d.dims[size_t(axes.output_axis[i])] = info.shape[size_t(axes.spatial[i])];
  auto per_spatial_axis = [&](const std::vector<double>& v) {
    std::array<double, 3> r{};
    for (int i = 0; i < 3; ++i) r[size_t(i)] = v.size() == 3 ? v[size_t(i)] : v[size_t(axes.spatial[i])];
    return r;
  };
  const size_t rank_u = size_t(rank);
  if (options.spacing) {
    d.spacing = *options.spacing;
  } else {
    for (const char* name : {"element_size_um", "resolution", "gridSpacing"}) {
      const auto v = inherited_attribute(file, dataset, path, name, 3, rank_u);
      if (v.empty()) continue;
      const auto s = per_spatial_axis(v);
      if (!std::all_of(s.begin(), s.end(), [](double x) { return std::isfinite(x) && x > 0; })) continue;
      for (int i = 0; i < 3; ++i) d.spacing[size_t(axes.output_axis[i])] = s[size_t(i)];
      break;
    }
  }
  {
    const auto offset = inherited_attribute(file, dataset, path, "gridGlobalOffset", 3, rank_u);
    if (!offset.empty()) {
      const auto o = per_spatial_axis(offset);
      auto position = numeric_attribute(dataset, "position");
      if (position.size() != 3 && position.size() != rank_u) position.clear();
      const auto pos = position.empty() ? std::array<double, 3>{0, 0, 0} : per_spatial_axis(position);
      for (int i = 0; i < 3; ++i) {
        const size_t out = size_t(axes.output_axis[i]);
        const double value = o[size_t(i)] + pos[size_t(i)] * d.spacing[out];
        if (std::isfinite(value)) d.origin[out] = value;
      }
    }
  }
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;
  validate_description(d, output);

  // Memory plan.
  const uint64_t vs = voxel_size(d.type);
  const uint64_t E = d.brick_edge;
  const BrickGrid bricks(d.dims, d.brick_edge);
  uint64_t chunk0 = 1, chunk_bytes = 0;
  std::array<uint64_t, 3> chunk_extent{0, 0, 0};  // per spatial axis, slowest first; 0 = contiguous
  if (!info.chunks.empty()) {
    chunk0 = info.chunks[size_t(axes.spatial[0])];
    chunk_bytes = H5Tget_size(file_type);
    for (hsize_t c : info.chunks) chunk_bytes *= c;
    for (int i = 0; i < 3; ++i) chunk_extent[size_t(i)] = std::max<uint64_t>(1, info.chunks[size_t(axes.spatial[i])]);
  }
  const uint64_t brick_bytes = std::min<uint64_t>(E + 1, d.dims[0]) * std::min<uint64_t>(E + 1, d.dims[1]) *
                               std::min<uint64_t>(E + 1, d.dims[2]) * vs;
  const uint64_t budget = options.memory_budget;
  // HDF5 converts types in strips of this size.
  const uint64_t conversion_bytes = std::clamp<uint64_t>(budget / 16, 64u << 10, 1u << 20);
  // libhdf5 1.10 keeps a few KB of bookkeeping (file and memory dataspaces) for every chunk one
  // H5Dread touches, outside any buffer we size: one read of a wide dataset in 2x2x2 chunks
  // touched 295 K chunks and took 1.9 GB. Reads are therefore cut at chunk borders into pieces of
  // at most `chunks_per_read` chunks (each chunk still read whole by one piece, so decompressed
  // once), and that bookkeeping is counted against the budget.
  constexpr uint64_t kBytesPerChunkTouched = 8 << 10;  // measured ~6.6 KB
  const uint64_t chunks_per_read = std::clamp<uint64_t>(budget / 32 / kBytesPerChunkTouched, 4, 256);
  const uint64_t stream_bricks = bricks.counts[size_t(axes.output_axis[0])];
  const uint64_t row_bricks = bricks.counts[1];  // spatial[1] is always y
  auto window_planes = [&](uint64_t read_planes) { return std::min<uint64_t>(E + read_planes, n0 + E); };
  auto column_rows = [&](uint64_t row_count) { return std::min<uint64_t>(row_count * E + 1, n1); };
  struct Plan {
    bool chunk_aligned = false;  // reads cover whole chunk layers (and a one-chunk cache is kept)
    uint64_t library_bytes = 0, min_read = 1, rows_per_column = 1, minimum = 0;
  };
  auto make_plan = [&](bool chunk_aligned) {
    Plan p;
    p.chunk_aligned = chunk_aligned;
    // HDF5's own buffers: the one-chunk cache and a compressed chunk, or (unaligned, unfiltered)
    // nothing but the conversion buffer.
    p.library_bytes = (chunk_aligned ? 2 * chunk_bytes : 0) + conversion_bytes +
                      (info.chunks.empty() ? 0 : chunks_per_read * kBytesPerChunkTouched);
    p.min_read = chunk_aligned ? std::min<uint64_t>(chunk0, n0) : 1;
    const uint64_t fixed = p.library_bytes + brick_bytes;
    p.rows_per_column = row_bricks;
    while (p.rows_per_column > 1 &&
           fixed + window_planes(p.min_read) * column_rows(p.rows_per_column) * n2 * vs > budget)
      p.rows_per_column = (p.rows_per_column + 1) / 2;
    p.minimum = fixed + window_planes(p.min_read) * column_rows(p.rows_per_column) * n2 * vs;
    return p;
  };
  // Chunked datasets are read in whole chunk layers. Filtered chunks must be: HDF5 decompresses
  // whole chunks. Unfiltered ones may fall back to plane-wise reads when a chunk layer is too big.
  Plan plan = make_plan(!info.chunks.empty());
  if (plan.minimum > budget && plan.chunk_aligned && info.filters.empty()) plan = make_plan(false);
  if (plan.minimum > budget)
    fail(input, "memory budget " + std::to_string(budget) + " bytes is too small for " + object + " (shape " +
                    shape_text(info.shape) + "): it needs at least " + std::to_string(plan.minimum) +
                    " bytes (brick edge " + std::to_string(E) + ", " +
                    (plan.chunk_aligned ? "chunk extent " + std::to_string(chunk0) + " along the slowest axis"
                                        : std::string("one brick row")) +
                    "); raise --memory");
  const uint64_t library_bytes = plan.library_bytes, min_read = plan.min_read, rows_per_column = plan.rows_per_column;
  const uint64_t fixed = library_bytes + brick_bytes;
  const uint64_t plane_bytes = column_rows(rows_per_column) * n2 * vs;
  // Planes per read: whole chunk layers, as many as the budget allows, up to ~128 MiB per read.
  uint64_t read_planes = min_read;
  {
    const uint64_t room = (budget - fixed) / plane_bytes;  // planes the window may hold
    const uint64_t cap = std::max<uint64_t>(min_read, (128ull << 20) / plane_bytes);
    uint64_t layers = room > E ? (room - E) / min_read : 1;
    layers = std::max<uint64_t>(1, std::min<uint64_t>(layers, std::max<uint64_t>(1, cap / min_read)));
    read_planes = std::min<uint64_t>(layers * min_read, ((n0 + min_read - 1) / min_read) * min_read);
  }
  const uint64_t capacity = window_planes(read_planes);
  if (!info.chunks.empty()) {
    // Aligned reads want no chunk twice (but on column borders, reached much later), so the cache
    // holds exactly one chunk. It must hold that one: without a cache HDF5 reads unfiltered chunks
    // straight into the strided memory selection, one pread per chunk row, many times slower.
    // Unaligned (unfiltered, chunk layers too big for the budget): no cache, direct reads.
    Handle dapl(H5Pcreate(H5P_DATASET_ACCESS), H5Pclose);
    check_status(H5Pset_chunk_cache(dapl, 521, plan.chunk_aligned ? size_t(chunk_bytes + 4096) : 0, 1.0), input,
                 "cannot configure the chunk cache");
    dataset = Handle(check(H5Dopen2(file, path.c_str(), dapl), input, "cannot open " + object), H5Dclose);
  }
  Handle dxpl(H5Pcreate(H5P_DATASET_XFER), H5Pclose);
  check_status(H5Pset_buffer(dxpl, conversion_bytes, nullptr, nullptr), input, "cannot set the conversion buffer");

  // A batch of bricks is cut in parallel, then written in order.
  const uint64_t batch_room = budget - fixed - capacity * plane_bytes;
  const uint64_t batch = std::clamp<uint64_t>(batch_room / std::max<uint64_t>(brick_bytes, 1) + 1, 1, 64);

  BufferMeter meter;
  meter.acquire(library_bytes);
  MeteredBuffer<uint8_t> window(meter, capacity * plane_bytes);
  MeteredBuffer<uint8_t> brick_batch(meter, batch * brick_bytes);
  VolumeWriter writer(output, d);
  Progress progress("import " + input, bricks.brick_count());
  Handle file_space(check(H5Dget_space(dataset), input, object + ": no dataspace"), H5Sclose);
  uint64_t reads = 0, most_chunks_per_read = 0;

  for (uint64_t row0 = 0; row0 < row_bricks; row0 += rows_per_column) {
    const uint64_t row1 = std::min(row_bricks, row0 + rows_per_column);
    const uint64_t y0 = row0 * E;
    const uint64_t y_rows = std::min<uint64_t>(row1 * E + 1, n1) - y0;
    const uint64_t this_plane = y_rows * n2 * vs;
    // The window's first plane is plane `first` of the dataset; it holds planes up to `filled`.
    uint64_t first = 0, filled = 0;
    for (uint64_t layer = 0; layer < stream_bricks; ++layer) {
      const uint64_t need = std::min<uint64_t>(layer * E + E + 1, n0);
      while (filled < need) {
        const uint64_t count = std::min<uint64_t>(read_planes, n0 - filled);
        if (filled - first + count > capacity) {
          // Drop the planes earlier layers used, keeping this layer's (at most E, so the read fits).
          const uint64_t keep_from = layer * E;
          std::memmove(window.data(), window.data() + (keep_from - first) * this_plane, (filled - keep_from) * this_plane);
          first = keep_from;
        }
        const hsize_t memory_extent[3] = {count, y_rows, n2};
        Handle memory_space(H5Screate_simple(3, memory_extent, nullptr), H5Sclose);
        uint8_t* target = window.data() + (filled - first) * this_plane;
        // The slab [filled, +count) x [y0, +y_rows) x [0, n2), in pieces of whole chunks.
        const std::array<uint64_t, 3> lo{filled, y0, 0}, hi{filled + count, y0 + y_rows, n2};
        std::array<uint64_t, 3> group = hi;  // chunks per piece along each axis (all: no split)
        if (!info.chunks.empty()) {
          uint64_t room = chunks_per_read;
          for (int i = 2; i >= 0; --i) {  // fastest axis first: pieces stay long rows
            const uint64_t c = chunk_extent[size_t(i)];
            const uint64_t spanned = (hi[size_t(i)] - 1) / c - lo[size_t(i)] / c + 1;
            group[size_t(i)] = std::clamp<uint64_t>(room, 1, spanned);
            room = std::max<uint64_t>(1, room / group[size_t(i)]);
          }
        }
        auto piece_end = [&](int i, uint64_t from) {
          if (info.chunks.empty()) return hi[size_t(i)];
          const uint64_t c = chunk_extent[size_t(i)];
          return std::min(hi[size_t(i)], (from / c + group[size_t(i)]) * c);
        };
        for (uint64_t p0 = lo[0]; p0 < hi[0]; p0 = piece_end(0, p0))
          for (uint64_t r0 = lo[1]; r0 < hi[1]; r0 = piece_end(1, r0))
            for (uint64_t x0 = lo[2]; x0 < hi[2]; x0 = piece_end(2, x0)) {
              const std::array<uint64_t, 3> a{p0, r0, x0}, b{piece_end(0, p0), piece_end(1, r0), piece_end(2, x0)};
              hsize_t start[4] = {0, 0, 0, 0}, extent[4] = {1, 1, 1, 1};
              if (axes.component >= 0) start[axes.component] = options.index.value_or(0);
              for (int i = 0; i < 3; ++i) {
                start[axes.spatial[i]] = a[size_t(i)];
                extent[axes.spatial[i]] = b[size_t(i)] - a[size_t(i)];
              }
              check_status(H5Sselect_hyperslab(file_space, H5S_SELECT_SET, start, nullptr, extent, nullptr), input,
                           object + ": cannot select a hyperslab");
              const hsize_t memory_start[3] = {a[0] - lo[0], a[1] - lo[1], a[2] - lo[2]};
              const hsize_t memory_count[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
              check_status(H5Sselect_hyperslab(memory_space, H5S_SELECT_SET, memory_start, nullptr, memory_count,
                                               nullptr),
                           input, object + ": cannot select a memory hyperslab");
              if (H5Dread(dataset, types.memory, memory_space, file_space, dxpl, target) < 0)
                fail(input, object + ": cannot read planes " + std::to_string(a[0]) + ".." +
                                std::to_string(b[0] - 1) + ", rows " + std::to_string(a[1]) + ".." +
                                std::to_string(b[1] - 1) + ": " + hdf5_message());
              ++reads;
              if (!info.chunks.empty()) {
                uint64_t touched = 1;
                for (int i = 0; i < 3; ++i)
                  touched *= (b[size_t(i)] - 1) / chunk_extent[size_t(i)] - a[size_t(i)] / chunk_extent[size_t(i)] + 1;
                most_chunks_per_read = std::max(most_chunks_per_read, touched);
              }
            }
        const uint64_t n = count * y_rows * n2;
        if (types.int64_to_double) {
          // In place: 8-byte integers become 8-byte doubles; refused unless exact (|v| <= 2^53).
          constexpr uint64_t kExact = 1ull << 53;
          for (uint64_t i = 0; i < n; ++i) {
            double v;
            if (types.is_signed) {
              int64_t x;
              std::memcpy(&x, target + i * 8, 8);
              if (x < -int64_t(kExact) || x > int64_t(kExact))
                fail(input, object + " holds " + std::to_string(x) +
                                ", beyond +-2^53: f64 cannot hold it exactly, so the import is refused");
              v = double(x);
            } else {
              uint64_t x;
              std::memcpy(&x, target + i * 8, 8);
              if (x > kExact)
                fail(input, object + " holds " + std::to_string(x) +
                                ", beyond 2^53: f64 cannot hold it exactly, so the import is refused");
              v = double(x);
            }
            std::memcpy(target + i * 8, &v, 8);
          }
        }
        if (types.check_finite) {
          dispatch_voxel_type(d.type, [&](auto tag) {
            using T = decltype(tag);
            if constexpr (std::is_floating_point_v<T>) {
              const T* v = reinterpret_cast<const T*>(target);
              for (uint64_t i = 0; i < n; ++i)
                if (!std::isfinite(v[i])) {
                  const uint64_t a2 = i % n2, a1 = y0 + (i / n2) % y_rows, a0 = filled + i / (n2 * y_rows);
                  fail(input, object + " holds " + std::to_string(double(v[i])) + " at index (" +
                                  std::to_string(a0) + ", " + std::to_string(a1) + ", " + std::to_string(a2) +
                                  "): NaN and Inf voxels are refused");
                }
            }
          });
        }
        filled += count;
      }
      // Cut the bricks of this layer in this column.
      std::vector<std::array<uint64_t, 3>> layer_bricks;
      for (uint64_t r = row0; r < row1; ++r)
        for (uint64_t c = 0; c < bricks.counts[size_t(axes.output_axis[2])]; ++c) {
          std::array<uint64_t, 3> b{};
          b[size_t(axes.output_axis[0])] = layer;
          b[1] = r;
          b[size_t(axes.output_axis[2])] = c;
          layer_bricks.push_back(b);
        }
      for (size_t k0 = 0; k0 < layer_bricks.size(); k0 += batch) {
        const size_t k1 = std::min<size_t>(layer_bricks.size(), k0 + batch);
        tbb::parallel_for(k0, k1, [&](size_t k) {
          const auto& b = layer_bricks[k];
          const auto o = bricks.origin(b[0], b[1], b[2]);
          const auto e = bricks.extent(b[0], b[1], b[2]);
          uint8_t* out = brick_batch.data() + (k - k0) * brick_bytes;
          switch (vs) {
            case 1: cut_brick<uint8_t>(window.data(), first, y0, y_rows, n2, options.order_xyz, o, e, out); break;
            case 2: cut_brick<uint16_t>(window.data(), first, y0, y_rows, n2, options.order_xyz, o, e, out); break;
            case 4: cut_brick<uint32_t>(window.data(), first, y0, y_rows, n2, options.order_xyz, o, e, out); break;
            default: cut_brick<uint64_t>(window.data(), first, y0, y_rows, n2, options.order_xyz, o, e, out); break;
          }
        });
        for (size_t k = k0; k < k1; ++k) {
          const auto& b = layer_bricks[k];
          writer.write_brick(b[0], b[1], b[2], brick_batch.data() + (k - k0) * brick_bytes);
        }
        progress.advance(k1 - k0);
      }
    }
  }
  writer.finish();
  progress.finish();
  if (ImportStatistics* stats = options.statistics) {
    stats->peak_buffer_bytes = meter.peak();
    stats->planned_budget = budget;
    stats->reads = reads;
    stats->most_chunks_per_read = most_chunks_per_read;
    stats->object = path;
    stats->source_type = info.type;
  }
}

}  // namespace matryoshka
