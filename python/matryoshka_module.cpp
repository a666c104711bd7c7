// The `matryoshka` Python module: pybind11 bindings over the library, argument conversion only.
// Every call is one library call (the CLI's), long ones run with the GIL released, and every
// library error surfaces as matryoshka.Error carrying the CLI's one-line message.
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <mutex>
#include <span>
#include <optional>
#include <string>
#include <vector>

#include "core/error.h"
#include "core/memory_cap.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "generate/procedural.h"
#include "import/import.h"
#include "render/render_session.h"
#include "tree/interval_tree.h"
#include "tree/query_plan.h"
#include "tree/tree_build.h"
#include "tree/tree_info.h"
#include "volume/volume.h"
#include "volume/volume_info.h"
#include "volume/volume_region.h"
#include "volume/volume_writer.h"

namespace py = pybind11;
using namespace matryoshka;

namespace {

// --- conversions -------------------------------------------------------------------------------

py::object to_python(const nlohmann::json& value) {
  return py::module_::import("json").attr("loads")(value.dump());
}

py::dtype numpy_dtype(VoxelType type) {
  return dispatch_voxel_type(type, [](auto tag) { return py::dtype::of<decltype(tag)>(); });
}

// The voxel type of a numpy array, or TypeError naming what is accepted.
VoxelType voxel_type_of_array(const py::array& array, const char* what) {
  if (py::isinstance<py::array_t<uint8_t>>(array)) return VoxelType::u8;
  if (py::isinstance<py::array_t<uint16_t>>(array)) return VoxelType::u16;
  if (py::isinstance<py::array_t<int16_t>>(array)) return VoxelType::i16;
  if (py::isinstance<py::array_t<float>>(array)) return VoxelType::f32;
  if (py::isinstance<py::array_t<double>>(array)) return VoxelType::f64;
  throw py::type_error(std::string(what) + " has dtype " + py::str(array.dtype()).cast<std::string>() +
                       ": expected uint8, uint16, int16, float32 or float64");
}

// "u8", "uint8", "float" ... (the CLI's names) or anything numpy.dtype() takes.
VoxelType voxel_type_of(const py::object& dtype) {
  if (py::isinstance<py::str>(dtype)) {
    const std::string name = dtype.cast<std::string>();
    if (const auto t = parse_voxel_type(name)) return *t;
    throw py::value_error("unknown voxel type '" + name + "': expected u8, u16, i16, f32 or f64");
  }
  py::dtype d = py::dtype::from_args(dtype);
  return voxel_type_of_array(py::array(d, std::vector<py::ssize_t>{0}), "dtype");
}

BrickEncoding encoding_of(const std::string& name) {
  if (name == "raw") return BrickEncoding::raw;
  if (name == "zstd") return BrickEncoding::zstd;
  throw py::value_error("unknown encoding '" + name + "': expected raw or zstd");
}

template <size_t N>
std::array<double, N> numbers(const py::object& value, const char* what) {
  std::vector<double> v;
  try {
    v = value.cast<std::vector<double>>();
  } catch (const py::cast_error&) {
    throw py::type_error(std::string(what) + ": expected " + std::to_string(N) + " numbers");
  }
  if (v.size() != N) throw py::value_error(std::string(what) + ": expected " + std::to_string(N) + " numbers");
  std::array<double, N> out{};  // filled below (v has N numbers); {} for GCC's -Wmaybe-uninitialized
  std::copy(v.begin(), v.end(), out.begin());
  return out;
}

Dims dims_of(const py::object& value) {
  const auto d = numbers<3>(value, "dims (x, y, z)");
  Dims out;
  for (int a = 0; a < 3; ++a) {
    if (!(d[a] >= 1) || d[a] != double(uint64_t(d[a])))
      throw py::value_error("dims (x, y, z): expected three positive integers");
    out[a] = uint64_t(d[a]);
  }
  return out;
}

// A numpy array that owns `values` (no copy).
template <typename T>
py::array_t<T> adopt(std::vector<T>&& values, std::vector<py::ssize_t> shape) {
  auto* owned = new std::vector<T>(std::move(values));
  py::capsule free_when_done(owned, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(shape, owned->data(), free_when_done);
}

// Frame buffers that come back when numpy frees them: a session renders frame after frame into
// memory already mapped (fresh pages cost a fault each, tens of microseconds on a VM).
class BufferPool {
 public:
  struct Loan {
    std::vector<uint8_t> bytes;
    std::weak_ptr<BufferPool> home;
  };
  static std::unique_ptr<Loan> take(const std::shared_ptr<BufferPool>& pool, size_t bytes) {
    auto loan = std::make_unique<Loan>();
    loan->home = pool;
    {
      std::lock_guard<std::mutex> lock(pool->mutex_);
      for (size_t k = 0; k < pool->free_.size(); ++k)
        if (pool->free_[k].size() == bytes) {
          loan->bytes = std::move(pool->free_[k]);
          pool->free_.erase(pool->free_.begin() + k);
          return loan;
        }
    }
    loan->bytes.resize(bytes);
    return loan;
  }
  // A numpy array over a loan; the loan goes home (or is freed) when the array dies.
  template <typename T>
  static py::array_t<T> array(std::unique_ptr<Loan> loan, std::vector<py::ssize_t> shape) {
    T* data = reinterpret_cast<T*>(loan->bytes.data());
    py::capsule give_back(loan.release(), [](void* p) {
      std::unique_ptr<Loan> l(static_cast<Loan*>(p));
      if (auto pool = l->home.lock()) {
        std::lock_guard<std::mutex> lock(pool->mutex_);
        if (pool->free_.size() < 4) pool->free_.push_back(std::move(l->bytes));
      }
    });
    return py::array_t<T>(shape, data, give_back);
  }

 private:
  std::mutex mutex_;
  std::vector<std::vector<uint8_t>> free_;
};

// A Python progress callback as a Progress observer: called with the GIL taken, from any thread.
// An exception it raises aborts the work; if it surfaces where the library cannot pass it on (a
// meter's destructor), rethrow_pending() raises it once the call is back.
struct ProgressCallback {
  Progress::Observer observer;
  std::shared_ptr<std::optional<py::error_already_set>> pending = std::make_shared<std::optional<py::error_already_set>>();
  void rethrow_pending() {
    if (pending->has_value()) {
      py::error_already_set e = std::move(**pending);
      pending->reset();
      throw e;
    }
  }
};

ProgressCallback progress_callback(const py::object& callback) {
  ProgressCallback p;
  if (callback.is_none()) return p;
  if (!PyCallable_Check(callback.ptr())) throw py::type_error("progress must be callable (label, done, total)");
  auto held = std::make_shared<py::object>(callback);
  auto pending = p.pending;
  p.observer = [held, pending](const std::string& label, uint64_t done, uint64_t total) {
    py::gil_scoped_acquire gil;
    if (pending->has_value()) return;  // already failed: stay quiet until the call unwinds
    try {
      (*held)(label, done, total);
    } catch (py::error_already_set& e) {
      pending->emplace(e);
      throw;
    }
  };
  return p;
}

// The matryoshka executable that runs imports in a child: $MATRYOSHKA_CLI, else the one this
// module was built beside, else the installed one, else the first on PATH.
std::string matryoshka_executable() {
  auto runnable = [](const std::string& path) { return !path.empty() && ::access(path.c_str(), X_OK) == 0; };
  if (const char* env = std::getenv("MATRYOSHKA_CLI")) {
    if (runnable(env)) return env;
    throw Error(std::string("MATRYOSHKA_CLI=") + env + " is not an executable file");
  }
  for (const char* baked : {MATRYOSHKA_BUILD_EXECUTABLE, MATRYOSHKA_INSTALL_EXECUTABLE})
    if (runnable(baked)) return baked;
  if (const char* path = std::getenv("PATH")) {
    std::string dirs = path;
    for (size_t at = 0; at <= dirs.size();) {
      const size_t end = std::min(dirs.find(':', at), dirs.size());
      const std::string candidate = dirs.substr(at, end - at) + "/matryoshka";
      if (end > at && runnable(candidate)) return candidate;
      at = end + 1;
    }
  }
  throw Error(std::string("OpenVDB and HDF5 files are imported in a child process (their libraries can crash on "
                          "hostile files), which needs the matryoshka executable: not found at ") +
              MATRYOSHKA_BUILD_EXECUTABLE + ", " + MATRYOSHKA_INSTALL_EXECUTABLE +
              " or on PATH; set MATRYOSHKA_CLI, or pass isolate=False to read in this process");
}

// --- volumes -----------------------------------------------------------------------------------

using VolumePtr = std::shared_ptr<Volume>;

VolumePtr open_volume(const std::string& path, uint64_t cache_bytes) {
  VolumeOpenOptions options;
  options.cache_bytes = cache_bytes;
  py::gil_scoped_release release;
  return std::make_shared<Volume>(path, options);
}

struct AxisSelection {
  uint64_t start = 0, stop = 0, step = 1;
  bool drop = false;  // an integer index: the axis disappears from the result
  uint64_t count() const { return stop > start ? (stop - start + step - 1) / step : 0; }
};

AxisSelection select_axis(const py::handle& key, uint64_t size, const char* axis) {
  AxisSelection s;
  if (py::isinstance<py::slice>(key)) {
    py::ssize_t start, stop, step, length;
    if (!py::reinterpret_borrow<py::slice>(key).compute(py::ssize_t(size), &start, &stop, &step, &length))
      throw py::error_already_set();
    if (step < 0) throw py::value_error(std::string("slice of ") + axis + ": negative steps are not supported");
    s.start = uint64_t(start);
    s.stop = length > 0 ? uint64_t(start + (length - 1) * step + 1) : s.start;
    s.step = uint64_t(step);
    return s;
  }
  if (py::isinstance<py::bool_>(key) || !PyIndex_Check(key.ptr()))
    throw py::type_error(std::string("index of ") + axis + " must be an integer or a slice, not " +
                         py::str(py::type::handle_of(key).attr("__name__")).cast<std::string>());
  const int64_t i = py::int_(py::reinterpret_borrow<py::object>(key)).cast<int64_t>();
  const int64_t n = int64_t(size);
  if (i < -n || i >= n)
    throw py::index_error(std::string("index ") + std::to_string(i) + " is out of range for " + axis + " of size " +
                          std::to_string(size));
  s.start = uint64_t(i < 0 ? i + n : i);
  s.stop = s.start + 1;
  s.drop = true;
  return s;
}

// v[z, y, x]: the box read from the bricks it meets; strided z reads only the chosen planes.
py::object read_voxels(const Volume& volume, const py::object& key) {
  std::vector<py::object> keys;
  if (py::isinstance<py::tuple>(key)) {
    for (const auto& k : py::reinterpret_borrow<py::tuple>(key)) keys.push_back(py::reinterpret_borrow<py::object>(k));
  } else {
    keys.push_back(key);
  }
  // Expand one Ellipsis, then pad with full slices.
  size_t ellipses = 0;
  for (const auto& k : keys) ellipses += k.is(py::ellipsis());
  if (ellipses > 1) throw py::index_error("an index can only have a single ellipsis ('...')");
  if (keys.size() - ellipses > 3)
    throw py::index_error("too many indices: a volume has 3 axes [z, y, x], " + std::to_string(keys.size() - ellipses) +
                          " were given");
  std::vector<py::object> full;
  for (const auto& k : keys) {
    if (k.is(py::ellipsis())) {
      for (size_t n = 0; n < 3 - (keys.size() - 1); ++n) full.push_back(py::slice(py::none(), py::none(), py::none()));
    } else {
      full.push_back(k);
    }
  }
  while (full.size() < 3) full.push_back(py::slice(py::none(), py::none(), py::none()));
  const Dims& d = volume.dims();
  const AxisSelection z = select_axis(full[0], d[2], "z"), y = select_axis(full[1], d[1], "y"),
                      x = select_axis(full[2], d[0], "x");
  const uint64_t bx = x.stop - x.start, by = y.stop - y.start;
  const uint64_t nx = x.count(), ny = y.count(), nz = z.count();
  const uint64_t vs = voxel_size(volume.type());
  py::array result(numpy_dtype(volume.type()),
                   std::vector<py::ssize_t>{py::ssize_t(nz), py::ssize_t(ny), py::ssize_t(nx)});
  if (nx * ny * nz > 0) {
    auto* out = static_cast<uint8_t*>(result.mutable_data());
    const bool dense_xy = x.step == 1 && y.step == 1;
    std::vector<uint8_t> plane(dense_xy ? 0 : bx * by * vs);
    py::gil_scoped_release release;
    if (dense_xy && z.step == 1) {
      read_region(volume, VoxelBox{{x.start, y.start, z.start}, {x.stop, y.stop, z.stop}}, out);
    } else {
      for (uint64_t k = 0; k < nz; ++k) {
        const uint64_t zz = z.start + k * z.step;
        const VoxelBox box{{x.start, y.start, zz}, {x.stop, y.stop, zz + 1}};
        uint8_t* to = out + k * nx * ny * vs;
        if (dense_xy) {
          read_region(volume, box, to);
          continue;
        }
        read_region(volume, box, plane.data());
        for (uint64_t j = 0; j < ny; ++j)
          for (uint64_t i = 0; i < nx; ++i)
            std::memcpy(to + (j * nx + i) * vs, plane.data() + ((j * y.step) * bx + i * x.step) * vs, vs);
      }
    }
  }
  std::vector<py::ssize_t> shape;
  if (!z.drop) shape.push_back(py::ssize_t(nz));
  if (!y.drop) shape.push_back(py::ssize_t(ny));
  if (!x.drop) shape.push_back(py::ssize_t(nx));
  if (shape.size() == 3) return result;
  py::tuple dims_kept(shape.size());
  for (size_t k = 0; k < shape.size(); ++k) dims_kept[k] = shape[k];
  py::object kept = result.attr("reshape")(dims_kept);
  if (shape.empty()) return kept.attr("item")();  // v[z, y, x]: a Python number
  return kept;
}

VolumeDescription description_of(const std::string& path, Dims dims, VoxelType type, const py::object& spacing,
                                  const py::object& origin, const std::string& encoding, uint32_t brick,
                                  int zstd_level) {
  VolumeDescription d;
  d.dims = dims;
  d.type = type;
  d.spacing = numbers<3>(spacing, "spacing (x, y, z)");
  d.origin = numbers<3>(origin, "origin (x, y, z)");
  d.encoding = encoding_of(encoding);
  d.brick_edge = brick;
  d.zstd_level = zstd_level;
  validate_description(d, path);
  return d;
}

// Feeds C-contiguous [z, y, x] slabs to a writer; reports slices written to the progress callback.
class SlabFeed {
 public:
  SlabFeed(const std::string& path, const VolumeDescription& d, Progress::Observer progress)
      : writer_(path, d), description_(d), progress_(std::move(progress)) {}
  void add(const py::handle& item) {
    py::array slab = py::array::ensure(item, py::array::c_style);
    if (!slab) throw py::type_error("slab " + std::to_string(slabs_) + " is not an array");
    const VoxelType t = voxel_type_of_array(slab, ("slab " + std::to_string(slabs_)).c_str());
    if (t != description_.type)
      throw py::type_error("slab " + std::to_string(slabs_) + " has dtype " + voxel_type_name(t) + ", the volume is " +
                           voxel_type_name(description_.type));
    const Dims& d = description_.dims;
    uint64_t slices = 1;
    if (slab.ndim() == 3) slices = uint64_t(slab.shape(0));
    if ((slab.ndim() != 2 && slab.ndim() != 3) || uint64_t(slab.shape(slab.ndim() - 1)) != d[0] ||
        uint64_t(slab.shape(slab.ndim() - 2)) != d[1]) {
      std::string shape;
      for (py::ssize_t k = 0; k < slab.ndim(); ++k) shape += (k ? ", " : "") + std::to_string(slab.shape(k));
      throw py::value_error("slab " + std::to_string(slabs_) + " has shape (" + shape + "): expected (slices, " +
                            std::to_string(d[1]) + ", " + std::to_string(d[0]) + ") or (" + std::to_string(d[1]) +
                            ", " + std::to_string(d[0]) + ") for dims (x, y, z) = (" + std::to_string(d[0]) + ", " +
                            std::to_string(d[1]) + ", " + std::to_string(d[2]) + ")");
    }
    if (slices_ + slices > d[2])
      throw py::value_error("the slabs hold more than dims z = " + std::to_string(d[2]) + " slices");
    {
      py::gil_scoped_release release;
      writer_.write_slices(slab.data(), slices);
    }
    slices_ += slices;
    ++slabs_;
    if (progress_) progress_("write_volume", slices_, d[2]);
  }
  void finish() {
    py::gil_scoped_release release;
    writer_.finish();
  }

 private:
  VolumeWriter writer_;
  VolumeDescription description_;
  Progress::Observer progress_;
  uint64_t slices_ = 0, slabs_ = 0;
};

void write_volume_py(const std::string& path, const py::object& data, const py::object& dims,
                     const py::object& dtype, const py::object& spacing, const py::object& origin,
                     const std::string& encoding, uint32_t brick, int zstd_level, const py::object& progress) {
  ProgressCallback callback = progress_callback(progress);
  const Progress::Observer& observer = callback.observer;
  if (py::isinstance<py::array>(data)) {
    py::array a = py::reinterpret_borrow<py::array>(data);
    if (a.ndim() != 3)
      throw py::value_error("write_volume takes a 3-D array indexed [z, y, x], not " + std::to_string(a.ndim()) +
                            "-D (for slabs, pass an iterable of arrays with dims= and dtype=)");
    const VoxelType t = voxel_type_of_array(a, "the array");
    if (!dtype.is_none() && voxel_type_of(dtype) != t)
      throw py::type_error(std::string("dtype ") + voxel_type_name(voxel_type_of(dtype)) + " does not match the array's " +
                           voxel_type_name(t));
    const Dims shape{uint64_t(a.shape(2)), uint64_t(a.shape(1)), uint64_t(a.shape(0))};
    if (!dims.is_none() && dims_of(dims) != shape) throw py::value_error("dims do not match the array's shape (x, y, z)");
    if (shape[0] * shape[1] * shape[2] == 0) throw py::value_error("the array is empty");
    SlabFeed feed(path, description_of(path, shape, t, spacing, origin, encoding, brick, zstd_level), observer);
    feed.add(a);
    feed.finish();
    return;
  }
  if (py::isinstance<py::str>(data) || py::isinstance<py::bytes>(data) || !py::hasattr(data, "__iter__"))
    throw py::type_error("write_volume takes a 3-D numpy array or an iterable of [z, y, x] slabs");
  if (dims.is_none() || dtype.is_none())
    throw py::type_error("write_volume from slabs needs dims=(x, y, z) and dtype=");
  SlabFeed feed(path, description_of(path, dims_of(dims), voxel_type_of(dtype), spacing, origin, encoding, brick, zstd_level),
                observer);
  for (const py::handle item : data) feed.add(item);
  feed.finish();
  callback.rethrow_pending();
}

// --- trees -------------------------------------------------------------------------------------

struct Tree {
  std::shared_ptr<IntervalTree> tree;
  VolumePtr volume;
};

Tree open_tree(const std::string& path, const py::object& volume) {
  Tree t;
  {
    py::gil_scoped_release release;
    t.tree = std::make_shared<IntervalTree>(path);
  }
  if (volume.is_none()) t.volume = open_volume(default_volume_for_tree(*t.tree), 0);
  else if (py::isinstance<py::str>(volume)) t.volume = open_volume(volume.cast<std::string>(), 0);
  else if (py::isinstance<Volume>(volume)) t.volume = volume.cast<VolumePtr>();
  else throw py::type_error("volume: expected an open volume or a path");
  t.tree->check_volume(*t.volume);
  return t;
}

double isovalue_of(const py::object& q) {
  if (py::isinstance<py::str>(q) || !PyNumber_Check(q.ptr())) throw py::type_error("isovalue must be a number");
  const double v = q.cast<double>();
  if (!std::isfinite(v)) throw py::value_error("isovalue must be finite");
  return v;
}

py::array_t<uint32_t> query_tree(const Tree& t, const py::object& q) {
  const double isovalue = isovalue_of(q);
  std::vector<uint32_t> cells;
  {
    py::gil_scoped_release release;
    t.tree->query(*t.volume, isovalue, [&](std::span<const ActiveCell> batch) {
      const auto* p = reinterpret_cast<const uint32_t*>(batch.data());
      static_assert(sizeof(ActiveCell) == 12);
      cells.insert(cells.end(), p, p + 3 * batch.size());
    });
  }
  const py::ssize_t n = py::ssize_t(cells.size() / 3);
  return adopt(std::move(cells), {n, 3});
}

uint64_t count_tree(const Tree& t, const py::object& q) {
  const double isovalue = isovalue_of(q);
  py::gil_scoped_release release;
  return t.tree->query(*t.volume, isovalue, [](std::span<const ActiveCell>) {}).active_cells;
}

// --- rendering ---------------------------------------------------------------------------------

struct Frame {
  py::array_t<uint8_t> rgba;  // what save() and _repr_png_() encode
  py::array depth;
  py::object stats;
  uint32_t width = 0, height = 0;
};

std::vector<Surface> surfaces_of(const py::object& value) {
  std::vector<py::object> items;
  if (PyNumber_Check(value.ptr()) && !py::isinstance<py::str>(value)) items.push_back(value);
  else if (py::isinstance<py::str>(value) || !py::hasattr(value, "__iter__"))
    throw py::type_error("surfaces: a number or a list of isovalue or (isovalue, (r, g, b), opacity)");
  else
    for (const auto& s : value) items.push_back(py::reinterpret_borrow<py::object>(s));
  if (items.empty()) throw py::value_error("surfaces: a scene needs at least one isosurface");
  std::vector<Surface> out;
  for (size_t i = 0; i < items.size(); ++i) {
    Surface s;
    py::object item = items[i];
    if (py::isinstance<py::str>(item) || (!PyNumber_Check(item.ptr()) && !py::isinstance<py::sequence>(item)))
      throw py::type_error("surface " + std::to_string(i) + ": the isovalue must be a number, or (isovalue, (r, g, b), opacity)");
    py::tuple parts = PyNumber_Check(item.ptr()) ? py::make_tuple(item) : py::tuple(item);
    if (parts.size() < 1 || parts.size() > 3)
      throw py::value_error("surface " + std::to_string(i) + ": expected isovalue or (isovalue, (r, g, b), opacity)");
    s.isovalue = isovalue_of(parts[0]);
    if (items.size() > 1) s.color = palette_color(i);  // as `render --iso A --iso B` colours them
    if (parts.size() >= 2) {
      const auto c = numbers<3>(parts[1], "surface colour (r, g, b)");
      s.color = {float(c[0]), float(c[1]), float(c[2])};
    }
    if (parts.size() == 3) s.opacity = float(parts[2].cast<double>());
    for (float c : s.color)
      if (!(c >= 0 && c <= 1)) throw py::value_error("surface " + std::to_string(i) + ": colour components must be in [0, 1]");
    if (!(s.opacity >= 0 && s.opacity <= 1))
      throw py::value_error("surface " + std::to_string(i) + ": opacity must be in [0, 1]");
    out.push_back(s);
  }
  return out;
}

std::string path_of(const py::object& value, const char* what) {
  if (py::isinstance<py::str>(value)) return value.cast<std::string>();
  if (py::isinstance<Volume>(value)) return value.cast<VolumePtr>()->path();
  if (py::isinstance<Tree>(value)) return value.cast<const Tree&>().tree->path();
  if (py::hasattr(value, "__fspath__")) return py::str(value.attr("__fspath__")()).cast<std::string>();
  throw py::type_error(std::string(what) + ": expected an open volume/tree or a path");
}

struct RenderArguments {
  py::object surfaces, view, direction, up, background;
  uint32_t size = 512, width = 0, height = 0, orbit = 0;
  double zoom = 1, march_step = 0.25;
  std::string renderer = "matryoshka", method = "exact";
  bool shading = true, layer_culling = true;
  int threads = 0;
};

RenderJob job_of(const std::string& volume_path, const std::string& tree_path, const RenderArguments& a) {
  RenderJob job;
  Scene& s = job.scene;
  s.volume_path = volume_path;
  s.tree_path = tree_path;
  s.surfaces = surfaces_of(a.surfaces);
  const auto view = numbers<2>(a.view, "view (azimuth, elevation)");
  s.camera.azimuth = view[0];
  s.camera.elevation = view[1];
  if (!a.direction.is_none()) {
    const auto d = numbers<3>(a.direction, "direction (x, y, z)");
    s.camera.direction = Vec3{d[0], d[1], d[2]};
  }
  const auto up = numbers<3>(a.up, "up (x, y, z)");
  s.camera.up = Vec3{up[0], up[1], up[2]};
  if (!(a.zoom > 0)) throw py::value_error("zoom must be positive");
  s.camera.zoom = a.zoom;
  s.camera.width = a.width ? a.width : a.size;
  s.camera.height = a.height ? a.height : a.size;
  if (!parse_renderer(a.renderer, s.renderer))
    throw py::value_error("renderer '" + a.renderer + "': expected matryoshka, reference or raycast");
  if (!parse_intersection_method(a.method, s.method))
    throw py::value_error("method '" + a.method + "': expected exact, marmitt, neubauer, linear or march");
  if (!(a.march_step > 0)) throw py::value_error("march_step must be positive");
  s.march_step = a.march_step;
  const auto bg = numbers<4>(a.background, "background (r, g, b, a)");
  s.background = {float(bg[0]), float(bg[1]), float(bg[2]), float(bg[3])};
  s.shading.enabled = a.shading;
  s.layer_culling = a.layer_culling;
  job.orbit_frames = a.orbit;
  return job;
}

// Session(v, t): one RenderSession kept across renders (layers re-queried only for new isovalues).
class Session {
 public:
  Session(const py::object& volume, const py::object& tree)
      : volume_path_(path_of(volume, "volume")), tree_path_(tree.is_none() ? "" : path_of(tree, "tree")) {}

  std::shared_ptr<Frame> render(const RenderArguments& a) {
    RenderJob job = job_of(volume_path_, tree_path_, a);
    auto frame = std::make_shared<Frame>();
    nlohmann::json report;
    std::unique_ptr<BufferPool::Loan> rgba, depth;
    {
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(mutex_);  // one frame at a time per session, whichever Python thread asks
      ThreadLimit limit(a.threads);
      if (!session_ || session_->scene().renderer != job.scene.renderer)
        session_ = std::make_unique<RenderSession>(job.scene);
      report = run_render_job(*session_, job, &result_);  // result_'s image memory is reused
      const Image& image = result_.image;
      rgba = BufferPool::take(pool_, uint64_t(image.width) * image.height * 4);
      to_rgba8(image, job.scene.background.data(), rgba->bytes.data());  // the one copy into the numpy image
      depth = BufferPool::take(pool_, image.depth.size() * sizeof(double));
      std::memcpy(depth->bytes.data(), image.depth.data(), depth->bytes.size());  // the session keeps its buffer
    }
    frame->width = result_.image.width;
    frame->height = result_.image.height;
    const py::ssize_t h = frame->height, w = frame->width;
    frame->rgba = BufferPool::array<uint8_t>(std::move(rgba), {h, w, 4});
    frame->depth = BufferPool::array<double>(std::move(depth), {h, w});
    frame->stats = to_python(report);
    return frame;
  }
  const std::string& volume_path() const { return volume_path_; }
  const std::string& tree_path() const { return tree_path_; }

 private:
  std::string volume_path_, tree_path_;
  std::mutex mutex_;
  std::unique_ptr<RenderSession> session_;
  FrameResult result_;
  std::shared_ptr<BufferPool> pool_ = std::make_shared<BufferPool>();
};

}  // namespace

// pybind11 keywords for render(): the same for mk.render and Session.render.
#define MATRYOSHKA_RENDER_KEYWORDS                                                                              \
  py::kw_only(), py::arg("surfaces"), py::arg("view") = py::make_tuple(30.0, 25.0), py::arg("size") = 512,        \
      py::arg("width") = 0, py::arg("height") = 0, py::arg("zoom") = 1.0, py::arg("direction") = py::none(),      \
      py::arg("up") = py::make_tuple(0.0, 0.0, 1.0), py::arg("renderer") = "matryoshka",                          \
      py::arg("method") = "exact", py::arg("march_step") = 0.25,                                                  \
      py::arg("background") = py::make_tuple(0.08f, 0.08f, 0.1f, 1.0f), py::arg("shading") = true,                \
      py::arg("layer_culling") = true, py::arg("orbit") = 0, py::arg("threads") = 0

namespace {
RenderArguments render_arguments(py::object surfaces, py::object view, uint32_t size, uint32_t width, uint32_t height,
                                 double zoom, py::object direction, py::object up, std::string renderer,
                                 std::string method, double march_step, py::object background, bool shading,
                                 bool layer_culling, uint32_t orbit, int threads) {
  RenderArguments a;
  a.surfaces = surfaces;
  a.view = view;
  a.size = size;
  a.width = width;
  a.height = height;
  a.zoom = zoom;
  a.direction = direction;
  a.up = up;
  a.renderer = renderer;
  a.method = method;
  a.march_step = march_step;
  a.background = background;
  a.shading = shading;
  a.layer_culling = layer_culling;
  a.orbit = orbit;
  a.threads = threads;
  return a;
}
}  // namespace

PYBIND11_MODULE(matryoshka, m) {
  m.doc() = "Matryoshka: out-of-core isosurface raytracing of structured volumes (bindings over the C++ library)";
  m.attr("__version__") = "0.1.0";

  static py::exception<Error> error(m, "Error", PyExc_RuntimeError);
  error.doc() = "A Matryoshka library error: the one-line message the CLI prints (file, field, expected).";
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const Error& e) {
      PyErr_SetString(error.ptr(), e.what());
    }
  });

  py::class_<Volume, VolumePtr>(m, "Volume", "A mapped volume file; v[z, y, x] reads voxels from the bricks it meets")
      .def_property_readonly("path", &Volume::path)
      .def_property_readonly("dims", [](const Volume& v) { return py::make_tuple(v.dims()[0], v.dims()[1], v.dims()[2]); },
                             "voxels along (x, y, z)")
      .def_property_readonly("shape", [](const Volume& v) { return py::make_tuple(v.dims()[2], v.dims()[1], v.dims()[0]); },
                             "(z, y, x), the shape of v[...]")
      .def_property_readonly("ndim", [](const Volume&) { return 3; })
      .def_property_readonly("dtype", [](const Volume& v) { return numpy_dtype(v.type()); })
      .def_property_readonly("spacing", [](const Volume& v) {
        const auto& s = v.header().spacing;
        return py::make_tuple(s[0], s[1], s[2]);
      })
      .def_property_readonly("origin", [](const Volume& v) {
        const auto& o = v.header().origin;
        return py::make_tuple(o[0], o[1], o[2]);
      })
      .def_property_readonly("min", [](const Volume& v) { return v.header().value_min; })
      .def_property_readonly("max", [](const Volume& v) { return v.header().value_max; })
      .def_property_readonly("mean", [](const Volume& v) { return v.header().value_mean; })
      .def_property_readonly("brick", [](const Volume& v) { return v.header().brick_edge; })
      .def_property_readonly("bytes_touched", &Volume::bytes_touched, "bytes of bricks read so far (each once)")
      .def_property_readonly("bricks_touched", &Volume::bricks_touched)
      .def("info", [](const Volume& v) { return to_python(describe_volume(v)); }, "what `matryoshka info --json` prints")
      .def(
          "advise",
          [](const Volume& v, const std::string& pattern) {
            if (pattern == "random") v.advise_random();
            else if (pattern == "sequential") v.advise_sequential();
            else throw py::value_error("advise takes 'random' (no read-around: region reads fetch their bricks only) or 'sequential'");
          },
          py::arg("pattern"), "Tells the kernel how the mapped file will be read")
      .def("__getitem__", &read_voxels, py::arg("key"))
      .def("__repr__", [](const Volume& v) {
        return "<matryoshka.Volume '" + v.path() + "' dims=(" + std::to_string(v.dims()[0]) + ", " +
               std::to_string(v.dims()[1]) + ", " + std::to_string(v.dims()[2]) + ") " + voxel_type_name(v.type()) + ">";
      });

  m.def("open_volume", &open_volume, py::arg("path"), py::kw_only(), py::arg("cache_bytes") = 0,
        "Maps a volume file (checks its header and brick table); cache_bytes bounds decompressed zstd bricks");

  m.def("write_volume", &write_volume_py, py::arg("path"), py::arg("data"), py::kw_only(), py::arg("dims") = py::none(),
        py::arg("dtype") = py::none(), py::arg("spacing") = py::make_tuple(1.0, 1.0, 1.0),
        py::arg("origin") = py::make_tuple(0.0, 0.0, 0.0), py::arg("encoding") = "raw", py::arg("brick") = kDefaultBrickEdge,
        py::arg("zstd_level") = 3, py::arg("progress") = py::none(),
        "Writes a volume file from a 3-D array indexed [z, y, x], or from an iterable of [z, y, x] slabs "
        "(dims=(x, y, z) and dtype= required) so that the volume never has to fit in memory");

  m.def(
      "generate",
      [](const std::string& output, const std::string& field, const py::object& dims, const py::object& dtype,
         uint64_t seed, const py::object& spacing, uint32_t brick, const std::string& encoding, int zstd_level,
         int threads, const py::object& progress) {
        GenerateOptions o;
        const auto f = parse_field(field);
        if (!f) throw py::value_error("unknown field '" + field + "': expected sphere, torus, marschner-lobb or noise");
        o.field = *f;
        o.dims = dims_of(dims);
        o.type = voxel_type_of(dtype);
        o.seed = seed;
        o.spacing = numbers<3>(spacing, "spacing (x, y, z)");
        o.brick_edge = brick;
        o.encoding = encoding_of(encoding);
        o.zstd_level = zstd_level;
        ProgressCallback callback = progress_callback(progress);
        {
          Progress::ObserverScope scope(callback.observer);
          py::gil_scoped_release release;
          ThreadLimit limit(threads);
          generate_volume(output, o);
        }
        callback.rethrow_pending();
      },
      py::arg("output"), py::arg("field") = "sphere", py::kw_only(), py::arg("dims") = py::make_tuple(64, 64, 64),
      py::arg("dtype") = "u8", py::arg("seed") = 1, py::arg("spacing") = py::make_tuple(1.0, 1.0, 1.0),
      py::arg("brick") = kDefaultBrickEdge, py::arg("encoding") = "raw", py::arg("zstd_level") = 3,
      py::arg("threads") = 0, py::arg("progress") = py::none(),
      "`matryoshka generate`: a procedural volume (sphere, torus, marschner-lobb, noise)");

  m.def(
      "import_file",
      [](const std::string& input, const std::string& output, const std::string& format, const py::object& dims,
         const py::object& dtype, const std::string& endian, const py::object& spacing, uint64_t skip,
         const std::string& grid, const py::object& bbox, const py::object& range, bool magnitude,
         const std::string& dataset, const std::string& order, const py::object& index, uint64_t memory,
         uint32_t brick, const std::string& encoding, int zstd_level, int threads, const py::object& progress,
         bool isolate, double time_limit) {
        ImportOptions o;
        const auto f = parse_import_format(format);
        if (!f) throw py::value_error("unknown format '" + format + "': expected raw, nrrd, voreen, vdb or hdf5");
        o.format = *f;
        if (!dims.is_none()) o.dims = dims_of(dims);
        if (!dtype.is_none()) o.type = voxel_type_of(dtype);
        if (endian != "little" && endian != "big") throw py::value_error("endian takes little or big");
        o.big_endian = endian == "big";
        if (!spacing.is_none()) o.spacing = numbers<3>(spacing, "spacing (x, y, z)");
        o.skip_bytes = skip;
        o.grid = grid;
        if (!bbox.is_none()) {
          const auto b = numbers<6>(bbox, "bbox (x0, y0, z0, x1, y1, z1)");
          o.bbox = std::array<int64_t, 6>{int64_t(b[0]), int64_t(b[1]), int64_t(b[2]),
                                          int64_t(b[3]), int64_t(b[4]), int64_t(b[5])};
        }
        if (!range.is_none()) o.range = numbers<2>(range, "range (lo, hi)");
        o.magnitude = magnitude;
        o.dataset = dataset;
        if (order != "zyx" && order != "xyz") throw py::value_error("order takes zyx or xyz");
        o.order_xyz = order == "xyz";
        if (!index.is_none()) o.index = index.cast<uint64_t>();
        o.memory_budget = memory;
        o.brick_edge = brick;
        o.encoding = encoding_of(encoding);
        o.zstd_level = zstd_level;
        // libhdf5 and OpenVDB can crash or hang on a hostile file: as in the CLI, they run in a
        // child process, so that becomes an exception instead of the end of this interpreter.
        const bool in_child = isolate && import_reader_needs_child(import_format_of(input, o));
        const std::string program = in_child ? matryoshka_executable() : std::string();
        ProgressCallback callback = progress_callback(progress);
        ImportReport r;
        {
          Progress::ObserverScope scope(callback.observer);
          py::gil_scoped_release release;
          ThreadLimit limit(threads);
          r = in_child ? import_volume_in_child(program, input, output, o, import_child_limits(o, time_limit), threads)
                       : import_volume(input, output, o);
        }
        callback.rethrow_pending();
        py::dict d;
        d["input"] = r.input;
        d["output"] = r.output;
        d["format"] = import_format_name(r.format);
        d["dims"] = py::make_tuple(r.dims[0], r.dims[1], r.dims[2]);
        d["type"] = voxel_type_name(r.type);
        d["bytes"] = r.bytes_written;
        d["seconds"] = r.seconds;
        return d;
      },
      py::arg("input"), py::arg("output"), py::kw_only(), py::arg("format") = "auto", py::arg("dims") = py::none(),
      py::arg("dtype") = py::none(), py::arg("endian") = "little", py::arg("spacing") = py::none(), py::arg("skip") = 0,
      py::arg("grid") = "", py::arg("bbox") = py::none(), py::arg("range") = py::none(), py::arg("magnitude") = false,
      py::arg("dataset") = "", py::arg("order") = "zyx", py::arg("index") = py::none(),
      py::arg("memory") = uint64_t(1) << 30, py::arg("brick") = kDefaultBrickEdge, py::arg("encoding") = "raw",
      py::arg("zstd_level") = 3, py::arg("threads") = 0, py::arg("progress") = py::none(), py::arg("isolate") = true,
      py::arg("time_limit") = 3600.0,
      "`matryoshka import`: raw, NRRD, Voreen, OpenVDB or HDF5 to a volume file; returns the report. OpenVDB and "
      "HDF5 files are read by the matryoshka executable in a child process (MATRYOSHKA_CLI names it) under "
      "time_limit seconds (0 = none), so a crash or hang in those libraries raises instead of ending Python; "
      "isolate=False reads them in this process");

  m.def(
      "preprocess",
      [](const std::string& volume, const std::string& output, const std::string& tree, const py::object& memory,
         int threads, const py::object& metacell, const py::object& range, const py::object& progress) {
        TreeBuildOptions o;
        if (!parse_tree_variant(tree, o.variant))
          throw py::value_error("unknown tree '" + tree + "': expected normal, grouped, ordered or compact");
        if (!memory.is_none()) o.memory_budget = memory.cast<uint64_t>();
        o.threads = threads;
        if (!metacell.is_none()) {
          if (o.variant != TreeVariant::compact) throw py::value_error("metacell applies to tree='compact' only");
          o.metacell_edge = metacell.cast<uint32_t>();
        }
        if (!range.is_none()) {
          const auto r = numbers<2>(range, "range (lo, hi)");
          o.range_low = r[0];
          o.range_high = r[1];
        }
        ProgressCallback callback = progress_callback(progress);
        TreeBuildReport r;
        {
          Progress::ObserverScope scope(callback.observer);
          py::gil_scoped_release release;
          r = build_tree_file(volume, output, o);
        }
        callback.rethrow_pending();
        return to_python(r.to_json());
      },
      py::arg("volume"), py::arg("output"), py::kw_only(), py::arg("tree") = "ordered", py::arg("memory") = py::none(),
      py::arg("threads") = 0, py::arg("metacell") = py::none(), py::arg("range") = py::none(),
      py::arg("progress") = py::none(),
      "`matryoshka preprocess`: builds an interval tree file in bounded memory; returns the build report");

  py::class_<Tree>(m, "Tree", "A mapped interval tree file and the volume it indexes")
      .def_property_readonly("path", [](const Tree& t) { return t.tree->path(); })
      .def_property_readonly("variant", [](const Tree& t) { return std::string(tree_variant_name(t.tree->variant())); })
      .def_property_readonly("cells", [](const Tree& t) { return t.tree->cell_count(); })
      .def_property_readonly("bytes_per_cell", [](const Tree& t) { return to_python(describe_tree(*t.tree)["bytes_per_cell"]); })
      .def_property_readonly("isovalue_range", [](const Tree& t) {
        return py::make_tuple(t.tree->header().range_low, t.tree->header().range_high);
      })
      .def_property_readonly("volume", [](const Tree& t) { return t.volume; })
      .def("info", [](const Tree& t) { return to_python(describe_tree(*t.tree)); }, "what `matryoshka info TREE --json` prints")
      .def("count", &count_tree, py::arg("isovalue"), "active cells (min <= q <= max over the 8 corners)")
      .def("query", &query_tree, py::arg("isovalue"), "active cells as an (N, 3) uint32 array of (x, y, z), each once")
      .def("__repr__", [](const Tree& t) {
        return "<matryoshka.Tree '" + t.tree->path() + "' " + tree_variant_name(t.tree->variant()) + ", " +
               std::to_string(t.tree->cell_count()) + " cells>";
      });

  m.def("open_tree", &open_tree, py::arg("path"), py::kw_only(), py::arg("volume") = py::none(),
        "Maps a tree file; its volume is `volume` (an open volume or a path) or the one named in the tree, beside it");

  py::class_<Frame, std::shared_ptr<Frame>>(m, "Frame", "A rendered frame")
      .def_readonly("rgba", &Frame::rgba, "(H, W, 4) uint8, top row first: the PNG's pixels")
      .def_readonly("depth", &Frame::depth, "(H, W) float64 ray parameter t of the first hit, inf where none")
      .def_readonly("stats", &Frame::stats, "what `matryoshka render --json` prints")
      .def_readonly("width", &Frame::width)
      .def_readonly("height", &Frame::height)
      .def(
          "save",
          [](const Frame& f, const py::object& path) {
            const std::string p = path_of(path, "path");
            py::gil_scoped_release release;
            write_png(p, f.rgba.data(), f.width, f.height);
          },
          py::arg("path"), "Writes the PNG `matryoshka render` writes")
      .def("_repr_png_", [](const Frame& f) {
        std::vector<uint8_t> png;
        {
          py::gil_scoped_release release;
          png = encode_png(f.rgba.data(), f.width, f.height);
        }
        return py::bytes(reinterpret_cast<const char*>(png.data()), png.size());
      })
      .def("__repr__", [](const Frame& f) {
        return "<matryoshka.Frame " + std::to_string(f.width) + "x" + std::to_string(f.height) + ">";
      });

  py::class_<Session>(m, "Session", "An open render session: layers are kept between renders")
      .def(py::init<const py::object&, const py::object&>(), py::arg("volume"), py::arg("tree") = py::none())
      .def(
          "render",
          [](Session& s, py::object surfaces, py::object view, uint32_t size, uint32_t width, uint32_t height, double zoom,
             py::object direction, py::object up, std::string renderer, std::string method, double march_step,
             py::object background, bool shading, bool layer_culling, uint32_t orbit, int threads) {
            return s.render(render_arguments(surfaces, view, size, width, height, zoom, direction, up, renderer, method,
                                             march_step, background, shading, layer_culling, orbit, threads));
          },
          MATRYOSHKA_RENDER_KEYWORDS, "Renders a frame (the first of an orbit) as `matryoshka render` does")
      .def_property_readonly("volume_path", &Session::volume_path)
      .def_property_readonly("tree_path", &Session::tree_path);

  m.def(
      "render",
      [](py::object volume, py::object tree, py::object surfaces, py::object view, uint32_t size, uint32_t width,
         uint32_t height, double zoom, py::object direction, py::object up, std::string renderer, std::string method,
         double march_step, py::object background, bool shading, bool layer_culling, uint32_t orbit, int threads) {
        Session s(volume, tree);
        return s.render(render_arguments(surfaces, view, size, width, height, zoom, direction, up, renderer, method,
                                         march_step, background, shading, layer_culling, orbit, threads));
      },
      py::arg("volume"), py::arg("tree") = py::none(), MATRYOSHKA_RENDER_KEYWORDS,
      "One frame of `matryoshka render`: surfaces=[q | (q, (r, g, b), opacity), ...]");

  // Measuring tools (src/core/memory_cap): for the benchmarks and tests of bounded memory.
  m.def("_memory_cap_available", [] {
    std::string why;
    const bool ok = memory_cap_available(&why);
    return py::make_tuple(ok, why);
  });
  m.def(
      "_run_with_memory_cap",
      [](const std::vector<std::string>& argv, uint64_t limit_bytes, const std::string& stdout_path,
         const std::string& stderr_path) {
        MemoryCapOptions o;
        o.limit_bytes = limit_bytes;
        o.stdout_path = stdout_path;
        o.stderr_path = stderr_path;
        MemoryCapResult r;
        {
          py::gil_scoped_release release;
          r = run_with_memory_cap(argv, o);
        }
        return to_python(r.to_json());
      },
      py::arg("argv"), py::arg("limit_bytes"), py::arg("stdout") = "", py::arg("stderr") = "");
  m.def("_drop_page_cache", [](const std::string& path) { drop_page_cache(path); }, py::arg("path"));
  m.def("_available_memory_bytes", &available_memory_bytes);
}
