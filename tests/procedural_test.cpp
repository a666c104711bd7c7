// Procedural fields: values against formulas written out here, determinism by seed (and across
// thread counts and brick layouts), and the statistics of the noise field.
#include <cmath>
#include <fstream>
#include <iterator>
#include <set>
#include <string>
#include <vector>

#include "core/parallel.h"
#include "generate/procedural.h"
#include "test_support.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
constexpr double kPi = 3.14159265358979323846;

std::vector<char> file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), {});
}

// Marschner & Lobb (1994), "An evaluation of reconstruction filters for volume rendering", eq. 3:
// rho(x,y,z) = (1 - sin(pi z / 2) + alpha (1 + rho_r(sqrt(x^2 + y^2)))) / (2 (1 + alpha)),
// rho_r(r) = cos(2 pi f_M cos(pi r / 2)), on [-1, 1]^3, with f_M = 6, alpha = 0.25.
double marschner_lobb(double x, double y, double z) {
  const double alpha = 0.25, fm = 6;
  const double r = std::hypot(x, y);
  return (1 - std::sin(kPi * z / 2) + alpha * (1 + std::cos(2 * kPi * fm * std::cos(kPi * r / 2)))) / (2 * (1 + alpha));
}

std::string generate(const ScratchDirectory& dir, const std::string& name, Field field, Dims dims, VoxelType type,
                     uint64_t seed, uint32_t edge = 32, BrickEncoding encoding = BrickEncoding::raw) {
  GenerateOptions o;
  o.field = field;
  o.dims = dims;
  o.type = type;
  o.seed = seed;
  o.brick_edge = edge;
  o.encoding = encoding;
  const std::string path = dir.path(name);
  generate_volume(path, o);
  return path;
}

std::vector<double> all_voxels(const Volume& v) {
  std::vector<double> out;
  for (uint64_t z = 0; z < v.dims()[2]; ++z)
    for (uint64_t y = 0; y < v.dims()[1]; ++y)
      for (uint64_t x = 0; x < v.dims()[0]; ++x) out.push_back(v.voxel(x, y, z));
  return out;
}

}  // namespace

TEST(Procedural, FieldNamesParse) {
  EXPECT_EQ(parse_field("sphere"), Field::sphere);
  EXPECT_EQ(parse_field("torus"), Field::torus);
  EXPECT_EQ(parse_field("marschner-lobb"), Field::marschner_lobb);
  EXPECT_EQ(parse_field("ml"), Field::marschner_lobb);
  EXPECT_EQ(parse_field("noise"), Field::noise);
  EXPECT_FALSE(parse_field("cube").has_value());
  EXPECT_STREQ(field_name(Field::marschner_lobb), "marschner-lobb");
}

TEST(Procedural, SphereHalfIsosurfaceHasRadiusQuarterOfSmallestDimension) {
  const Dims dims{40, 64, 50};  // min_dim 40: radius 10 around the centre (19.5, 31.5, 24.5)
  const double cx = 19.5, cy = 31.5, cz = 24.5;
  auto f = [&](double x, double y, double z) { return field_value(Field::sphere, dims, 1, x, y, z); };
  EXPECT_DOUBLE_EQ(f(cx, cy, cz), 1.0);
  EXPECT_DOUBLE_EQ(f(cx + 10, cy, cz), 0.5);
  EXPECT_DOUBLE_EQ(f(cx, cy - 10, cz), 0.5);
  EXPECT_DOUBLE_EQ(f(cx, cy, cz + 10), 0.5);
  EXPECT_DOUBLE_EQ(f(cx + 6, cy + 8, cz), 0.5);   // 6-8-10
  EXPECT_DOUBLE_EQ(f(cx + 2, cy - 4, cz + 4), 0.7);  // r = 6
  EXPECT_DOUBLE_EQ(f(cx + 5, cy, cz), 0.75);
  EXPECT_DOUBLE_EQ(f(cx + 20, cy, cz), 0.0);
  EXPECT_DOUBLE_EQ(f(0, 0, 0), 0.0);  // clamped
  EXPECT_GT(f(cx + 9.9, cy, cz), 0.5);
  EXPECT_LT(f(cx + 10.1, cy, cz), 0.5);
}

TEST(Procedural, GeneratedSphereMatchesTheFormulaAtEveryVoxel) {
  ScratchDirectory dir;
  const Dims dims{20, 24, 29};
  const Volume v(generate(dir, "s.vol", Field::sphere, dims, VoxelType::f64, 1, 8));
  const double cx = 9.5, cy = 11.5, cz = 14, half = 10;
  uint64_t i = 0;
  const auto values = all_voxels(v);
  for (uint64_t z = 0; z < dims[2]; ++z)
    for (uint64_t y = 0; y < dims[1]; ++y)
      for (uint64_t x = 0; x < dims[0]; ++x, ++i) {
        const double r = std::sqrt((x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz));
        ASSERT_NEAR(values[i], std::max(0.0, std::min(1.0, 1 - r / half)), 1e-12) << x << " " << y << " " << z;
      }
  // u8: the centre of an odd cube is exactly 1 -> 255.
  const Volume u(generate(dir, "u.vol", Field::sphere, {21, 21, 21}, VoxelType::u8, 1));
  EXPECT_EQ(u.voxel(10, 10, 10), 255);
  EXPECT_EQ(u.header().value_max, 255);
  EXPECT_EQ(u.voxel(0, 0, 0), 0);
}

// The generator evaluates noise row by row with the lattice hashed once per lattice cell; every
// voxel must still be field_value's, the per-voxel definition, exactly.
TEST(Procedural, GeneratedNoiseEqualsTheFieldAtEveryVoxel) {
  ScratchDirectory dir;
  for (const Dims dims : {Dims{37, 23, 19}, Dims{8, 64, 9}}) {
    const Volume v(generate(dir, "n.vol", Field::noise, dims, VoxelType::f64, 7, 8));
    const auto values = all_voxels(v);
    uint64_t i = 0;
    for (uint64_t z = 0; z < dims[2]; ++z)
      for (uint64_t y = 0; y < dims[1]; ++y)
        for (uint64_t x = 0; x < dims[0]; ++x, ++i)
          ASSERT_EQ(values[i], field_value(Field::noise, dims, 7, double(x), double(y), double(z))) << x << " " << y << " " << z;
  }
}

TEST(Procedural, TorusPeaksOnItsCircle) {
  const Dims dims{100, 100, 60};  // min_dim 60: circle radius 18 in z = 29.5, tube half-width 15
  auto f = [&](double x, double y, double z) { return field_value(Field::torus, dims, 1, x, y, z); };
  EXPECT_DOUBLE_EQ(f(49.5 + 18, 49.5, 29.5), 1.0);
  EXPECT_DOUBLE_EQ(f(49.5, 49.5 - 18, 29.5), 1.0);
  EXPECT_DOUBLE_EQ(f(49.5 + 18, 49.5, 29.5 + 7.5), 0.5);
  EXPECT_DOUBLE_EQ(f(49.5, 49.5, 29.5), 0.0);  // the hole
}

TEST(Procedural, MarschnerLobbMatchesTheDefinition) {
  const Dims dims{41, 41, 41};  // voxel i maps to 2 i / 40 - 1
  auto f = [&](double x, double y, double z) { return field_value(Field::marschner_lobb, dims, 1, x, y, z); };
  // Worked by hand: centre r = 0, rho_r = cos(12 pi) = 1 -> (1 - 0 + 0.5) / 2.5 = 0.6;
  // top face z = 1 -> (1 - 1 + 0.5) / 2.5 = 0.2; bottom face z = -1 -> 2.5 / 2.5 = 1.
  EXPECT_NEAR(f(20, 20, 20), 0.6, 1e-12);
  EXPECT_NEAR(f(20, 20, 40), 0.2, 1e-12);
  EXPECT_NEAR(f(20, 20, 0), 1.0, 1e-12);
  EXPECT_NEAR(f(40, 20, 20), 0.6, 1e-12);  // r = 1: cos(pi/2) = 0, rho_r = 1
  // And at scattered points against the formula.
  for (double x : {0.0, 3.0, 11.0, 27.0, 40.0})
    for (double y : {1.0, 20.0, 33.0})
      for (double z : {5.0, 20.0, 38.0})
        EXPECT_NEAR(f(x, y, z), marschner_lobb(x / 20 - 1, y / 20 - 1, z / 20 - 1), 1e-12) << x << y << z;
  // In a generated f32 volume.
  ScratchDirectory dir;
  const Dims small{17, 9, 13};
  const Volume v(generate(dir, "ml.vol", Field::marschner_lobb, small, VoxelType::f32, 1, 4));
  for (uint64_t z = 0; z < 13; ++z)
    for (uint64_t y = 0; y < 9; ++y)
      for (uint64_t x = 0; x < 17; ++x)
        ASSERT_NEAR(v.voxel(x, y, z), marschner_lobb(x / 8.0 - 1, y / 4.0 - 1, z / 6.0 - 1), 1e-6);
}

TEST(Procedural, SameSeedGivesByteIdenticalFiles) {
  ScratchDirectory dir;
  const auto a = file_bytes(generate(dir, "a.vol", Field::noise, {33, 20, 41}, VoxelType::f32, 7, 8));
  const auto b = file_bytes(generate(dir, "b.vol", Field::noise, {33, 20, 41}, VoxelType::f32, 7, 8));
  std::vector<char> c;
  {
    ThreadLimit one(1);
    c = file_bytes(generate(dir, "c.vol", Field::noise, {33, 20, 41}, VoxelType::f32, 7, 8));
  }
  ASSERT_GT(a.size(), 4096u);
  EXPECT_TRUE(a == b);
  EXPECT_TRUE(a == c) << "thread count changed the output";
  const auto z1 = file_bytes(generate(dir, "z1.vol", Field::noise, {33, 20, 41}, VoxelType::u16, 7, 8, BrickEncoding::zstd));
  const auto z2 = file_bytes(generate(dir, "z2.vol", Field::noise, {33, 20, 41}, VoxelType::u16, 7, 8, BrickEncoding::zstd));
  EXPECT_TRUE(z1 == z2);
}

TEST(Procedural, DifferentSeedsGiveDifferentNoise) {
  ScratchDirectory dir;
  const Volume a(generate(dir, "a.vol", Field::noise, {24, 24, 24}, VoxelType::f32, 1));
  const Volume b(generate(dir, "b.vol", Field::noise, {24, 24, 24}, VoxelType::f32, 2));
  const auto va = all_voxels(a), vb = all_voxels(b);
  uint64_t differing = 0;
  for (size_t i = 0; i < va.size(); ++i) differing += va[i] != vb[i];
  EXPECT_GT(differing, va.size() / 2);
}

TEST(Procedural, VoxelValuesDoNotDependOnTheBrickLayout) {
  ScratchDirectory dir;
  const Volume a(generate(dir, "a.vol", Field::noise, {19, 30, 11}, VoxelType::u8, 5, 2, BrickEncoding::raw));
  const Volume b(generate(dir, "b.vol", Field::noise, {19, 30, 11}, VoxelType::u8, 5, 64, BrickEncoding::zstd));
  EXPECT_EQ(all_voxels(a), all_voxels(b));
}

TEST(Procedural, NoiseIsInUnitRangeWithManyDistinctValues) {
  ScratchDirectory dir;
  const Dims dims{32, 32, 32};
  const Volume v(generate(dir, "n.vol", Field::noise, dims, VoxelType::f32, 3));
  std::set<double> distinct;
  for (double x : all_voxels(v)) {
    ASSERT_GE(x, 0.0);
    ASSERT_LE(x, 1.0);
    distinct.insert(x);
  }
  EXPECT_GT(distinct.size(), 5000u);
  EXPECT_GE(v.header().value_min, 0.0);
  EXPECT_LE(v.header().value_max, 1.0);
  EXPECT_GT(v.header().value_max - v.header().value_min, 0.3);
  // field_value directly, off the lattice, over a bigger domain.
  for (int i = 0; i < 2000; ++i) {
    const double x = i * 0.37, y = i * 0.11 + 3, z = 63 - i * 0.029;
    const double n = field_value(Field::noise, {64, 64, 64}, 11, x, y, z);
    ASSERT_GE(n, 0.0);
    ASSERT_LE(n, 1.0);
  }
}

TEST(Procedural, StoredConversionScalesToTheTypeRange) {
  EXPECT_EQ(field_to_stored(VoxelType::u8, 1.0), 255);
  EXPECT_EQ(field_to_stored(VoxelType::u8, 0.5), 128);  // round(127.5)
  EXPECT_EQ(field_to_stored(VoxelType::u16, 1.0), 65535);
  EXPECT_EQ(field_to_stored(VoxelType::i16, 1.0), 32767);
  EXPECT_EQ(field_to_stored(VoxelType::i16, 0.0), 0);
  EXPECT_EQ(field_to_stored(VoxelType::f32, 0.1), double(0.1f));
  EXPECT_EQ(field_to_stored(VoxelType::f64, 0.1), 0.1);
}

}  // namespace matryoshka
