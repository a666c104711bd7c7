// VolumeWriter round trips for every voxel type, both encodings, several brick edges and awkward
// dimensions, in slice mode and in shuffled brick mode: every voxel (aprons included) reads back as
// written, and the header and brick statistics equal a brute-force computation done here.
// Also: misuse is refused, and an abandoned or failed write leaves nothing behind.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "core/error.h"
#include "test_support.h"
#include "volume/volume.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

enum class Mode { whole_volume, random_slice_batches, shuffled_bricks };
const char* mode_name(Mode m) {
  return m == Mode::whole_volume ? "whole_volume" : m == Mode::random_slice_batches ? "slice_batches" : "shuffled_bricks";
}

std::vector<std::string> directory_entries(const std::filesystem::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : std::filesystem::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

// The brick grid as the spec states it, computed here without BrickGrid.
uint64_t spec_count(uint64_t dim, uint64_t edge) { return dim <= 1 ? 1 : (dim - 1 + edge - 1) / edge; }
uint64_t spec_extent(uint64_t dim, uint64_t edge, uint64_t b) {
  return std::min(b * edge + edge, dim - 1) - b * edge + 1;
}

template <typename T>
std::vector<T> random_values(uint64_t n, std::mt19937_64& rng) {
  std::vector<T> v(n);
  if constexpr (std::is_floating_point_v<T>) {
    std::uniform_real_distribution<double> big(-1e6, 1e6), small(-1, 1);
    for (uint64_t i = 0; i < n; ++i) v[i] = T(i % 3 == 0 ? small(rng) : big(rng));
  } else {
    std::uniform_int_distribution<int64_t> d(std::numeric_limits<T>::lowest(), std::numeric_limits<T>::max());
    for (uint64_t i = 0; i < n; ++i) v[i] = T(d(rng));
    // Runs of equal values so zstd has something to do.
    for (uint64_t i = 0; i + 8 < n; i += 17) std::fill(v.begin() + i, v.begin() + i + 8, v[i]);
  }
  return v;
}

// Copies brick (bx, by, bz) out of a whole x-fastest volume, apron included.
template <typename T>
std::vector<T> cut_brick(const std::vector<T>& all, const Dims& dims, uint32_t edge, uint64_t bx, uint64_t by,
                         uint64_t bz) {
  const uint64_t ex = spec_extent(dims[0], edge, bx), ey = spec_extent(dims[1], edge, by),
                 ez = spec_extent(dims[2], edge, bz);
  std::vector<T> out;
  out.reserve(ex * ey * ez);
  for (uint64_t z = 0; z < ez; ++z)
    for (uint64_t y = 0; y < ey; ++y)
      for (uint64_t x = 0; x < ex; ++x)
        out.push_back(all[((bz * edge + z) * dims[1] + (by * edge + y)) * dims[0] + bx * edge + x]);
  return out;
}

template <typename T>
void write_in_mode(const std::string& path, const VolumeDescription& d, const std::vector<T>& v, Mode mode,
                   std::mt19937_64& rng) {
  if (mode == Mode::whole_volume) {
    write_volume(path, d, v.data());
    return;
  }
  VolumeWriter writer(path, d);
  const uint64_t slice = d.dims[0] * d.dims[1];
  if (mode == Mode::random_slice_batches) {
    uint64_t z = 0;
    while (z < d.dims[2]) {
      const uint64_t n = std::min<uint64_t>(d.dims[2] - z, 1 + rng() % (d.brick_edge + 3));
      writer.write_slices(v.data() + z * slice, n);
      z += n;
    }
  } else {
    const uint64_t cx = spec_count(d.dims[0], d.brick_edge), cy = spec_count(d.dims[1], d.brick_edge),
                   cz = spec_count(d.dims[2], d.brick_edge);
    EXPECT_EQ(writer.grid().counts, (Dims{cx, cy, cz}));
    std::vector<uint64_t> order(cx * cy * cz);
    for (uint64_t i = 0; i < order.size(); ++i) order[i] = i;
    std::shuffle(order.begin(), order.end(), rng);
    for (uint64_t i : order) {
      const uint64_t bx = i % cx, by = (i / cx) % cy, bz = i / (cx * cy);
      const auto brick = cut_brick(v, d.dims, d.brick_edge, bx, by, bz);
      writer.write_brick(bx, by, bz, brick.data());
    }
  }
  writer.finish();
}

template <typename T>
void check_read_back(const std::string& path, const VolumeDescription& d, const std::vector<T>& v) {
  const Volume vol(path);
  const VolumeHeader& h = vol.header();
  ASSERT_EQ(vol.type(), d.type);
  ASSERT_EQ(vol.dims(), d.dims);
  EXPECT_EQ(h.brick_edge, d.brick_edge);
  EXPECT_EQ(h.spacing, d.spacing);
  EXPECT_EQ(h.origin, d.origin);
  // Brute-force statistics over each voxel once.
  double mn = std::numeric_limits<double>::infinity(), mx = -mn;
  long double sum = 0;
  for (T x : v) {
    mn = std::min(mn, double(x));
    mx = std::max(mx, double(x));
    sum += double(x);
  }
  const double mean = double(sum / v.size());
  EXPECT_EQ(h.value_min, mn);
  EXPECT_EQ(h.value_max, mx);
  EXPECT_NEAR(h.value_mean, mean, 1e-10 * std::max({1.0, std::fabs(mn), std::fabs(mx)}));
  // Every brick, every voxel including the apron.
  const uint64_t cx = spec_count(d.dims[0], d.brick_edge), cy = spec_count(d.dims[1], d.brick_edge),
                 cz = spec_count(d.dims[2], d.brick_edge);
  ASSERT_EQ(h.brick_count, cx * cy * cz);
  for (uint64_t i = 0; i < h.brick_count; ++i) {
    const uint64_t bx = i % cx, by = (i / cx) % cy, bz = i / (cx * cy);
    const auto expected = cut_brick(v, d.dims, d.brick_edge, bx, by, bz);
    const BrickView b = vol.brick(i);
    ASSERT_EQ(b.origin, (std::array<uint64_t, 3>{bx * d.brick_edge, by * d.brick_edge, bz * d.brick_edge}));
    ASSERT_EQ(b.extent, (std::array<uint32_t, 3>{uint32_t(spec_extent(d.dims[0], d.brick_edge, bx)),
                                                 uint32_t(spec_extent(d.dims[1], d.brick_edge, by)),
                                                 uint32_t(spec_extent(d.dims[2], d.brick_edge, bz))}));
    ASSERT_EQ(std::memcmp(b.data, expected.data(), expected.size() * sizeof(T)), 0) << "brick " << i;
    const BrickEntry e = vol.brick_entry(i);
    EXPECT_EQ(e.encoding, d.encoding);
    EXPECT_EQ(e.value_min, double(*std::min_element(expected.begin(), expected.end()))) << "brick " << i;
    EXPECT_EQ(e.value_max, double(*std::max_element(expected.begin(), expected.end()))) << "brick " << i;
  }
  // The voxel path (brick_of + local offset) for small volumes.
  if (v.size() <= 40000) {
    for (uint64_t z = 0; z < d.dims[2]; ++z)
      for (uint64_t y = 0; y < d.dims[1]; ++y)
        for (uint64_t x = 0; x < d.dims[0]; ++x) {
          const T got = read_voxel<T>(vol, x, y, z);
          ASSERT_EQ(std::memcmp(&got, &v[(z * d.dims[1] + y) * d.dims[0] + x], sizeof(T)), 0) << x << "," << y << "," << z;
        }
  }
  EXPECT_NO_THROW(vol.verify_all());
}

struct Shape {
  Dims dims;
  std::vector<uint32_t> edges;
};
const std::vector<Shape>& shapes() {
  static const std::vector<Shape> s = {
      {{1, 1, 1}, {2, 256}},    {{1, 9, 5}, {2, 4}},       {{9, 1, 5}, {2, 4}},      {{9, 5, 1}, {2, 4}},
      {{2, 2, 2}, {2, 32}},     {{3, 3, 3}, {2}},          {{7, 13, 31}, {2, 4, 8, 32}},
      {{66, 66, 66}, {16, 64}}, {{33, 17, 2}, {16, 32}}, {{129, 3, 5}, {128, 256}}};
  return s;
}

template <typename T>
void round_trip_all(VoxelType type) {
  ScratchDirectory dir;
  std::mt19937_64 rng(uint64_t(type) * 1000003);
  // Each (shape, edge) is written three times, in all three modes, with both encodings, rotating
  // which mode gets which encoding (every commit costs an fsync, so the full 6-way product is not run).
  const Mode modes[3] = {Mode::whole_volume, Mode::random_slice_batches, Mode::shuffled_bricks};
  uint64_t k = 0;
  for (const Shape& shape : shapes()) {
    const auto values = random_values<T>(shape.dims[0] * shape.dims[1] * shape.dims[2], rng);
    for (uint32_t edge : shape.edges) {
      ++k;
      const std::pair<BrickEncoding, Mode> runs[3] = {
          {BrickEncoding::raw, modes[k % 3]},
          {BrickEncoding::zstd, modes[(k + 1) % 3]},
          {k % 2 ? BrickEncoding::raw : BrickEncoding::zstd, modes[(k + 2) % 3]}};
      for (const auto& [encoding, mode] : runs) {
        SCOPED_TRACE(::testing::Message() << voxel_type_name(type) << " " << shape.dims[0] << "x" << shape.dims[1]
                                          << "x" << shape.dims[2] << " edge " << edge << " "
                                          << (encoding == BrickEncoding::raw ? "raw" : "zstd") << " "
                                          << mode_name(mode));
        VolumeDescription d;
        d.dims = shape.dims;
        d.type = type;
        d.brick_edge = edge;
        d.encoding = encoding;
        d.spacing = {0.5, 1.25, 3.0};
        d.origin = {-1.0, 2.0, 1e3};
        const std::string path = dir.path("rt.vol");
        write_in_mode(path, d, values, mode, rng);
        check_read_back(path, d, values);
        if (::testing::Test::HasFatalFailure()) return;
      }
    }
  }
  EXPECT_EQ(directory_entries(dir.root()), std::vector<std::string>{"rt.vol"});  // no temporaries left
}

}  // namespace

TEST(VolumeRoundTrip, U8) { round_trip_all<uint8_t>(VoxelType::u8); }
TEST(VolumeRoundTrip, U16) { round_trip_all<uint16_t>(VoxelType::u16); }
TEST(VolumeRoundTrip, I16) { round_trip_all<int16_t>(VoxelType::i16); }
TEST(VolumeRoundTrip, F32) { round_trip_all<float>(VoxelType::f32); }
TEST(VolumeRoundTrip, F64) { round_trip_all<double>(VoxelType::f64); }

TEST(VolumeRoundTrip, TypeExtremesAreKeptAndReported) {
  ScratchDirectory dir;
  auto run = [&](auto tag, VoxelType type) {
    using T = decltype(tag);
    std::vector<T> v(4 * 3 * 5, T(1));
    v[7] = std::numeric_limits<T>::lowest();
    v[50] = std::numeric_limits<T>::max();
    if constexpr (std::is_floating_point_v<T>) v[9] = std::numeric_limits<T>::denorm_min();
    for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
      VolumeDescription d;
      d.dims = {4, 3, 5};
      d.type = type;
      d.brick_edge = 2;
      d.encoding = encoding;
      const std::string path = dir.path("x.vol");
      write_volume(path, d, v.data());
      const Volume vol(path);
      EXPECT_EQ(vol.header().value_min, double(std::numeric_limits<T>::lowest())) << voxel_type_name(type);
      EXPECT_EQ(vol.header().value_max, double(std::numeric_limits<T>::max())) << voxel_type_name(type);
      EXPECT_EQ(vol.voxel(3, 1, 0), double(std::numeric_limits<T>::lowest()));
      EXPECT_EQ(vol.voxel(2, 0, 4), double(std::numeric_limits<T>::max()));
    }
  };
  run(uint8_t{}, VoxelType::u8);
  run(uint16_t{}, VoxelType::u16);
  run(int16_t{}, VoxelType::i16);
  run(float{}, VoxelType::f32);
  run(double{}, VoxelType::f64);
}

TEST(VolumeStatistics, ApronVoxelsAreCountedOnceInBothModes) {
  // 5 x 1 x 1, edge 2: brick 0 stores x = 0..2, brick 1 stores x = 2..4; x = 2 is in both.
  // Mean over each voxel once = 9 / 5 = 1.8 (counting the shared voxel twice would give 3).
  ScratchDirectory dir;
  const uint8_t v[5] = {0, 0, 9, 0, 0};
  VolumeDescription d;
  d.dims = {5, 1, 1};
  d.brick_edge = 2;
  for (int mode = 0; mode < 3; ++mode) {
    const std::string path = dir.path("s.vol");
    {
      VolumeWriter w(path, d);
      if (mode == 0) w.write_slices(v, 1);
      const uint8_t b0[3] = {0, 0, 9}, b1[3] = {9, 0, 0};
      if (mode == 1) w.write_brick(0, 0, 0, b0), w.write_brick(1, 0, 0, b1);
      if (mode == 2) w.write_brick(1, 0, 0, b1), w.write_brick(0, 0, 0, b0);
      w.finish();
    }
    const Volume vol(path);
    EXPECT_EQ(vol.header().value_mean, 1.8) << mode;
    EXPECT_EQ(vol.header().value_min, 0);
    EXPECT_EQ(vol.header().value_max, 9);
    EXPECT_EQ(vol.brick_entry(0).value_max, 9);  // brick min/max include the apron
    EXPECT_EQ(vol.brick_entry(1).value_max, 9);
    EXPECT_EQ(vol.brick_entry(1).value_min, 0);
  }
}

TEST(VolumeWriter, QuantizationFieldsAreRecorded) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {3, 3, 3};
  d.type = VoxelType::u16;
  d.quantized = true;
  d.quantization_scale = 0.5;
  d.quantization_offset = -100;
  std::vector<uint16_t> v(27, 300);
  write_volume(dir.path("q.vol"), d, v.data());
  const Volume vol(dir.path("q.vol"));
  EXPECT_EQ(vol.header().flags, kFlagQuantized);
  EXPECT_EQ(vol.header().quantization_scale, 0.5);
  EXPECT_EQ(vol.header().quantization_offset, -100);
  EXPECT_EQ(vol.voxel(1, 1, 1), 300);  // stored values are what the caller passed
  EXPECT_EQ(vol.header().value_max, 300);

  d.quantized = false;
  write_volume(dir.path("u.vol"), d, v.data());
  const Volume plain(dir.path("u.vol"));
  EXPECT_EQ(plain.header().flags, 0u);
  EXPECT_EQ(plain.header().quantization_scale, 1.0);
  EXPECT_EQ(plain.header().quantization_offset, 0.0);
}

// The size the free-disk check uses is the exact length of the raw file the writer produces.
TEST(VolumeWriter, RawFileSizeIsKnownBeforeWritingAndRefusedWhenTheDiskIsTooSmall) {
  ScratchDirectory dir;
  struct Case {
    Dims dims;
    uint32_t edge;
    VoxelType type;
  };
  for (const Case& c : {Case{{8, 8, 8}, 2, VoxelType::u8}, Case{{33, 17, 5}, 16, VoxelType::f32},
                        Case{{1, 1, 1}, 32, VoxelType::u16}, Case{{40, 3, 70}, 32, VoxelType::f64},
                        Case{{65, 65, 2}, 64, VoxelType::i16}}) {
    VolumeDescription d;
    d.dims = c.dims;
    d.brick_edge = c.edge;
    d.type = c.type;
    const std::string path = dir.path("s.vol");
    {
      VolumeWriter w(path, d);
      const std::vector<uint8_t> slice(c.dims[0] * c.dims[1] * voxel_size(c.type), 0);
      for (uint64_t z = 0; z < c.dims[2]; ++z) w.write_slices(slice.data(), 1);
      w.finish();
    }
    EXPECT_EQ(raw_volume_file_bytes(d), std::filesystem::file_size(path));
    // One byte less free than needed: refused before anything is created, both numbers named.
    const uint64_t need = raw_volume_file_bytes(d);
    std::filesystem::remove(path);
    ::setenv("MATRYOSHKA_FREE_DISK_BYTES", std::to_string(need - 1).c_str(), 1);
    try {
      VolumeWriter w(path, d);
      ADD_FAILURE() << "not refused";
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("needs " + std::to_string(need) + " bytes"), std::string::npos) << m;
      EXPECT_NE(m.find(std::to_string(need - 1) + " bytes"), std::string::npos) << m;
    }
    ::unsetenv("MATRYOSHKA_FREE_DISK_BYTES");
    EXPECT_TRUE(directory_entries(dir.root()).empty());
  }
  // Metadata of absurd sizes saturates instead of wrapping.
  VolumeDescription huge;
  huge.dims = {kMaxAxis, kMaxAxis, kMaxAxis};
  huge.type = VoxelType::f64;
  EXPECT_EQ(raw_volume_file_bytes(huge), UINT64_MAX);
}

TEST(VolumeWriter, AbandonedWriteLeavesNothing) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {8, 8, 8};
  d.brick_edge = 2;
  const std::vector<uint8_t> v(512, 3);
  {
    VolumeWriter w(dir.path("a.vol"), d);
    // The temporary has no name at all (O_TMPFILE) or a hidden pid-tagged one (tests/output_file_test).
    const auto entries = directory_entries(dir.root());
    EXPECT_LE(entries.size(), 1u);
    for (const auto& e : entries) EXPECT_EQ(e.rfind(".a.vol.tmp.", 0), 0u) << e;
    EXPECT_FALSE(std::filesystem::exists(dir.path("a.vol")));
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
  {
    VolumeWriter w(dir.path("a.vol"), d);
    w.write_slices(v.data(), 5);
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
  {
    VolumeWriter w(dir.path("a.vol"), d);
    const std::vector<uint8_t> brick(27, 1);
    w.write_brick(1, 2, 3, brick.data());
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
  {
    VolumeWriter w(dir.path("a.vol"), d);
    w.write_slices(v.data(), 7);
    EXPECT_THROW(w.finish(), Error);  // one slice short
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
}

TEST(VolumeWriter, FailedWriteKeepsThePreviousFileIntact) {
  ScratchDirectory dir;
  const std::string path = dir.path("keep.vol");
  {
    std::ofstream(path) << "previous contents";
  }
  VolumeDescription d;
  d.dims = {4, 4, 4};
  d.type = VoxelType::f32;
  std::vector<float> v(64, 1.0f);
  v[40] = std::numeric_limits<float>::quiet_NaN();
  try {
    write_volume(path, d, v.data());
    ADD_FAILURE() << "NaN accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("NaN"), std::string::npos) << e.what();
  }
  EXPECT_EQ(directory_entries(dir.root()), std::vector<std::string>{"keep.vol"});
  std::ifstream in(path);
  std::string text;
  std::getline(in, text);
  EXPECT_EQ(text, "previous contents");
  // A successful write replaces it.
  v[40] = 2.0f;
  write_volume(path, d, v.data());
  EXPECT_EQ(Volume(path).header().value_max, 2.0);
  EXPECT_EQ(directory_entries(dir.root()), std::vector<std::string>{"keep.vol"});
}

TEST(VolumeWriter, NonFiniteVoxelsAreRefusedInBothModes) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {3, 3, 3};
  d.brick_edge = 2;
  for (VoxelType type : {VoxelType::f32, VoxelType::f64}) {
    d.type = type;
    for (double bad : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
                       -std::numeric_limits<double>::infinity()}) {
      dispatch_voxel_type(type, [&](auto tag) {
        using T = decltype(tag);
        std::vector<T> v(27, T(0));
        v[13] = T(bad);
        {
          VolumeWriter w(dir.path("n.vol"), d);
          EXPECT_THROW(w.write_slices(v.data(), 3), Error);
        }
        {
          VolumeWriter w(dir.path("n.vol"), d);
          EXPECT_THROW(w.write_brick(0, 0, 0, v.data()), Error);
        }
        return 0;
      });
    }
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
}

TEST(VolumeWriter, MisuseIsRefused) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {5, 5, 5};
  d.brick_edge = 2;  // 2 x 2 x 2 bricks of up to 3^3 voxels
  const std::vector<uint8_t> brick(27, 0), slices(125, 0);
  {
    VolumeWriter w(dir.path("m.vol"), d);
    w.write_brick(0, 0, 0, brick.data());
    EXPECT_THROW(w.write_brick(0, 0, 0, brick.data()), Error);
    EXPECT_THROW(w.write_brick(2, 0, 0, brick.data()), Error);
    EXPECT_THROW(w.write_slices(slices.data(), 1), Error);
    EXPECT_THROW(w.finish(), Error);  // 7 bricks missing
  }
  {
    VolumeWriter w(dir.path("m.vol"), d);
    w.write_slices(slices.data(), 5);
    EXPECT_THROW(w.write_slices(slices.data(), 1), Error);
    EXPECT_THROW(w.write_brick(0, 0, 0, brick.data()), Error);
  }
  {
    VolumeWriter w(dir.path("m.vol"), d);
    EXPECT_THROW(w.finish(), Error);  // nothing written
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
  {
    VolumeWriter w(dir.path("m.vol"), d);
    w.write_slices(slices.data(), 5);
    w.finish();
    EXPECT_NO_THROW(w.finish());  // a second finish is a no-op
  }
  EXPECT_EQ(directory_entries(dir.root()), std::vector<std::string>{"m.vol"});
}

TEST(VolumeWriter, InvalidDescriptionsAreRefusedBeforeAnythingIsCreated) {
  ScratchDirectory dir;
  const std::string path = dir.path("bad.vol");
  std::vector<void (*)(VolumeDescription&)> mutations = {
      [](VolumeDescription& d) { d.brick_edge = 1; },
      [](VolumeDescription& d) { d.brick_edge = 3; },
      [](VolumeDescription& d) { d.brick_edge = 512; },
      [](VolumeDescription& d) { d.dims[0] = 0; },
      [](VolumeDescription& d) { d.dims[2] = 1ull << 31; },
      [](VolumeDescription& d) { d.dims = {kMaxAxis, kMaxAxis, kMaxAxis}; },
      [](VolumeDescription& d) { d.spacing[1] = 0; },
      [](VolumeDescription& d) { d.spacing[2] = std::numeric_limits<double>::quiet_NaN(); },
      [](VolumeDescription& d) { d.origin[0] = std::numeric_limits<double>::infinity(); },
      [](VolumeDescription& d) { d.zstd_level = 0; },
      [](VolumeDescription& d) { d.zstd_level = 1000; },
      [](VolumeDescription& d) { d.quantized = true, d.quantization_scale = 0; },
  };
  for (auto mutate : mutations) {
    VolumeDescription d;
    mutate(d);
    try {
      VolumeWriter w(path, d);
      ADD_FAILURE() << "accepted";
    } catch (const Error& e) {
      EXPECT_EQ(std::string(e.what()).rfind(path + ": ", 0), 0u) << e.what();
    }
  }
  EXPECT_TRUE(directory_entries(dir.root()).empty());
  try {
    VolumeWriter w(dir.path("no/such/dir/x.vol"), VolumeDescription{});
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("directory does not exist"), std::string::npos) << e.what();
  }
}

}  // namespace matryoshka
