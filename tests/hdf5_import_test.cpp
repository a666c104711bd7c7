// HDF5 import: the shared .h5 files (shapes, types, spacing and ranges from PROVENANCE.md; voxels
// compared with the dataset read whole through HDF5's own H5Dread), datasets written here through
// the HDF5 C API for every integer and float type in both byte orders, 4D datasets, spacing
// attributes, a budget far below the dataset (checked through the importer's peak-buffer counter
// and against a reference), and the refusals.
#include <hdf5.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/error.h"
#include "core/progress.h"
#include "core/sanitizers.h"
#include "import/import.h"
#include "test_support.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
namespace fs = std::filesystem;

struct Id {
  hid_t id;
  herr_t (*close)(hid_t);
  ~Id() {
    if (id >= 0) close(id);
  }
  operator hid_t() const { return id; }
};

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

std::string file_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

hid_t create_file(const std::string& path) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  return H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
}

struct Layout {
  std::vector<hsize_t> chunks;  // empty: contiguous
  bool gzip = false;
  bool shuffle = false;
};

// Writes `data` (in `memory_type`) as `path` (parents created) stored as `file_type`.
hid_t write_dataset(hid_t file, const std::string& path, hid_t file_type, hid_t memory_type,
                    const std::vector<hsize_t>& shape, const void* data, const Layout& layout = {}) {
  Id space{shape.empty() ? H5Screate(H5S_SCALAR) : H5Screate_simple(int(shape.size()), shape.data(), nullptr), H5Sclose};
  Id lcpl{H5Pcreate(H5P_LINK_CREATE), H5Pclose};
  H5Pset_create_intermediate_group(lcpl, 1);
  Id dcpl{H5Pcreate(H5P_DATASET_CREATE), H5Pclose};
  if (!layout.chunks.empty()) H5Pset_chunk(dcpl, int(layout.chunks.size()), layout.chunks.data());
  if (layout.shuffle) H5Pset_shuffle(dcpl);
  if (layout.gzip) H5Pset_deflate(dcpl, 4);
  const hid_t d = H5Dcreate2(file, path.c_str(), file_type, space, lcpl, dcpl, H5P_DEFAULT);
  EXPECT_GE(d, 0) << path;
  if (data) {
    EXPECT_GE(H5Dwrite(d, memory_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), 0) << path;
  }
  return d;
}

void put_attribute(hid_t object, const char* name, const std::vector<double>& values) {
  const hsize_t n = values.size();
  Id space{H5Screate_simple(1, &n, nullptr), H5Sclose};
  Id a{H5Acreate2(object, name, H5T_IEEE_F64LE, space, H5P_DEFAULT, H5P_DEFAULT), H5Aclose};
  H5Awrite(a, H5T_NATIVE_DOUBLE, values.data());
}

// The whole dataset through HDF5, as doubles, in HDF5 (C) order.
std::vector<double> read_dataset(const std::string& file_path, const std::string& path, std::vector<hsize_t>* shape = nullptr) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  Id file{H5Fopen(file_path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose};
  Id d{H5Dopen2(file, path.c_str(), H5P_DEFAULT), H5Dclose};
  Id space{H5Dget_space(d), H5Sclose};
  std::vector<hsize_t> s(size_t(H5Sget_simple_extent_ndims(space)));
  H5Sget_simple_extent_dims(space, s.data(), nullptr);
  if (shape) *shape = s;
  hsize_t n = 1;
  for (auto x : s) n *= x;
  std::vector<double> values(n);
  EXPECT_GE(H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()), 0);
  return values;
}

std::vector<double> all_voxels(const Volume& v) {
  const uint64_t dx = v.dims()[0], dy = v.dims()[1];
  std::vector<double> out(v.voxel_count());
  for (uint64_t i = 0; i < v.grid().brick_count(); ++i) {
    const BrickView b = v.brick(i);
    dispatch_voxel_type(v.type(), [&](auto tag) {
      using T = decltype(tag);
      const T* p = reinterpret_cast<const T*>(b.data);
      for (uint64_t z = 0; z < b.extent[2]; ++z)
        for (uint64_t y = 0; y < b.extent[1]; ++y)
          for (uint64_t x = 0; x < b.extent[0]; ++x)
            out[((b.origin[2] + z) * dy + b.origin[1] + y) * dx + b.origin[0] + x] =
                double(p[(z * b.extent[1] + y) * b.extent[0] + x]);
    });
  }
  return out;
}

// Every voxel against the dataset (n0, n1, n2 in HDF5 order): zyx means x is the last axis.
void expect_volume_equals(const Volume& v, const std::vector<double>& data, const std::array<uint64_t, 3>& n,
                          bool order_xyz) {
  const Dims expected_dims = order_xyz ? Dims{n[0], n[1], n[2]} : Dims{n[2], n[1], n[0]};
  ASSERT_EQ(v.dims(), expected_dims);
  const std::vector<double> voxels = all_voxels(v);
  const Dims d = v.dims();
  for (uint64_t z = 0; z < d[2]; ++z)
    for (uint64_t y = 0; y < d[1]; ++y)
      for (uint64_t x = 0; x < d[0]; ++x) {
        const uint64_t source = order_xyz ? (x * n[1] + y) * n[2] + z : (z * n[1] + y) * n[2] + x;
        ASSERT_EQ(voxels[(z * d[1] + y) * d[0] + x], data[source]) << "voxel " << x << " " << y << " " << z;
      }
  EXPECT_EQ(v.voxel(d[0] - 1, 0, d[2] - 1), voxels[(d[2] - 1) * d[1] * d[0] + d[0] - 1]);
}

std::string expect_refusal(const std::string& input, const std::string& output, const ImportOptions& o) {
  try {
    import_hdf5(input, output, o);
  } catch (const Error& e) {
    EXPECT_FALSE(fs::exists(output)) << "output left behind";
    const std::string m = e.what();
    EXPECT_EQ(m.find('\n'), std::string::npos) << m;
    EXPECT_EQ(m.rfind(input, 0), 0u) << "message should name the file: " << m;
    return m;
  }
  ADD_FAILURE() << "import of " << input << " should have been refused";
  return "";
}

ImportOptions dataset_options(const std::string& dataset) {
  ImportOptions o;
  o.dataset = dataset;
  return o;
}

// ---------------------------------------------------------------- shared files

TEST(Hdf5Import, OpenPmdFieldInBothOrders) {
  MATRYOSHKA_REQUIRE_SHARED(input, "h5_openpmd_femm3d/example-femm-3d.h5");
  ScratchDirectory dir;
  std::vector<hsize_t> shape;
  const std::vector<double> bz = read_dataset(input, "/data/1/meshes/B/z", &shape);
  ASSERT_EQ(shape, (std::vector<hsize_t>{47, 47, 47}));
  {
    // openPMD dataOrder C with axisLabels x,y,z: the first axis is x.
    ImportOptions o = dataset_options("/data/1/meshes/B/z");
    o.order_xyz = true;
    ImportStatistics stats;
    o.statistics = &stats;
    import_hdf5(input, dir.path("bz.vol"), o);
    Volume v(dir.path("bz.vol"));
    EXPECT_EQ(v.type(), VoxelType::f64);
    EXPECT_EQ(stats.source_type, "f64 little-endian");
    // PROVENANCE: gridSpacing [0.05,0.05,0.125], gridGlobalOffset [-1.15,-1.15,-0.375], Bz -0.002136..0.009182.
    EXPECT_EQ(v.header().spacing, (std::array<double, 3>{0.05, 0.05, 0.125}));
    EXPECT_EQ(v.header().origin, (std::array<double, 3>{-1.15, -1.15, -0.375}));
    EXPECT_NEAR(v.header().value_min, -0.002136, 1e-6);
    EXPECT_NEAR(v.header().value_max, 0.009182, 1e-6);
    expect_volume_equals(v, bz, {47, 47, 47}, true);
  }
  {
    // Default order: the last axis is x, so the field comes out transposed and so does the spacing.
    import_hdf5(input, dir.path("bz_zyx.vol"), dataset_options("/data/1/meshes/B/z"));
    Volume v(dir.path("bz_zyx.vol"));
    EXPECT_EQ(v.header().spacing, (std::array<double, 3>{0.125, 0.05, 0.05}));
    expect_volume_equals(v, bz, {47, 47, 47}, false);
  }
  {
    ImportOptions o = dataset_options("data/1/meshes/B/x");  // leading slash optional
    o.order_xyz = true;
    import_hdf5(input, dir.path("bx.vol"), o);
    Volume v(dir.path("bx.vol"));
    EXPECT_NEAR(v.header().value_min, -0.005217, 1e-6);
    EXPECT_NEAR(v.header().value_max, 0.005217, 1e-6);
  }
  // E/x is a constant record component: a group with a value attribute, no data.
  const std::string m = expect_refusal(input, dir.path("ex.vol"), dataset_options("/data/1/meshes/E/x"));
  EXPECT_NE(m.find("is a group"), std::string::npos) << m;
  EXPECT_NE(m.find("constant record"), std::string::npos) << m;
  EXPECT_NE(m.find("/data/1/meshes/B/x"), std::string::npos) << m;
}

TEST(Hdf5Import, CremiGzipThinAnisotropic) {
  MATRYOSHKA_REQUIRE_SHARED(input, "h5_cremi/sample_B_20160708_frags_46_50.hdf");
  ScratchDirectory dir;
  {
    import_hdf5(input, dir.path("raw.vol"), dataset_options("/volumes/raw"));
    Volume v(dir.path("raw.vol"));
    // PROVENANCE: (5, 500, 500) uint8, values 27..196, resolution [40, 4, 4] nm (z y x).
    EXPECT_EQ(v.dims(), (Dims{500, 500, 5}));
    EXPECT_EQ(v.type(), VoxelType::u8);
    EXPECT_EQ(v.header().spacing, (std::array<double, 3>{4, 4, 40}));
    EXPECT_EQ(v.header().value_min, 27);
    EXPECT_EQ(v.header().value_max, 196);
    expect_volume_equals(v, read_dataset(input, "/volumes/raw"), {5, 500, 500}, false);
  }
  {
    import_hdf5(input, dir.path("membrane.vol"), dataset_options("/volumes/membrane"));
    Volume v(dir.path("membrane.vol"));
    EXPECT_EQ(v.header().value_min, 31);
    EXPECT_EQ(v.header().value_max, 247);
  }
  {
    // int64 labels: exact in f64.
    import_hdf5(input, dir.path("fragments.vol"), dataset_options("/volumes/labels/fragments"));
    Volume v(dir.path("fragments.vol"));
    EXPECT_EQ(v.type(), VoxelType::f64);
    expect_volume_equals(v, read_dataset(input, "/volumes/labels/fragments"), {5, 500, 500}, false);
  }
  // Four candidate volumes: the importer will not guess.
  const std::string m = expect_refusal(input, dir.path("x.vol"), {});
  for (const char* p : {"/volumes/raw", "/volumes/membrane", "/volumes/labels/fragments", "/volumes/labels/neuron_ids"})
    EXPECT_NE(m.find(p), std::string::npos) << m;
}

TEST(Hdf5Import, EnzoBigEndianGrids) {
  MATRYOSHKA_REQUIRE_SHARED(input, "h5_enzo/moving7_0010.cpu0000");
  ScratchDirectory dir;
  // PROVENANCE: Density shapes of Grid00000001..10 and the ranges.
  const std::vector<std::vector<hsize_t>> shapes = {{16, 16, 16}, {10, 10, 10}, {12, 12, 10}, {10, 10, 2},
                                                    {20, 20, 20}, {20, 20, 20}, {16, 16, 16}, {12, 12, 12},
                                                    {10, 10, 10}, {10, 10, 8}};
  double overall_max = 0;
  for (size_t g = 0; g < shapes.size(); ++g) {
    char name[64];
    std::snprintf(name, sizeof name, "/Grid%08zu/Density", g + 1);
    const std::string out = dir.path("density" + std::to_string(g + 1) + ".vol");
    ImportStatistics stats;
    ImportOptions o = dataset_options(name);
    o.statistics = &stats;
    import_hdf5(input, out, o);
    Volume v(out);
    EXPECT_EQ(stats.source_type, "f32 big-endian");
    EXPECT_EQ(v.type(), VoxelType::f32);
    std::vector<hsize_t> shape;
    const auto data = read_dataset(input, name, &shape);
    EXPECT_EQ(shape, shapes[g]) << name;
    expect_volume_equals(v, data, {shape[0], shape[1], shape[2]}, false);
    if (g == 0) {
      EXPECT_NEAR(v.header().value_min, 0.0997, 1e-4);
      EXPECT_NEAR(v.header().value_max, 22.18, 1e-2);
    }
    overall_max = std::max(overall_max, v.header().value_max);
  }
  EXPECT_NEAR(overall_max, 2.6e5, 0.1e5);  // "finest grids reach 2.6e5"

  const std::string missing = expect_refusal(input, dir.path("x.vol"), dataset_options("/Grid00000003/Pressure"));
  EXPECT_NE(missing.find("'/Grid00000003/Pressure'"), std::string::npos) << missing;
  EXPECT_NE(missing.find("/Grid00000001/Density"), std::string::npos) << missing;
  const std::string missing_group = expect_refusal(input, dir.path("x.vol"), dataset_options("/Grid99/Density"));
  EXPECT_NE(missing_group.find("no dataset"), std::string::npos) << missing_group;
  const std::string one_d = expect_refusal(input, dir.path("x.vol"), dataset_options("/Grid00000003/particle_mass"));
  EXPECT_NE(one_d.find("rank 1"), std::string::npos) << one_d;

  const nlohmann::json j = describe_hdf5(input);
  EXPECT_EQ(j["kind"], "hdf5");
  size_t densities = 0;
  for (const auto& d : j["datasets"])
    if (d["path"].get<std::string>().find("/Density") != std::string::npos) {
      ++densities;
      EXPECT_EQ(d["type"], "f32 big-endian");
      EXPECT_EQ(d["rank"], 3);
      EXPECT_TRUE(d["chunks"].is_null());
    }
  EXPECT_EQ(densities, 10u);
}

TEST(Hdf5Import, DescribeSharedFiles) {
  MATRYOSHKA_REQUIRE_SHARED(cremi, "h5_cremi/sample_B_20160708_frags_46_50.hdf");
  const nlohmann::json c = describe_hdf5(cremi);
  ASSERT_EQ(c["datasets"].size(), 4u);
  for (const auto& d : c["datasets"]) {
    EXPECT_EQ(d["shape"], nlohmann::json::parse("[5,500,500]"));
    EXPECT_EQ(d["filters"], nlohmann::json::parse("[\"deflate\"]"));
    EXPECT_EQ(d["type"], d["path"].get<std::string>().find("labels") != std::string::npos ? "i64 little-endian" : "u8");
  }
  MATRYOSHKA_REQUIRE_SHARED(femm, "h5_openpmd_femm3d/example-femm-3d.h5");
  const nlohmann::json f = describe_hdf5(femm);
  ASSERT_EQ(f["datasets"].size(), 3u);  // B/x, B/y, B/z; E is constant (no datasets)
  EXPECT_EQ(f["datasets"][2]["path"], "/data/1/meshes/B/z");
  EXPECT_EQ(f["datasets"][2]["chunks"], nlohmann::json::parse("[32,16,16]"));
  EXPECT_EQ(f["datasets"][2]["type"], "f64 little-endian");
  EXPECT_EQ(f["datasets"][2]["filters"], nlohmann::json::array());
}

// ---------------------------------------------------------------- datasets made here

template <typename T>
std::vector<T> pattern(uint64_t n, double lo, double hi, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::vector<T> v(n);
  for (uint64_t i = 0; i < n; ++i) {
    const double t = double(rng() % 1000001) / 1000000.0;
    v[i] = T(lo + (hi - lo) * t);
  }
  v[0] = T(lo);
  v[n - 1] = T(hi);
  return v;
}

struct TypeCase {
  const char* name;
  hid_t le, be, native;
  VoxelType expected;
  double lo, hi;
};

template <typename T>
void check_type(const TypeCase& c, bool big_endian, bool chunked, const std::string& dir_path) {
  const std::string in = dir_path + "/t.h5", out = dir_path + "/t.vol";
  fs::remove(out);
  const std::vector<hsize_t> shape = {7, 9, 11};
  const auto data = pattern<T>(7 * 9 * 11, c.lo, c.hi, 5);
  {
    Id file{create_file(in), H5Fclose};
    Layout layout;
    if (chunked) layout = {{3, 4, 5}, true, true};
    Id d{write_dataset(file, "/v", big_endian ? c.be : c.le, c.native, shape, data.data(), layout), H5Dclose};
  }
  ImportStatistics stats;
  ImportOptions o = dataset_options("/v");
  o.brick_edge = 4;
  o.statistics = &stats;
  import_hdf5(in, out, o);
  Volume v(out);
  EXPECT_EQ(v.type(), c.expected) << c.name;
  std::vector<double> expected(data.begin(), data.end());
  expect_volume_equals(v, expected, {7, 9, 11}, false);
  EXPECT_EQ(v.header().value_min, double(T(c.lo))) << c.name;
  EXPECT_EQ(v.header().value_max, double(T(c.hi))) << c.name;
  const std::string order = sizeof(T) == 1 ? "" : big_endian ? " big-endian" : " little-endian";
  EXPECT_EQ(stats.source_type, std::string(c.name) + order);
}

TEST(Hdf5Import, EveryTypeInBothByteOrders) {
  ScratchDirectory dir;
  const double big = 9007199254740992.0;  // 2^53, still exact
  const TypeCase cases[] = {
      {"u8", H5T_STD_U8LE, H5T_STD_U8BE, H5T_NATIVE_UINT8, VoxelType::u8, 0, 255},
      {"i8", H5T_STD_I8LE, H5T_STD_I8BE, H5T_NATIVE_INT8, VoxelType::i16, -128, 127},
      {"u16", H5T_STD_U16LE, H5T_STD_U16BE, H5T_NATIVE_UINT16, VoxelType::u16, 0, 65535},
      {"i16", H5T_STD_I16LE, H5T_STD_I16BE, H5T_NATIVE_INT16, VoxelType::i16, -32768, 32767},
      {"u32", H5T_STD_U32LE, H5T_STD_U32BE, H5T_NATIVE_UINT32, VoxelType::f64, 0, 4294967295.0},
      {"i32", H5T_STD_I32LE, H5T_STD_I32BE, H5T_NATIVE_INT32, VoxelType::f64, -2147483648.0, 2147483647.0},
      {"u64", H5T_STD_U64LE, H5T_STD_U64BE, H5T_NATIVE_UINT64, VoxelType::f64, 0, big},
      {"i64", H5T_STD_I64LE, H5T_STD_I64BE, H5T_NATIVE_INT64, VoxelType::f64, -big, big},
      {"f32", H5T_IEEE_F32LE, H5T_IEEE_F32BE, H5T_NATIVE_FLOAT, VoxelType::f32, -3.5e30, 1.25e-3},
      {"f64", H5T_IEEE_F64LE, H5T_IEEE_F64BE, H5T_NATIVE_DOUBLE, VoxelType::f64, -1e300, 1e-300},
  };
  for (const auto& c : cases)
    for (bool big_endian : {false, true})
      for (bool chunked : {false, true}) {
        SCOPED_TRACE(std::string(c.name) + (big_endian ? " BE" : " LE") + (chunked ? " chunked+gzip" : ""));
        const std::string n = c.name;
        if (n == "u8") check_type<uint8_t>(c, big_endian, chunked, dir.root().string());
        if (n == "i8") check_type<int8_t>(c, big_endian, chunked, dir.root().string());
        if (n == "u16") check_type<uint16_t>(c, big_endian, chunked, dir.root().string());
        if (n == "i16") check_type<int16_t>(c, big_endian, chunked, dir.root().string());
        if (n == "u32") check_type<uint32_t>(c, big_endian, chunked, dir.root().string());
        if (n == "i32") check_type<int32_t>(c, big_endian, chunked, dir.root().string());
        if (n == "u64") check_type<uint64_t>(c, big_endian, chunked, dir.root().string());
        if (n == "i64") check_type<int64_t>(c, big_endian, chunked, dir.root().string());
        if (n == "f32") check_type<float>(c, big_endian, chunked, dir.root().string());
        if (n == "f64") check_type<double>(c, big_endian, chunked, dir.root().string());
      }
}

TEST(Hdf5Import, HalfFloatWidensToF32) {
  ScratchDirectory dir;
  const std::string in = dir.path("half.h5");
  std::vector<float> data(3 * 4 * 5);
  for (size_t i = 0; i < data.size(); ++i) data[i] = float(int(i) - 30) * 0.25f;  // exact in half
  {
    Id half{H5Tcopy(H5T_IEEE_F32LE), H5Tclose};
    H5Tset_fields(half, 15, 10, 5, 0, 10);
    H5Tset_precision(half, 16);
    H5Tset_size(half, 2);
    H5Tset_ebias(half, 15);
    Id file{create_file(in), H5Fclose};
    Id d{write_dataset(file, "/h", half, H5T_NATIVE_FLOAT, {3, 4, 5}, data.data(), {{3, 2, 5}, true}), H5Dclose};
  }
  ImportStatistics stats;
  ImportOptions o = dataset_options("/h");
  o.statistics = &stats;
  import_hdf5(in, dir.path("h.vol"), o);
  Volume v(dir.path("h.vol"));
  EXPECT_EQ(v.type(), VoxelType::f32);
  EXPECT_EQ(stats.source_type, "f16 little-endian");
  expect_volume_equals(v, std::vector<double>(data.begin(), data.end()), {3, 4, 5}, false);
}

TEST(Hdf5Import, SixtyFourBitBeyondExactIsRefused) {
  ScratchDirectory dir;
  const std::string in = dir.path("labels.h5");
  {
    Id file{create_file(in), H5Fclose};
    std::vector<uint64_t> u(2 * 3 * 4, 7);
    u[17] = (1ull << 53) + 1;
    Id a{write_dataset(file, "/unsigned", H5T_STD_U64LE, H5T_NATIVE_UINT64, {2, 3, 4}, u.data()), H5Dclose};
    std::vector<int64_t> s(2 * 3 * 4, -7);
    s[3] = -(int64_t(1) << 53) - 1;
    Id b{write_dataset(file, "/signed", H5T_STD_I64BE, H5T_NATIVE_INT64, {2, 3, 4}, s.data()), H5Dclose};
  }
  for (const char* name : {"/unsigned", "/signed"}) {
    const std::string m = expect_refusal(in, dir.path("x.vol"), dataset_options(name));
    EXPECT_NE(m.find("2^53"), std::string::npos) << m;
    EXPECT_NE(m.find(name), std::string::npos) << m;
  }
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"labels.h5"});
}

TEST(Hdf5Import, FourDimensionalNeedsAnIndex) {
  ScratchDirectory dir;
  const std::string in = dir.path("four.h5");
  const auto first = pattern<float>(3 * 6 * 7 * 8, -5, 5, 1);
  const auto last = pattern<uint16_t>(6 * 7 * 8 * 2, 0, 60000, 2);
  const auto single = pattern<uint8_t>(1 * 6 * 7 * 8, 0, 200, 3);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/czyx", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {3, 6, 7, 8}, first.data(), {{1, 3, 7, 8}, true}), H5Dclose};
    Id b{write_dataset(file, "/zyxc", H5T_STD_U16BE, H5T_NATIVE_UINT16, {6, 7, 8, 2}, last.data()), H5Dclose};
    Id c{write_dataset(file, "/tzyx", H5T_STD_U8LE, H5T_NATIVE_UINT8, {1, 6, 7, 8}, single.data()), H5Dclose};
  }
  // (c, z, y, x): the first axis is the index.
  std::string m = expect_refusal(in, dir.path("x.vol"), dataset_options("/czyx"));
  EXPECT_NE(m.find("--index"), std::string::npos) << m;
  ImportOptions o = dataset_options("/czyx");
  o.index = 1;
  o.brick_edge = 4;
  import_hdf5(in, dir.path("c1.vol"), o);
  std::vector<double> expected(first.begin() + 6 * 7 * 8, first.begin() + 2 * 6 * 7 * 8);
  expect_volume_equals(Volume(dir.path("c1.vol")), expected, {6, 7, 8}, false);
  o.index = 3;
  m = expect_refusal(in, dir.path("x.vol"), o);
  EXPECT_NE(m.find("out of range"), std::string::npos) << m;
  // (z, y, x, c): the last axis is the shorter end, so it is the index.
  o = dataset_options("/zyxc");
  o.index = 1;
  o.brick_edge = 4;
  import_hdf5(in, dir.path("c2.vol"), o);
  expected.clear();
  for (uint64_t i = 0; i < 6 * 7 * 8; ++i) expected.push_back(last[i * 2 + 1]);
  expect_volume_equals(Volume(dir.path("c2.vol")), expected, {6, 7, 8}, false);
  // Extent 1: no index needed.
  import_hdf5(in, dir.path("t.vol"), dataset_options("/tzyx"));
  expect_volume_equals(Volume(dir.path("t.vol")), std::vector<double>(single.begin(), single.end()), {6, 7, 8}, false);
  // An index for a 3D dataset is a mistake.
  {
    Id file{create_file(dir.path("three.h5")), H5Fclose};
    Id d{write_dataset(file, "/v", H5T_STD_U8LE, H5T_NATIVE_UINT8, {6, 7, 8}, single.data()), H5Dclose};
  }
  o = dataset_options("/v");
  o.index = 0;
  m = expect_refusal(dir.path("three.h5"), dir.path("x.vol"), o);
  EXPECT_NE(m.find("--index applies to 4D"), std::string::npos) << m;
}

TEST(Hdf5Import, SpacingAndOriginAttributes) {
  ScratchDirectory dir;
  const std::string in = dir.path("s.h5");
  const auto data = pattern<uint8_t>(4 * 5 * 6, 0, 255, 4);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/ilastik/data", H5T_STD_U8LE, H5T_NATIVE_UINT8, {4, 5, 6}, data.data()), H5Dclose};
    put_attribute(a, "element_size_um", {3, 2, 1});  // z y x
    Id b{write_dataset(file, "/em/volumes/raw", H5T_STD_U8LE, H5T_NATIVE_UINT8, {4, 5, 6}, data.data()), H5Dclose};
    Id group{H5Gopen2(file, "/em", H5P_DEFAULT), H5Gclose};
    put_attribute(group, "resolution", {40, 8, 4});  // on a grandparent
    Id pmd{write_dataset(file, "/pmd/meshes/rho/v", H5T_STD_U8LE, H5T_NATIVE_UINT8, {4, 5, 6}, data.data()), H5Dclose};
    Id rho{H5Gopen2(file, "/pmd/meshes/rho", H5P_DEFAULT), H5Gclose};
    put_attribute(rho, "gridSpacing", {0.5, 0.25, 2});  // x y z (first axis is x)
    put_attribute(rho, "gridGlobalOffset", {-1, 0, 10});
    put_attribute(pmd, "position", {0.5, 0, 0});
  }
  auto import = [&](const std::string& name, bool xyz, std::optional<std::array<double, 3>> spacing = {}) {
    ImportOptions o = dataset_options(name);
    o.order_xyz = xyz;
    o.spacing = spacing;
    const std::string out = dir.path(std::to_string(std::hash<std::string>{}(name + (xyz ? "x" : "z"))) + ".vol");
    fs::remove(out);
    import_hdf5(in, out, o);
    return Volume(out).header();
  };
  EXPECT_EQ(import("/ilastik/data", false).spacing, (std::array<double, 3>{1, 2, 3}));
  EXPECT_EQ(import("/ilastik/data", true).spacing, (std::array<double, 3>{3, 2, 1}));
  EXPECT_EQ(import("/em/volumes/raw", false).spacing, (std::array<double, 3>{4, 8, 40}));
  EXPECT_EQ(import("/ilastik/data", false, std::array<double, 3>{7, 8, 9}).spacing, (std::array<double, 3>{7, 8, 9}));
  const auto pmd = import("/pmd/meshes/rho/v", true);
  EXPECT_EQ(pmd.spacing, (std::array<double, 3>{0.5, 0.25, 2}));
  EXPECT_EQ(pmd.origin, (std::array<double, 3>{-1 + 0.5 * 0.5, 0, 10}));
  EXPECT_EQ(pmd.dims, (Dims{4, 5, 6}));
}

// Imports `dataset` of `in` to `out` (replaced) in bricks of 8 under `budget`; what it measured.
ImportStatistics import_measured(const std::string& in, const std::string& out, const std::string& dataset, bool xyz,
                                 uint64_t budget) {
  ImportOptions o = dataset_options(dataset);
  o.order_xyz = xyz;
  o.brick_edge = 8;
  o.memory_budget = budget;
  ImportStatistics stats;
  o.statistics = &stats;
  fs::remove(out);
  import_hdf5(in, out, o);
  return stats;
}

// A dataset 15x the budget, chunked: the importer must stay within the budget (its own counter of
// peak buffer bytes, HDF5's chunk and conversion buffers included) and equal the reference.
TEST(Hdf5Import, BudgetFarBelowTheDataset) {
  ScratchDirectory dir;
  const std::string in = dir.path("big.h5");
  const std::vector<hsize_t> shape = {128, 96, 80};
  const uint64_t n = 128 * 96 * 80;
  std::vector<float> data(n);
  for (uint64_t i = 0; i < n; ++i) data[i] = float(std::sin(double(i) * 0.001) * 100 + double(i % 97));
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/chunked", H5T_IEEE_F32BE, H5T_NATIVE_FLOAT, shape, data.data(), {{8, 16, 16}, true}), H5Dclose};
    Id b{write_dataset(file, "/contiguous", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, shape, data.data()), H5Dclose};
    // One chunk for the whole dataset: unfiltered it can still be read plane-wise, gzipped it cannot.
    Id c{write_dataset(file, "/one_chunk", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, shape, data.data(), {{128, 96, 80}}), H5Dclose};
    Id g{write_dataset(file, "/one_chunk_gzip", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, shape, data.data(), {{128, 96, 80}, true}), H5Dclose};
  }
  const std::vector<double> reference(data.begin(), data.end());
  const uint64_t budget = 256 << 10;
  ASSERT_GT(n * 4, 14 * budget);
  for (const char* name : {"/chunked", "/contiguous", "/one_chunk"})
    for (bool xyz : {false, true}) {
      SCOPED_TRACE(std::string(name) + (xyz ? " xyz" : " zyx"));
      const std::string out = dir.path("small.vol");
      const ImportStatistics stats = import_measured(in, out, name, xyz, budget);
      EXPECT_LE(stats.peak_buffer_bytes, budget);
      EXPECT_GT(stats.peak_buffer_bytes, budget / 4) << "the budget should be put to use";
      EXPECT_GE(stats.reads, 16u);
      Volume small(out);
      expect_volume_equals(small, reference, {128, 96, 80}, xyz);
      // The default budget reads it in one or two slabs and must give the same file contents.
      const ImportStatistics big_stats = import_measured(in, dir.path("big.vol"), name, xyz, 1ull << 30);
      EXPECT_LT(big_stats.reads, stats.reads);
      EXPECT_EQ(all_voxels(Volume(dir.path("big.vol"))), all_voxels(small));
    }
  // A budget too small even for one column of bricks is refused, naming the minimum.
  ImportOptions tiny = dataset_options("/chunked");
  tiny.memory_budget = 64 << 10;
  const std::string m = expect_refusal(in, dir.path("tiny.vol"), tiny);
  EXPECT_NE(m.find("--memory"), std::string::npos) << m;
  ImportOptions whole = dataset_options("/one_chunk_gzip");
  whole.brick_edge = 8;
  whole.memory_budget = budget;
  const std::string w = expect_refusal(in, dir.path("whole.vol"), whole);
  EXPECT_NE(w.find("chunk extent 128"), std::string::npos) << w;
}

// Peak resident bytes since the last reset (Linux: writing 5 to clear_refs resets VmHWM).
void reset_peak_rss() { std::ofstream("/proc/self/clear_refs") << "5"; }
uint64_t status_kib(const char* key) {
  std::ifstream f("/proc/self/status");
  for (std::string line; std::getline(f, line);)
    if (line.rfind(key, 0) == 0) return std::stoull(line.substr(std::strlen(key)));
  return 0;
}

// Many small chunks per plane: libhdf5 1.10 keeps a few KB per chunk a read touches, so reads are
// cut at chunk borders into pieces of at most a few hundred chunks. Pieces along every axis (one
// dataset several chunks wide, one thousands) must reassemble the same voxels, each piece must
// touch few chunks, and the process must not grow by HDF5's bookkeeping for all of them: a
// 6x6x4096 dataset in 2x2x2 chunks read in one H5Dread took ~120 MB here.
TEST(Hdf5Import, ManySmallChunksAreReadInBoundedPieces) {
  ScratchDirectory dir;
  const std::string in = dir.path("small-chunks.h5");
  const std::vector<hsize_t> wide = {6, 6, 4096}, deep = {40, 12, 6};
  const auto wide_data = pattern<uint8_t>(6 * 6 * 4096, 0, 255, 5);
  const auto deep_data = pattern<float>(40 * 12 * 6, -3, 3, 7);
  {
    Id file{create_file(in), H5Fclose};
    // The wide one is written in column pieces so the writer does not hold HDF5's bookkeeping for
    // all its 9 K chunks either.
    Id w{write_dataset(file, "/wide", H5T_STD_U8LE, H5T_NATIVE_UINT8, wide, nullptr, {{2, 2, 2}}), H5Dclose};
    Id space{H5Dget_space(w), H5Sclose};
    for (hsize_t x = 0; x < wide[2]; x += 512) {
      const hsize_t start[3] = {0, 0, x}, count[3] = {6, 6, 512};
      ASSERT_GE(H5Sselect_hyperslab(space, H5S_SELECT_SET, start, nullptr, count, nullptr), 0);
      Id memory{H5Screate_simple(3, count, nullptr), H5Sclose};
      std::vector<uint8_t> piece(6 * 6 * 512);
      for (hsize_t z = 0; z < 6; ++z)
        for (hsize_t y = 0; y < 6; ++y)
          std::memcpy(&piece[(z * 6 + y) * 512], &wide_data[(z * 6 + y) * wide[2] + x], 512);
      ASSERT_GE(H5Dwrite(w, H5T_NATIVE_UINT8, memory, space, H5P_DEFAULT, piece.data()), 0);
    }
    Id d{write_dataset(file, "/deep", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, deep, deep_data.data(), {{1, 2, 2}, true}), H5Dclose};
  }
  const std::vector<double> deep_reference(deep_data.begin(), deep_data.end());
  for (uint64_t budget : {uint64_t(256) << 10, uint64_t(64) << 20})
    for (bool xyz : {false, true}) {
      SCOPED_TRACE("budget " + std::to_string(budget) + (xyz ? " xyz" : " zyx"));
      const std::string out = dir.path("deep.vol");
      const ImportStatistics stats = import_measured(in, out, "/deep", xyz, budget);
      EXPECT_LE(stats.peak_buffer_bytes, budget);
      EXPECT_GE(stats.most_chunks_per_read, 1u);
      EXPECT_LE(stats.most_chunks_per_read, budget < (1u << 20) ? 4u : 256u);
      EXPECT_GE(stats.reads, 40u * 6 * 3 / stats.most_chunks_per_read);
      expect_volume_equals(Volume(out), deep_reference, {40, 12, 6}, xyz);
    }

  ImportOptions o = dataset_options("/wide");
  o.memory_budget = 64 << 20;
  ImportStatistics stats;
  o.statistics = &stats;
  const uint64_t before = status_kib("VmRSS:") << 10;
  reset_peak_rss();
  import_hdf5(in, dir.path("wide.vol"), o);
  const uint64_t peak = status_kib("VmHWM:") << 10;
  EXPECT_LE(stats.most_chunks_per_read, 256u);
  EXPECT_GE(stats.reads, 3u * 3 * 2048 / 256);
  expect_volume_equals(Volume(dir.path("wide.vol")), std::vector<double>(wide_data.begin(), wide_data.end()),
                       {6, 6, 4096}, false);
  if (kAddressSanitizer)
    GTEST_SKIP() << "ASan build: its quarantine and shadow memory make resident bytes meaningless";
  // The output is 0.6 MB and the window smaller; without the cut HDF5 alone took ~120 MB.
  EXPECT_LT(peak - std::min(peak, before), uint64_t(48) << 20) << "peak " << peak << " before " << before;
}

// The child-process import that the CLI and the Python module use for HDF5: the same file bytes
// as in this process (with options that travel as flags), the child's progress reaching this
// thread's observer, a refusal as an Error with the child's message and exit code, and a libhdf5
// crash (a committed third-party finding) as a clean Error with nothing written.
TEST(Hdf5Import, InAChildProcessAsInThisOne) {
  ScratchDirectory dir;
  const std::string in = dir.path("child.h5");
  const auto data = pattern<float>(20 * 30 * 40, -2, 5, 3);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/g/volume", H5T_IEEE_F32BE, H5T_NATIVE_FLOAT, {20, 30, 40}, data.data(), {{4, 8, 8}, true}), H5Dclose};
    Id b{write_dataset(file, "/other", H5T_STD_U8LE, H5T_NATIVE_FLOAT, {4, 4, 4}, data.data()), H5Dclose};
  }
  ImportOptions o = dataset_options("/g/volume");
  o.format = ImportFormat::hdf5;
  o.order_xyz = true;
  o.brick_edge = 8;
  o.encoding = BrickEncoding::zstd;
  o.zstd_level = 5;
  o.spacing = std::array<double, 3>{0.1, 1.0 / 3, 2.5};
  o.memory_budget = 1 << 20;
  import_volume(in, dir.path("here.vol"), o);
  std::vector<std::tuple<std::string, uint64_t, uint64_t>> seen;
  ImportReport r;
  {
    Progress::ObserverScope scope([&](const std::string& label, uint64_t done, uint64_t total) {
      seen.emplace_back(label, done, total);
    });
    r = import_volume_in_child(MATRYOSHKA_CLI, in, dir.path("child.vol"), o, import_child_limits(o, 60), 1);
  }
  EXPECT_EQ(file_bytes(dir.path("child.vol")), file_bytes(dir.path("here.vol")));
  EXPECT_EQ(r.dims, (Dims{20, 30, 40}));
  EXPECT_EQ(r.type, VoxelType::f32);
  EXPECT_EQ(r.format, ImportFormat::hdf5);
  EXPECT_EQ(r.output, dir.path("child.vol"));
  EXPECT_EQ(r.bytes_written, fs::file_size(dir.path("child.vol")));
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(std::get<0>(seen.back()), "import " + in);
  EXPECT_EQ(std::get<1>(seen.back()), std::get<2>(seen.back())) << "the last report is the whole";
  EXPECT_GT(std::get<2>(seen.back()), 1u);

  // A refusal: the child's own message and exit code, nothing written.
  ImportOptions missing = o;
  missing.dataset = "/nowhere";
  std::string here_message;
  try {
    import_volume(in, dir.path("x.vol"), missing);
  } catch (const Error& e) {
    here_message = e.what();
  }
  ASSERT_FALSE(here_message.empty());
  try {
    import_volume_in_child(MATRYOSHKA_CLI, in, dir.path("x.vol"), missing, import_child_limits(missing, 60));
    ADD_FAILURE() << "refused in this process, so in the child too";
  } catch (const Error& e) {
    EXPECT_EQ(e.what(), here_message);
    EXPECT_EQ(e.exit_code(), 1);
  }
  EXPECT_FALSE(fs::exists(dir.path("x.vol")));

  // libhdf5 dereferences null on this file (fuzz/third-party-findings): a clean error here.
  const std::string crasher = std::string(MATRYOSHKA_TEST_DATA) + "/../../fuzz/third-party-findings/hdf5/visit-null-read";
  ASSERT_TRUE(fs::exists(crasher)) << crasher;
  try {
    import_volume_in_child(MATRYOSHKA_CLI, crasher, dir.path("crash.vol"), o, import_child_limits(o, 60));
    ADD_FAILURE() << "libhdf5 crashes on " << crasher;
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("the HDF5 reader crashed on this file"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(dir.path("crash.vol")));
}

TEST(Hdf5Import, ConstantAndOddShapes) {
  ScratchDirectory dir;
  const std::string in = dir.path("c.h5");
  std::vector<int16_t> constant(1 * 1 * 37, -12);
  const auto odd = pattern<double>(33 * 1 * 65, -1, 1, 9);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/constant", H5T_STD_I16BE, H5T_NATIVE_INT16, {1, 1, 37}, constant.data()), H5Dclose};
    Id b{write_dataset(file, "/odd", H5T_IEEE_F64BE, H5T_NATIVE_DOUBLE, {33, 1, 65}, odd.data(), {{5, 1, 7}, true}), H5Dclose};
  }
  import_hdf5(in, dir.path("c.vol"), dataset_options("/constant"));
  Volume c(dir.path("c.vol"));
  EXPECT_EQ(c.dims(), (Dims{37, 1, 1}));
  EXPECT_EQ(c.header().value_min, -12);
  EXPECT_EQ(c.header().value_max, -12);
  for (bool xyz : {false, true}) {
    ImportOptions o = dataset_options("/odd");
    o.order_xyz = xyz;
    o.brick_edge = 16;
    fs::remove(dir.path("o.vol"));
    import_hdf5(in, dir.path("o.vol"), o);
    expect_volume_equals(Volume(dir.path("o.vol")), std::vector<double>(odd.begin(), odd.end()), {33, 1, 65}, xyz);
  }
}

TEST(Hdf5Import, DescribeMadeFile) {
  ScratchDirectory dir;
  const std::string in = dir.path("d.h5");
  const auto data = pattern<float>(4 * 5 * 6, 0, 1, 1);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/a/big_endian", H5T_IEEE_F32BE, H5T_NATIVE_FLOAT, {4, 5, 6}, data.data(), {{2, 5, 3}, true, true}), H5Dclose};
    Id b{write_dataset(file, "/b", H5T_STD_U8LE, H5T_NATIVE_FLOAT, {120}, data.data()), H5Dclose};
  }
  const nlohmann::json j = describe_hdf5(in);
  EXPECT_EQ(j["kind"], "hdf5");
  EXPECT_EQ(j["path"], in);
  ASSERT_EQ(j["datasets"].size(), 2u);
  const auto& a = j["datasets"][0];
  EXPECT_EQ(a["path"], "/a/big_endian");
  EXPECT_EQ(a["rank"], 3);
  EXPECT_EQ(a["shape"], nlohmann::json::parse("[4,5,6]"));
  EXPECT_EQ(a["type"], "f32 big-endian");
  EXPECT_EQ(a["chunks"], nlohmann::json::parse("[2,5,3]"));
  EXPECT_EQ(a["filters"], nlohmann::json::parse("[\"shuffle\",\"deflate\"]"));
  const auto& b = j["datasets"][1];
  EXPECT_EQ(b["type"], "u8");
  EXPECT_EQ(b["rank"], 1);
  EXPECT_TRUE(b["chunks"].is_null());
  // The single 3D dataset is picked without --dataset.
  import_hdf5(in, dir.path("a.vol"), {});
  expect_volume_equals(Volume(dir.path("a.vol")), std::vector<double>(data.begin(), data.end()), {4, 5, 6}, false);
}

// ---------------------------------------------------------------- broken input

TEST(Hdf5Import, BadInputIsRefusedCleanly) {
  ScratchDirectory dir;
  const std::string in = dir.path("bad.h5");
  std::vector<float> with_nan(2 * 3 * 4, 1.0f);
  with_nan[13] = std::numeric_limits<float>::quiet_NaN();
  const auto fine = pattern<uint8_t>(4 * 4 * 4, 0, 255, 2);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/flat", H5T_STD_U8LE, H5T_NATIVE_UINT8, {8, 8}, fine.data()), H5Dclose};
    uint8_t one = 1;
    Id b{write_dataset(file, "/scalar", H5T_STD_U8LE, H5T_NATIVE_UINT8, {}, &one), H5Dclose};
    Id string_type{H5Tcopy(H5T_C_S1), H5Tclose};
    H5Tset_size(string_type, 4);
    const char text[4 * 4 * 4 * 4] = {0};
    Id c{write_dataset(file, "/strings", string_type, string_type, {4, 4, 4}, text), H5Dclose};
    Id compound{H5Tcreate(H5T_COMPOUND, 8), H5Tclose};
    H5Tinsert(compound, "a", 0, H5T_NATIVE_FLOAT);
    H5Tinsert(compound, "b", 4, H5T_NATIVE_FLOAT);
    std::vector<float> pairs(2 * 4 * 4 * 4, 0.5f);
    Id d{write_dataset(file, "/pairs", compound, compound, {4, 4, 4}, pairs.data()), H5Dclose};
    Id e{write_dataset(file, "/empty", H5T_STD_U8LE, H5T_NATIVE_UINT8, {0, 4, 4}, nullptr), H5Dclose};
    Id f{write_dataset(file, "/nan", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {2, 3, 4}, with_nan.data()), H5Dclose};
    Id g{write_dataset(file, "/fine", H5T_STD_U8LE, H5T_NATIVE_UINT8, {4, 4, 4}, fine.data(), {{2, 2, 2}, true}), H5Dclose};
  }
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"/flat", "rank 2"},       {"/scalar", "rank 0"},   {"/strings", "holds string"},
      {"/pairs", "holds compound"}, {"/empty", "is empty"}, {"/nan", "nan"},
      {"/nothing/here", "no dataset '/nothing/here'"}};
  for (const auto& [name, mention] : cases) {
    const std::string m = expect_refusal(in, dir.path("out.vol"), dataset_options(name));
    EXPECT_NE(m.find(mention), std::string::npos) << name << ": " << m;
    EXPECT_NE(m.find(name), std::string::npos) << name << ": " << m;
  }
  ImportOptions typed = dataset_options("/fine");
  typed.type = VoxelType::f32;
  EXPECT_NE(expect_refusal(in, dir.path("out.vol"), typed).find("--type"), std::string::npos);

  // Not HDF5, truncated, missing.
  std::ofstream(dir.path("text.h5")) << "plain text, no signature\n";
  std::ifstream source(in, std::ios::binary);
  const std::vector<char> bytes(std::istreambuf_iterator<char>(source), {});
  std::ofstream(dir.path("truncated.h5"), std::ios::binary).write(bytes.data(), std::streamsize(bytes.size() / 3));
  for (const auto& [path, mention] : std::vector<std::pair<std::string, std::string>>{
           {dir.path("text.h5"), "not an HDF5 file"},
           {dir.path("truncated.h5"), "cannot open HDF5 file"},
           {dir.path("missing.h5"), "no such file"}}) {
    const std::string m = expect_refusal(path, dir.path("out.vol"), dataset_options("/fine"));
    EXPECT_NE(m.find(mention), std::string::npos) << m;
    EXPECT_THROW(describe_hdf5(path), Error);
  }
  const std::string m = expect_refusal(dir.path("truncated.h5"), dir.path("out.vol"), dataset_options("/fine"));
  EXPECT_NE(m.find("truncated"), std::string::npos) << m;

  // A chunk whose compressed bytes are damaged: the read fails with HDF5's reason, no output.
  {
    Id file{H5Fopen(in.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose};
    Id d{H5Dopen2(file, "/fine", H5P_DEFAULT), H5Dclose};
    haddr_t address = 0;
    hsize_t size = 0, offset[3] = {0, 0, 0};
    unsigned mask = 0;
    ASSERT_GE(H5Dget_chunk_info_by_coord(d, offset, &mask, &address, &size), 0);
    std::vector<char> damaged = bytes;
    for (hsize_t i = 0; i < size; ++i) damaged[address + i] = char(0xA5 ^ i);
    std::ofstream(dir.path("damaged.h5"), std::ios::binary).write(damaged.data(), std::streamsize(damaged.size()));
  }
  const std::string damaged = expect_refusal(dir.path("damaged.h5"), dir.path("out.vol"), dataset_options("/fine"));
  EXPECT_NE(damaged.find("cannot read"), std::string::npos) << damaged;
  for (const auto& name : entries(dir.root())) EXPECT_EQ(name.find(".vol"), std::string::npos) << name;
}

TEST(Hdf5Import, CliRefusalAndInfo) {
  ScratchDirectory dir;
  const std::string in = dir.path("two.h5"), out = dir.path("out.vol");
  const auto data = pattern<uint16_t>(3 * 4 * 5, 0, 1000, 1);
  {
    Id file{create_file(in), H5Fclose};
    Id a{write_dataset(file, "/one", H5T_STD_U16LE, H5T_NATIVE_UINT16, {3, 4, 5}, data.data()), H5Dclose};
    Id b{write_dataset(file, "/two", H5T_STD_U16BE, H5T_NATIVE_UINT16, {3, 4, 5}, data.data()), H5Dclose};
  }
  const auto r = testing::run_cli("import '" + in + "' -o '" + out + "'");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find("/one"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("/two"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find("HDF5-DIAG"), std::string::npos) << "HDF5's error stack must stay silent";
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"two.h5"});

  const auto missing = testing::run_cli("import '" + in + "' -o '" + out + "' --dataset /three");
  EXPECT_NE(missing.exit_code, 0);
  EXPECT_EQ(std::count(missing.err.begin(), missing.err.end(), '\n'), 1) << missing.err;
  EXPECT_EQ(missing.err.find("HDF5-DIAG"), std::string::npos) << missing.err;
  EXPECT_FALSE(fs::exists(out));

  const auto ok = testing::run_cli("import '" + in + "' -o '" + out + "' --dataset /two --order xyz --spacing 1 2 3");
  ASSERT_EQ(ok.exit_code, 0) << ok.err;
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{3, 4, 5}));
  EXPECT_EQ(v.header().spacing, (std::array<double, 3>{1, 2, 3}));
  expect_volume_equals(v, std::vector<double>(data.begin(), data.end()), {3, 4, 5}, true);

  const auto info = testing::run_cli("info '" + in + "' --json");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  const auto j = nlohmann::json::parse(info.out);
  ASSERT_EQ(j["datasets"].size(), 2u);
  EXPECT_EQ(j["datasets"][1]["type"], "u16 big-endian");
}

}  // namespace
}  // namespace matryoshka
