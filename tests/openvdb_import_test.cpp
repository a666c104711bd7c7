// OpenVDB import: the shared .vdb files (dims, classes, ranges and active counts from PROVENANCE.md;
// voxels compared with values read back through OpenVDB's own ValueAccessor), grids written here
// through the OpenVDB API for each value type, tiles, level sets, boxes and quantisation, and the
// refusals (points, vec3 without --magnitude, missing or ambiguous grid, empty, broken files).
#include <openvdb/io/File.h>
#include <openvdb/openvdb.h>
#include <openvdb/tools/LevelSetSphere.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/error.h"
#include "import/import.h"
#include "test_support.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
namespace fs = std::filesystem;

void init() { openvdb::initialize(); }

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

// All voxels as doubles, x fastest, assembled from the bricks (fast, unlike voxel()).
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

template <typename GridT>
typename GridT::Ptr read_grid(const std::string& path, const std::string& name) {
  init();
  openvdb::io::File file(path);
  file.open(false);
  auto grid = openvdb::gridPtrCast<GridT>(file.readGrid(name));
  file.close();
  return grid;
}

void write_grids(const std::string& path, const openvdb::GridPtrVec& grids) {
  init();
  openvdb::io::File file(path);
  file.write(grids);
  file.close();
}

template <typename V>
double as_double(const V& v) {
  if constexpr (std::is_arithmetic_v<V>) return double(v);
  else return std::sqrt(double(v[0]) * v[0] + double(v[1]) * v[1] + double(v[2]) * v[2]);
}

// Compares every voxel (or `samples` random ones, plus the 8 corners) of `volume` with the grid's
// accessor at box.min + (x,y,z); quantised volumes are compared after dequantising.
template <typename GridT>
void expect_matches_grid(const Volume& volume, const GridT& grid, const openvdb::Coord& min, double tolerance,
                         uint64_t samples = 0) {
  auto accessor = grid.getConstAccessor();
  const auto& h = volume.header();
  const bool quantized = h.flags & kFlagQuantized;
  const std::vector<double> voxels = all_voxels(volume);
  const Dims d = volume.dims();
  auto check = [&](uint64_t x, uint64_t y, uint64_t z) {
    double stored = voxels[(z * d[1] + y) * d[0] + x];
    if (quantized) stored = stored * h.quantization_scale + h.quantization_offset;
    const double expected = as_double(accessor.getValue(min + openvdb::Coord(int(x), int(y), int(z))));
    ASSERT_NEAR(stored, expected, tolerance) << "voxel " << x << " " << y << " " << z;
  };
  if (samples == 0) {
    for (uint64_t z = 0; z < d[2]; ++z)
      for (uint64_t y = 0; y < d[1]; ++y)
        for (uint64_t x = 0; x < d[0]; ++x) check(x, y, z);
  } else {
    std::mt19937_64 rng(7);
    for (uint64_t i = 0; i < samples; ++i) check(rng() % d[0], rng() % d[1], rng() % d[2]);
    for (int c = 0; c < 8; ++c) check(c & 1 ? d[0] - 1 : 0, c & 2 ? d[1] - 1 : 0, c & 4 ? d[2] - 1 : 0);
  }
  // The same through the slow public path, at a few positions.
  for (uint64_t i = 0; i < 5; ++i) {
    const uint64_t x = (i * 7919) % d[0], y = (i * 104729) % d[1], z = (i * 1299709) % d[2];
    EXPECT_EQ(volume.voxel(x, y, z), voxels[(z * d[1] + y) * d[0] + x]);
  }
}

std::string expect_refusal(const std::string& input, const std::string& output, const ImportOptions& o) {
  try {
    import_vdb(input, output, o);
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

// Sign change along +-x, +-y, +-z from `centre` (index space), linearly interpolated, in voxels.
std::vector<double> zero_crossings(const std::vector<double>& v, const Dims& d, const std::array<uint64_t, 3>& c) {
  std::vector<double> radii;
  for (int axis = 0; axis < 3; ++axis)
    for (int dir : {-1, 1}) {
      std::array<int64_t, 3> p{int64_t(c[0]), int64_t(c[1]), int64_t(c[2])};
      auto at = [&](const std::array<int64_t, 3>& q) { return v[(uint64_t(q[2]) * d[1] + uint64_t(q[1])) * d[0] + uint64_t(q[0])]; };
      double previous = at(p);
      for (int step = 1;; ++step) {
        p[size_t(axis)] += dir;
        if (p[size_t(axis)] < 0 || p[size_t(axis)] >= int64_t(d[size_t(axis)])) {
          radii.push_back(-1);
          break;
        }
        const double value = at(p);
        if ((previous < 0) != (value < 0)) {
          radii.push_back(step - 1 + previous / (previous - value));
          break;
        }
        previous = value;
      }
    }
  return radii;
}

// ---------------------------------------------------------------- shared files

TEST(OpenVdbImport, SphereLevelSetKeepsItsSignAndRadius) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_sphere/sphere.vdb");
  ScratchDirectory dir;
  const std::string out = dir.path("sphere.vol");
  ImportOptions o;
  ImportStatistics stats;
  o.statistics = &stats;
  import_vdb(input, out, o);
  Volume v(out);
  // PROVENANCE: ls_sphere, level set, active bbox [-62,-62,-62]..[62,62,62], voxel 0.05, bg 0.150024.
  EXPECT_EQ(v.dims(), (Dims{125, 125, 125}));
  EXPECT_EQ(v.type(), VoxelType::f32);
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(v.header().spacing[a], 0.05, 1e-7);
    EXPECT_NEAR(v.header().origin[a], -62 * 0.05, 1e-5);
  }
  EXPECT_NEAR(v.header().value_min, -0.150024, 1e-5);
  EXPECT_NEAR(v.header().value_max, 0.150024, 1e-5);
  EXPECT_EQ(stats.object, "ls_sphere");
  auto grid = read_grid<openvdb::FloatGrid>(input, "ls_sphere");
  expect_matches_grid(v, *grid, openvdb::Coord(-62, -62, -62), 0.0, 20000);

  const std::vector<double> values = all_voxels(v);
  // Deep inside is -background, the corners +background.
  EXPECT_NEAR(values[(62 * 125 + 62) * 125 + 62], -0.150024, 1e-5);
  EXPECT_NEAR(values[0], 0.150024, 1e-5);
  // The zero crossing along each axis: the band is background/voxel = 3 voxels wide beyond the
  // sphere, so the radius is 62 - 3 = 59 voxels (2.95 world units) give or take a voxel.
  const auto radii = zero_crossings(values, v.dims(), {62, 62, 62});
  ASSERT_EQ(radii.size(), 6u);
  for (double r : radii) EXPECT_NEAR(r, 59.0, 1.0);
  for (double r : radii) EXPECT_NEAR(r, radii[0], 0.25);
  // And the inside is one solid ball: the count of negative voxels matches 4/3 pi r^3.
  const double inside = double(std::count_if(values.begin(), values.end(), [](double x) { return x < 0; }));
  EXPECT_NEAR(inside / (4.0 / 3.0 * M_PI * std::pow(radii[0], 3)), 1.0, 0.03);
}

TEST(OpenVdbImport, SmokeFogVolume) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_smoke/smoke.vdb");
  ScratchDirectory dir;
  const std::string out = dir.path("smoke.vol");
  import_vdb(input, out, {});
  Volume v(out);
  // PROVENANCE: density, fog, 1,049,275 active, bbox [1,2,1]..[111,223,112], values 1e-5..5.71484.
  EXPECT_EQ(v.dims(), (Dims{111, 222, 112}));
  EXPECT_NEAR(v.header().spacing[0], 0.476190, 1e-6);
  auto grid = read_grid<openvdb::FloatGrid>(input, "density");
  // This transform also translates: the origin is the world position of index (1,2,1).
  const openvdb::Vec3d origin = grid->transform().indexToWorld(openvdb::Coord(1, 2, 1));
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(v.header().origin[a], origin[a], 1e-9);
  EXPECT_LT(v.header().origin[1], 0);
  EXPECT_EQ(v.header().value_min, 0.0);  // the background fills the inactive part of the box
  EXPECT_NEAR(v.header().value_max, 5.71484, 1e-4);
  const std::vector<double> values = all_voxels(v);
  // Every active value is positive and every inactive voxel is background 0: count = active count.
  EXPECT_EQ(std::count_if(values.begin(), values.end(), [](double x) { return x != 0; }), 1049275);
  expect_matches_grid(v, *grid, openvdb::Coord(1, 2, 1), 0.0, 20000);
}

TEST(OpenVdbImport, BlenderSmokeNeedsAGridName) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_blender_smoke/fluid_data_0190.vdb");
  ScratchDirectory dir;
  const std::string out = dir.path("b.vol");
  const std::string m = expect_refusal(input, out, {});
  for (const char* name : {"density", "flame", "shadow", "temperature", "velocity"})
    EXPECT_NE(m.find(name), std::string::npos) << m;
  EXPECT_NE(m.find("--grid"), std::string::npos) << m;

  ImportOptions o;
  o.grid = "nonexistent";
  const std::string m2 = expect_refusal(input, out, o);
  EXPECT_NE(m2.find("nonexistent"), std::string::npos) << m2;
  EXPECT_NE(m2.find("density"), std::string::npos) << m2;

  o.grid = "density";
  import_vdb(input, out, o);
  Volume v(out);
  // PROVENANCE: 14,112 active voxels, bbox [0,0,0]..[20,20,31], voxel 0.473, density 0..0.970.
  EXPECT_EQ(v.dims(), (Dims{21, 21, 32}));
  EXPECT_EQ(v.voxel_count(), 14112u);
  EXPECT_NEAR(v.header().spacing[2], 0.473, 5e-4);
  EXPECT_NEAR(v.header().value_min, 0.0, 1e-6);
  EXPECT_NEAR(v.header().value_max, 0.970, 5e-4);
  auto grid = read_grid<openvdb::FloatGrid>(input, "density");
  expect_matches_grid(v, *grid, openvdb::Coord(0, 0, 0), 0.0);
}

TEST(OpenVdbImport, BlenderVelocityOnlyAsMagnitude) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_blender_smoke/fluid_data_0190.vdb");
  ScratchDirectory dir;
  const std::string out = dir.path("v.vol");
  ImportOptions o;
  o.grid = "velocity";
  const std::string m = expect_refusal(input, out, o);
  EXPECT_NE(m.find("'velocity'"), std::string::npos) << m;
  EXPECT_NE(m.find("--magnitude"), std::string::npos) << m;
  o.magnitude = true;
  import_vdb(input, out, o);
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{21, 21, 32}));
  auto grid = read_grid<openvdb::Vec3SGrid>(input, "velocity");
  expect_matches_grid(v, *grid, openvdb::Coord(0, 0, 0), 1e-5);
  // --magnitude alone picks the one vec3 grid.
  ImportOptions only;
  only.magnitude = true;
  fs::remove(out);
  import_vdb(input, out, only);
  EXPECT_EQ(Volume(out).dims(), (Dims{21, 21, 32}));
}

TEST(OpenVdbImport, BlenderResultQuantisedToU8) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_blender_smoke/result.vdb");
  ScratchDirectory dir;
  const std::string out = dir.path("r.vol");
  ImportOptions o;
  o.grid = "density";
  o.type = VoxelType::u8;
  ImportStatistics stats;
  o.statistics = &stats;
  import_vdb(input, out, o);
  Volume v(out);
  // PROVENANCE: density 99x99x99, 970,299 active (all of the box), 0..0.963.
  EXPECT_EQ(v.dims(), (Dims{99, 99, 99}));
  EXPECT_EQ(v.voxel_count(), 970299u);
  EXPECT_EQ(v.type(), VoxelType::u8);
  ASSERT_TRUE(v.header().flags & kFlagQuantized);
  EXPECT_NEAR(stats.source_min, 0.0, 1e-6);
  EXPECT_NEAR(stats.source_max, 0.963, 5e-4);
  EXPECT_NEAR(v.header().quantization_offset, stats.source_min, 1e-12);
  EXPECT_NEAR(v.header().quantization_scale, (stats.source_max - stats.source_min) / 255, 1e-12);
  EXPECT_EQ(v.header().value_max, 255.0);
  auto grid = read_grid<openvdb::FloatGrid>(input, "density");
  const auto box = grid->evalActiveVoxelBoundingBox();
  expect_matches_grid(v, *grid, box.min(), v.header().quantization_scale / 2 + 1e-9, 20000);
}

TEST(OpenVdbImport, PointsGridIsRefused) {
  MATRYOSHKA_REQUIRE_SHARED(input, "vdb_points/sphere_points.vdb");
  ScratchDirectory dir;
  const std::string m = expect_refusal(input, dir.path("p.vol"), {});
  EXPECT_NE(m.find("'points'"), std::string::npos) << m;
  EXPECT_NE(m.find("points grid"), std::string::npos) << m;
  EXPECT_TRUE(entries(dir.root()).empty());
}

TEST(OpenVdbImport, DescribeSharedFiles) {
  MATRYOSHKA_REQUIRE_SHARED(blender, "vdb_blender_smoke/fluid_data_0190.vdb");
  const nlohmann::json j = describe_vdb(blender);
  EXPECT_EQ(j["kind"], "vdb");
  EXPECT_EQ(j["path"], blender);
  ASSERT_EQ(j["grids"].size(), 5u);
  for (const auto& g : j["grids"]) {
    EXPECT_EQ(g["active_voxels"], 14112);
    EXPECT_EQ(g["active_bbox"], nlohmann::json::parse("[[0,0,0],[20,20,31]]"));
    EXPECT_NEAR(g["voxel_size"][0].get<double>(), 0.473, 5e-4);
    if (g["name"] == "velocity") {
      EXPECT_EQ(g["value_type"], "vec3s");
      EXPECT_EQ(g["class"], "staggered");
    } else {
      EXPECT_EQ(g["value_type"], "float");
      EXPECT_EQ(g["class"], "fog volume");
      EXPECT_EQ(g["background"], 0.0);
    }
  }
  MATRYOSHKA_REQUIRE_SHARED(sphere, "vdb_sphere/sphere.vdb");
  const nlohmann::json s = describe_vdb(sphere);
  ASSERT_EQ(s["grids"].size(), 1u);
  EXPECT_EQ(s["grids"][0]["name"], "ls_sphere");
  EXPECT_EQ(s["grids"][0]["class"], "level set");
  EXPECT_EQ(s["grids"][0]["active_voxels"], 270638);
  EXPECT_NEAR(s["grids"][0]["background"].get<double>(), 0.150024, 1e-5);
  MATRYOSHKA_REQUIRE_SHARED(points, "vdb_points/sphere_points.vdb");
  const nlohmann::json p = describe_vdb(points);
  EXPECT_EQ(p["grids"][0]["value_type"], "ptdataidx32");
  EXPECT_EQ(p["grids"][0]["active_voxels"], 1178);
  EXPECT_EQ(p["grids"][0]["active_bbox"], nlohmann::json::parse("[[-8,-8,-8],[8,8,8]]"));
}

// ---------------------------------------------------------------- grids made here

// Random values at scattered voxels of an odd box plus one active tile, for each scalar type.
template <typename GridT>
typename GridT::Ptr scattered_grid(const std::string& name, typename GridT::ValueType background) {
  using V = typename GridT::ValueType;
  auto grid = GridT::create(background);
  grid->setName(name);
  grid->setTransform(openvdb::math::Transform::createLinearTransform(0.25));
  auto acc = grid->getAccessor();
  std::mt19937 rng(3);
  for (int i = 0; i < 3000; ++i) {
    const openvdb::Coord c(int(rng() % 23) - 5, int(rng() % 11) + 3, int(rng() % 10) - 7);
    acc.setValue(c, V(int(rng() % 2000) - 1000) / V(4));
  }
  // An active tile region (a whole 8^3 leaf's worth) and an inactive one with its own value.
  grid->tree().fill(openvdb::CoordBBox(openvdb::Coord(8, 8, -8), openvdb::Coord(15, 15, -1)), V(7), true);
  grid->tree().fill(openvdb::CoordBBox(openvdb::Coord(-8, 0, -8), openvdb::Coord(-1, 7, -1)), V(-3), false);
  acc.setValue(openvdb::Coord(-5, 3, -7), V(1));
  acc.setValue(openvdb::Coord(17, 13, 2), V(2));
  acc.setValue(openvdb::Coord(0, 5, 0), V(-1000) / V(4));  // the extremes of the random values
  acc.setValue(openvdb::Coord(1, 5, 0), V(999) / V(4));
  return grid;
}

template <typename GridT>
void check_scalar_type(VoxelType output_type) {
  ScratchDirectory dir;
  const std::string in = dir.path("g.vdb"), out = dir.path("g.vol");
  auto grid = scattered_grid<GridT>("values", typename GridT::ValueType(0.5));
  write_grids(in, {grid});
  ImportOptions o;
  o.brick_edge = 8;  // many bricks across the odd box
  o.type = output_type;
  import_vdb(in, out, o);
  Volume v(out);
  const auto box = grid->evalActiveVoxelBoundingBox();
  ASSERT_EQ(box.min(), openvdb::Coord(-5, 3, -8));
  ASSERT_EQ(box.max(), openvdb::Coord(17, 15, 2));
  EXPECT_EQ(v.dims(), (Dims{23, 13, 11}));
  EXPECT_EQ(v.type(), output_type);
  EXPECT_DOUBLE_EQ(v.header().origin[0], -5 * 0.25);
  EXPECT_DOUBLE_EQ(v.header().origin[2], -8 * 0.25);
  EXPECT_DOUBLE_EQ(v.header().spacing[1], 0.25);
  auto reread = read_grid<GridT>(in, "values");
  expect_matches_grid(v, *reread, box.min(), 0.0);
}

TEST(OpenVdbImport, EveryScalarTypeExactly) {
  check_scalar_type<openvdb::FloatGrid>(VoxelType::f32);
  check_scalar_type<openvdb::DoubleGrid>(VoxelType::f64);
  check_scalar_type<openvdb::DoubleGrid>(VoxelType::f32);  // quarter-steps are exact in f32
  check_scalar_type<openvdb::Int32Grid>(VoxelType::f32);
  check_scalar_type<openvdb::Int64Grid>(VoxelType::f64);
}

TEST(OpenVdbImport, HalfStoredFloatWidens) {
  ScratchDirectory dir;
  const std::string in = dir.path("h.vdb"), out = dir.path("h.vol");
  auto grid = scattered_grid<openvdb::FloatGrid>("half", 0.0f);
  grid->setSaveFloatAsHalf(true);
  write_grids(in, {grid});
  import_vdb(in, out, {});
  Volume v(out);
  auto reread = read_grid<openvdb::FloatGrid>(in, "half");
  EXPECT_TRUE(reread->saveFloatAsHalf());
  expect_matches_grid(v, *reread, reread->evalActiveVoxelBoundingBox().min(), 0.0);
}

TEST(OpenVdbImport, MadeLevelSetSphereHasItsRadius) {
  init();
  ScratchDirectory dir;
  const std::string in = dir.path("ls.vdb"), out = dir.path("ls.vol");
  auto sphere = openvdb::tools::createLevelSetSphere<openvdb::FloatGrid>(12.0f, openvdb::Vec3f(3, -2, 1), 0.5f, 3.0f);
  sphere->setName("sphere");
  write_grids(in, {sphere});
  ImportOptions o;
  o.brick_edge = 16;
  import_vdb(in, out, o);
  Volume v(out);
  const auto box = sphere->evalActiveVoxelBoundingBox();
  const std::vector<double> values = all_voxels(v);
  // Centre (3,-2,1) world = (6,-4,2) index; radius 12 world = 24 voxels.
  const std::array<uint64_t, 3> c{uint64_t(6 - box.min()[0]), uint64_t(-4 - box.min()[1]), uint64_t(2 - box.min()[2])};
  EXPECT_LT(values[(c[2] * v.dims()[1] + c[1]) * v.dims()[0] + c[0]], 0.0);
  for (double r : zero_crossings(values, v.dims(), c)) EXPECT_NEAR(r, 24.0, 0.05);
  EXPECT_NEAR(v.header().value_min, -1.5, 1e-6);  // -background = -halfwidth * voxel
  EXPECT_NEAR(v.header().value_max, 1.5, 1e-6);
  EXPECT_NEAR(v.header().origin[0], box.min()[0] * 0.5, 1e-9);
  expect_matches_grid(v, *sphere, box.min(), 0.0, 5000);
}

TEST(OpenVdbImport, BoxSelectsAndPadsWithBackground) {
  ScratchDirectory dir;
  const std::string in = dir.path("b.vdb"), out = dir.path("b.vol");
  auto grid = scattered_grid<openvdb::FloatGrid>("values", 0.5f);
  write_grids(in, {grid});
  ImportOptions o;
  o.brick_edge = 4;
  o.bbox = std::array<int64_t, 6>{-10, 0, -3, 12, 40, 9};  // reaches well outside the active box
  import_vdb(in, out, o);
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{23, 41, 13}));
  EXPECT_DOUBLE_EQ(v.header().origin[0], -10 * 0.25);
  expect_matches_grid(v, *grid, openvdb::Coord(-10, 0, -3), 0.0);
  EXPECT_EQ(v.voxel(22, 40, 12), 0.5);  // outside everything: the background

  o.bbox = std::array<int64_t, 6>{0, 0, 0, -1, 5, 5};
  const std::string m = expect_refusal(in, dir.path("c.vol"), o);
  EXPECT_NE(m.find("--bbox"), std::string::npos) << m;
}

// The child-process import that the CLI and the Python module use for OpenVDB: the OpenVDB
// options (grid, a box with negative corners, output type, range, encoding) travel as flags and
// give the same file bytes as in this process.
TEST(OpenVdbImport, InAChildProcessAsInThisOne) {
  ScratchDirectory dir;
  const std::string in = dir.path("two.vdb");
  auto values = scattered_grid<openvdb::FloatGrid>("values", 0.5f);
  auto other = scattered_grid<openvdb::FloatGrid>("other", 0.0f);
  write_grids(in, {values, other});
  ImportOptions o;
  o.format = ImportFormat::vdb;
  o.grid = "values";
  o.bbox = std::array<int64_t, 6>{-10, -2, -3, 12, 20, 9};
  o.type = VoxelType::u8;
  o.range = std::array<double, 2>{-100.25, 300.5};
  o.brick_edge = 4;
  o.encoding = BrickEncoding::zstd;
  import_volume(in, dir.path("here.vol"), o);
  const ImportReport r = import_volume_in_child(MATRYOSHKA_CLI, in, dir.path("child.vol"), o, import_child_limits(o, 60), 1);
  auto bytes = [](const std::string& path) {
    std::ifstream f(path, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(f), {});
  };
  EXPECT_EQ(bytes(dir.path("child.vol")), bytes(dir.path("here.vol")));
  EXPECT_EQ(r.dims, (Dims{23, 23, 13}));
  EXPECT_EQ(r.type, VoxelType::u8);
  EXPECT_EQ(r.format, ImportFormat::vdb);
  // Without a grid name the file's two grids are refused, in the child as here.
  ImportOptions unnamed = o;
  unnamed.grid.clear();
  const std::string here = expect_refusal(in, dir.path("x.vol"), unnamed);
  try {
    import_volume_in_child(MATRYOSHKA_CLI, in, dir.path("x.vol"), unnamed, import_child_limits(unnamed, 60));
    ADD_FAILURE() << "two grids and no name: refused";
  } catch (const Error& e) {
    EXPECT_EQ(e.what(), here);
  }
}

TEST(OpenVdbImport, QuantisationWithAndWithoutRange) {
  ScratchDirectory dir;
  const std::string in = dir.path("q.vdb");
  auto grid = scattered_grid<openvdb::FloatGrid>("values", 0.0f);
  write_grids(in, {grid});
  const auto box = grid->evalActiveVoxelBoundingBox();
  {
    ImportOptions o;
    o.type = VoxelType::u16;
    ImportStatistics stats;
    o.statistics = &stats;
    import_vdb(in, dir.path("u16.vol"), o);
    Volume v(dir.path("u16.vol"));
    EXPECT_EQ(v.type(), VoxelType::u16);
    EXPECT_EQ(stats.source_min, -250.0);  // values are (-1000..999)/4 and the tiles 7, -3
    EXPECT_EQ(stats.source_max, 249.75);
    EXPECT_EQ(v.header().quantization_offset, -250.0);
    EXPECT_DOUBLE_EQ(v.header().quantization_scale, 499.75 / 65535);
    expect_matches_grid(v, *grid, box.min(), v.header().quantization_scale / 2 + 1e-9);
  }
  {
    // A range narrower than the data: values outside clamp to 0 / 255.
    ImportOptions o;
    o.type = VoxelType::u8;
    o.range = std::array<double, 2>{0.0, 10.0};
    import_vdb(in, dir.path("u8.vol"), o);
    Volume v(dir.path("u8.vol"));
    EXPECT_EQ(v.header().quantization_offset, 0.0);
    EXPECT_DOUBLE_EQ(v.header().quantization_scale, 10.0 / 255);
    auto acc = grid->getConstAccessor();
    const std::vector<double> values = all_voxels(v);
    const Dims d = v.dims();
    for (uint64_t z = 0; z < d[2]; ++z)
      for (uint64_t y = 0; y < d[1]; ++y)
        for (uint64_t x = 0; x < d[0]; ++x) {
          const double original = acc.getValue(box.min() + openvdb::Coord(int(x), int(y), int(z)));
          const double expected = std::clamp(std::nearbyint(original / (10.0 / 255)), 0.0, 255.0);
          ASSERT_EQ(values[(z * d[1] + y) * d[0] + x], expected) << x << " " << y << " " << z;
        }
  }
  ImportOptions bad;
  bad.range = std::array<double, 2>{0.0, 1.0};  // f32 output: --range makes no sense
  EXPECT_NE(expect_refusal(in, dir.path("x.vol"), bad).find("--range"), std::string::npos);
  bad.type = VoxelType::u8;
  bad.range = std::array<double, 2>{1.0, 1.0};
  EXPECT_NE(expect_refusal(in, dir.path("x.vol"), bad).find("--range"), std::string::npos);
}

TEST(OpenVdbImport, ConstantGrid) {
  ScratchDirectory dir;
  const std::string in = dir.path("c.vdb");
  auto grid = openvdb::FloatGrid::create(0.0f);
  grid->setName("constant");
  grid->tree().fill(openvdb::CoordBBox(openvdb::Coord(0, 0, 0), openvdb::Coord(39, 19, 9)), 2.5f, true);
  write_grids(in, {grid});
  import_vdb(in, dir.path("f.vol"), {});
  Volume f(dir.path("f.vol"));
  EXPECT_EQ(f.dims(), (Dims{40, 20, 10}));
  EXPECT_EQ(f.header().value_min, 2.5);
  EXPECT_EQ(f.header().value_max, 2.5);
  ImportOptions o;
  o.type = VoxelType::u8;
  import_vdb(in, dir.path("u8.vol"), o);
  Volume q(dir.path("u8.vol"));
  // The tree holds 2.5 and the background 0; both must come back exactly.
  expect_matches_grid(q, *grid, openvdb::Coord(0, 0, 0), 1e-12);
}

TEST(OpenVdbImport, NonFiniteValuesAreRefused) {
  ScratchDirectory dir;
  const std::string in = dir.path("nan.vdb"), out = dir.path("nan.vol");
  auto grid = openvdb::FloatGrid::create(0.0f);
  grid->setName("broken");
  grid->tree().setValue(openvdb::Coord(0, 0, 0), 1.0f);
  grid->tree().setValue(openvdb::Coord(3, 4, 5), std::numeric_limits<float>::quiet_NaN());
  write_grids(in, {grid});
  std::string m = expect_refusal(in, out, {});
  EXPECT_NE(m.find("'broken'"), std::string::npos) << m;
  EXPECT_NE(m.find("(3, 4, 5)"), std::string::npos) << m;
  ImportOptions o;
  o.type = VoxelType::u8;  // the value range is not finite either
  m = expect_refusal(in, out, o);
  EXPECT_NE(m.find("--range"), std::string::npos) << m;
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"nan.vdb"});
}

TEST(OpenVdbImport, EmptyGridIsRefusedUnlessABoxIsGiven) {
  ScratchDirectory dir;
  const std::string in = dir.path("e.vdb"), out = dir.path("e.vol");
  auto grid = openvdb::FloatGrid::create(1.25f);
  grid->setName("nothing");
  write_grids(in, {grid});
  const std::string m = expect_refusal(in, out, {});
  EXPECT_NE(m.find("'nothing'"), std::string::npos) << m;
  EXPECT_NE(m.find("no active voxels"), std::string::npos) << m;
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"e.vdb"});
  ImportOptions o;
  o.bbox = std::array<int64_t, 6>{0, 0, 0, 3, 4, 5};
  import_vdb(in, out, o);
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{4, 5, 6}));
  EXPECT_EQ(v.header().value_min, 1.25);
  EXPECT_EQ(v.header().value_max, 1.25);
}

// Issue 14: a few flipped bits put one voxel thousands of voxels away; the dense box would be tens
// of GB around a handful of active voxels. Refused unless --bbox or --force; with --force the
// free-disk check still stops a box the disk cannot hold.
TEST(OpenVdbImport, AbsurdlySparseBoxIsRefusedUnlessAskedFor) {
  ScratchDirectory dir;
  const std::string in = dir.path("sparse.vdb"), out = dir.path("sparse.vol");
  auto grid = openvdb::FloatGrid::create(0.0f);
  grid->setName("density");
  grid->tree().setValue(openvdb::Coord(0, 0, 0), 1.0f);
  grid->tree().setValue(openvdb::Coord(1, 1, 1), 2.0f);
  grid->tree().setValue(openvdb::Coord(3901, 3303, 3071), 3.0f);  // the box of the issue: 3902 x 3304 x 3072
  write_grids(in, {grid});
  const std::string m = expect_refusal(in, out, {});
  EXPECT_NE(m.find("3902 x 3304 x 3072"), std::string::npos) << m;
  EXPECT_NE(m.find("only 3 active voxels"), std::string::npos) << m;
  EXPECT_NE(m.find("--bbox"), std::string::npos) << m;
  EXPECT_NE(m.find("--force"), std::string::npos) << m;
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"sparse.vdb"});
  // --force passes the sparsity check; a disk of 1 GB cannot take 158 GB.
  ::setenv("MATRYOSHKA_FREE_DISK_BYTES", "1000000000", 1);
  ImportOptions forced;
  forced.force = true;
  std::string full;
  try {
    import_vdb(in, out, forced);
  } catch (const Error& e) {
    full = e.what();  // names the output: it is the output's file system that is too small
  }
  ::unsetenv("MATRYOSHKA_FREE_DISK_BYTES");
  EXPECT_EQ(full.rfind(out, 0), 0u) << full;
  EXPECT_NE(full.find("1000000000 bytes (1.0 GB) free"), std::string::npos) << full;
  EXPECT_NE(full.find("needs 178157832192 bytes"), std::string::npos) << full;  // 158.4 GB of voxels + aprons
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"sparse.vdb"});
  // A box the user chose is imported.
  ImportOptions box;
  box.bbox = std::array<int64_t, 6>{0, 0, 0, 3, 3, 3};
  import_vdb(in, out, box);
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{4, 4, 4}));
  EXPECT_EQ(v.voxel(1, 1, 1), 2.0);
}

TEST(OpenVdbImport, Vec3dMagnitudeAndGridChoice) {
  ScratchDirectory dir;
  const std::string in = dir.path("m.vdb"), out = dir.path("m.vol");
  auto vec = openvdb::Vec3DGrid::create(openvdb::Vec3d(0, 0, 0));
  vec->setName("wind");
  auto acc = vec->getAccessor();
  for (int i = 0; i < 9; ++i)
    for (int j = 0; j < 7; ++j) acc.setValue(openvdb::Coord(i, j, i % 3), openvdb::Vec3d(i, -j, 2));
  auto a = openvdb::FloatGrid::create(0.0f);
  a->setName("a");
  a->tree().setValue(openvdb::Coord(1, 1, 1), 1.0f);
  auto b = openvdb::FloatGrid::create(0.0f);
  b->setName("b");
  b->tree().setValue(openvdb::Coord(2, 2, 2), 2.0f);
  auto mask = openvdb::BoolGrid::create(false);
  mask->setName("flags");
  mask->tree().setValue(openvdb::Coord(0, 0, 0), true);
  write_grids(in, {vec, a, b, mask});

  const std::string several = expect_refusal(in, out, {});
  for (const char* name : {"'wind'", "'a'", "'b'", "'flags'"}) EXPECT_NE(several.find(name), std::string::npos) << several;
  ImportOptions o;
  o.grid = "flags";
  const std::string m = expect_refusal(in, out, o);
  EXPECT_NE(m.find("'flags'"), std::string::npos) << m;
  EXPECT_NE(m.find("bool"), std::string::npos) << m;
  o.grid = "a";
  o.magnitude = true;
  EXPECT_NE(expect_refusal(in, out, o).find("--magnitude"), std::string::npos);
  o.grid = "";  // --magnitude picks the single vec3 grid
  import_vdb(in, out, o);
  Volume v(out);
  EXPECT_EQ(v.dims(), (Dims{9, 7, 3}));
  expect_matches_grid(v, *vec, openvdb::Coord(0, 0, 0), 1e-5);
  EXPECT_NEAR(v.voxel(8, 6, 2), std::sqrt(64.0 + 36 + 4), 1e-5);
}

TEST(OpenVdbImport, SmallBudgetStillStreamsBricks) {
  ScratchDirectory dir;
  const std::string in = dir.path("big.vdb");
  auto grid = openvdb::FloatGrid::create(0.0f);
  grid->setName("fog");
  std::mt19937 rng(11);
  auto acc = grid->getAccessor();
  for (int i = 0; i < 20000; ++i)
    acc.setValue(openvdb::Coord(int(rng() % 150), int(rng() % 130), int(rng() % 90)), float(rng() % 1000) / 8);
  write_grids(in, {grid});
  const auto box = grid->evalActiveVoxelBoundingBox();
  const uint64_t dense_bytes = uint64_t(box.volume()) * 4;
  for (uint64_t budget : {uint64_t(1) << 30, dense_bytes / 40}) {
    ImportOptions o;
    o.brick_edge = 16;
    o.memory_budget = budget;
    ImportStatistics stats;
    o.statistics = &stats;
    const std::string out = dir.path("out" + std::to_string(budget) + ".vol");
    import_vdb(in, out, o);
    EXPECT_LE(stats.peak_buffer_bytes, budget);
    EXPECT_LT(stats.peak_buffer_bytes, dense_bytes / 4) << "never a dense copy";
    Volume v(out);
    expect_matches_grid(v, *grid, box.min(), 0.0);
  }
}

// ---------------------------------------------------------------- broken input

TEST(OpenVdbImport, BrokenFilesAreRefusedCleanly) {
  ScratchDirectory dir;
  const std::string good = dir.path("good.vdb");
  auto grid = scattered_grid<openvdb::FloatGrid>("values", 0.0f);
  write_grids(good, {grid});
  std::ifstream in(good, std::ios::binary);
  const std::vector<char> bytes(std::istreambuf_iterator<char>(in), {});
  auto write = [&](const std::string& name, size_t n) {
    std::ofstream(dir.path(name), std::ios::binary).write(bytes.data(), std::streamsize(n));
    return dir.path(name);
  };
  std::ofstream(dir.path("text.vdb")) << "this is not a VDB file at all\n";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {write("half.vdb", bytes.size() / 2), "truncated"},
      {write("short.vdb", bytes.size() - 1), "truncated"},
      {write("header.vdb", 70), "truncated"},
      {write("tiny.vdb", 5), "not an OpenVDB file"},
      {dir.path("text.vdb"), "not an OpenVDB file"},
      {dir.path("missing.vdb"), "no such file"},
  };
  for (const auto& [path, mention] : cases) {
    const std::string m = expect_refusal(path, dir.path("out.vol"), {});
    EXPECT_NE(m.find(mention), std::string::npos) << path << ": " << m;
    EXPECT_THROW(describe_vdb(path), Error) << path;
  }
  for (const auto& name : entries(dir.root())) EXPECT_EQ(name.find(".vol"), std::string::npos) << name;
}

TEST(OpenVdbImport, CliRefusalAndInfo) {
  ScratchDirectory dir;
  const std::string in = dir.path("two.vdb"), out = dir.path("out.vol");
  auto a = scattered_grid<openvdb::FloatGrid>("alpha", 0.0f);
  auto b = scattered_grid<openvdb::DoubleGrid>("beta", 0.0);
  write_grids(in, {a, b});
  const auto r = testing::run_cli("import '" + in + "' -o '" + out + "'");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find("alpha"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("beta"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(out));
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"two.vdb"});

  const auto ok = testing::run_cli("import '" + in + "' -o '" + out + "' --grid beta --type u16 --brick 8");
  EXPECT_EQ(ok.exit_code, 0) << ok.err;
  EXPECT_EQ(Volume(out).type(), VoxelType::u16);

  const auto info = testing::run_cli("info '" + in + "' --json");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  const auto j = nlohmann::json::parse(info.out);
  EXPECT_EQ(j["kind"], "vdb");
  ASSERT_EQ(j["grids"].size(), 2u);
  EXPECT_EQ(j["grids"][1]["name"], "beta");
  EXPECT_EQ(j["grids"][1]["value_type"], "double");
  EXPECT_EQ(j["grids"][1]["active_voxels"], b->activeVoxelCount());
}

}  // namespace
}  // namespace matryoshka
