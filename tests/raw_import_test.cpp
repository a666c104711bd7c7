// Headerless raw import: every type in both byte orders, header skipping, format detection, and
// refusal of sizes that do not match (no output left behind).
#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "core/error.h"
#include "import/import.h"
#include "test_support.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
namespace fs = std::filesystem;

void write_file(const std::string& path, const std::vector<uint8_t>& bytes) {
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}
std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  return names;
}

ImportOptions raw_options(Dims dims, VoxelType type) {
  ImportOptions o;
  o.format = ImportFormat::raw;
  o.dims = dims;
  o.type = type;
  return o;
}

}  // namespace

TEST(RawImport, EveryTypeInBothByteOrders) {
  ScratchDirectory dir;
  const Dims dims{3, 4, 5};
  const uint64_t n = 60;
  for (VoxelType type : {VoxelType::u8, VoxelType::u16, VoxelType::i16, VoxelType::f32, VoxelType::f64}) {
    dispatch_voxel_type(type, [&](auto tag) {
      using T = decltype(tag);
      std::vector<T> values(n);
      for (uint64_t i = 0; i < n; ++i) {
        if constexpr (std::is_floating_point_v<T>) values[i] = T(i * 1.5 - 40);
        else if constexpr (std::is_signed_v<T>) values[i] = T(int(i * 1013) - 30000);
        else values[i] = T(i * 1013 + 3);
      }
      for (bool big : {false, true}) {
        std::vector<uint8_t> bytes(n * sizeof(T));
        for (uint64_t i = 0; i < n; ++i) {
          uint8_t b[sizeof(T)];
          std::memcpy(b, &values[i], sizeof(T));
          if (big) std::reverse(b, b + sizeof(T));
          std::memcpy(bytes.data() + i * sizeof(T), b, sizeof(T));
        }
        write_file(dir.path("in.raw"), bytes);
        ImportOptions o = raw_options(dims, type);
        o.big_endian = big;
        o.spacing = std::array<double, 3>{1, 2, 3};
        const ImportReport r = import_volume(dir.path("in.raw"), dir.path("out.vol"), o);
        EXPECT_EQ(r.format, ImportFormat::raw);
        const Volume v(dir.path("out.vol"));
        EXPECT_EQ(v.type(), type);
        EXPECT_EQ(v.dims(), dims);
        EXPECT_EQ(v.header().spacing, (std::array<double, 3>{1, 2, 3}));
        for (uint64_t i = 0; i < n; ++i)
          ASSERT_EQ(v.voxel(i % 3, (i / 3) % 4, i / 12), double(values[i])) << voxel_type_name(type) << " big=" << big;
        EXPECT_EQ(v.header().value_min, double(*std::min_element(values.begin(), values.end())));
        EXPECT_EQ(v.header().value_max, double(*std::max_element(values.begin(), values.end())));
      }
    });
  }
}

TEST(RawImport, SkipBytesSkipsAHeader) {
  ScratchDirectory dir;
  std::vector<uint8_t> bytes = {'H', 'D', 'R', '!', 0, 0, 0};
  for (int i = 0; i < 8; ++i) bytes.push_back(uint8_t(i * 30));
  write_file(dir.path("in.raw"), bytes);
  ImportOptions o = raw_options({2, 2, 2}, VoxelType::u8);
  o.skip_bytes = 7;
  import_volume(dir.path("in.raw"), dir.path("out.vol"), o);
  const Volume v(dir.path("out.vol"));
  for (int i = 0; i < 8; ++i) EXPECT_EQ(v.voxel(i & 1, (i >> 1) & 1, i >> 2), i * 30);
}

TEST(RawImport, SizeMismatchIsRefusedAndLeavesNothing) {
  ScratchDirectory in, out;
  write_file(in.path("in.raw"), std::vector<uint8_t>(1000, 1));
  struct Case {
    Dims dims;
    VoxelType type;
    uint64_t skip;
  };
  const Case cases[] = {
      {{10, 10, 11}, VoxelType::u8, 0},   // 1100 bytes wanted
      {{10, 10, 9}, VoxelType::u8, 0},    // 900: the file is longer than described
      {{10, 10, 10}, VoxelType::u16, 0},  // wrong type
      {{10, 10, 10}, VoxelType::u8, 1},   // skip makes it short
      {{10, 10, 9}, VoxelType::u8, 50},   // skip + data leaves 50 bytes over
      {{10, 10, 10}, VoxelType::u8, 5000},
  };
  for (const Case& c : cases) {
    ImportOptions o = raw_options(c.dims, c.type);
    o.skip_bytes = c.skip;
    try {
      import_volume(in.path("in.raw"), out.path("out.vol"), o);
      ADD_FAILURE() << c.dims[2] << " " << voxel_type_name(c.type) << " skip " << c.skip << " accepted";
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_EQ(m.rfind(in.path("in.raw") + ": ", 0), 0u) << m;
      EXPECT_NE(m.find("1000"), std::string::npos) << m;  // says how big the file is
    }
    EXPECT_TRUE(entries(out.root()).empty());
  }
  // The exact size is accepted.
  ImportOptions ok = raw_options({10, 10, 5}, VoxelType::u16);
  EXPECT_NO_THROW(import_volume(in.path("in.raw"), out.path("out.vol"), ok));
}

TEST(RawImport, MissingDimsOrTypeIsRefused) {
  ScratchDirectory dir;
  write_file(dir.path("in.raw"), std::vector<uint8_t>(8, 1));
  ImportOptions o;
  o.format = ImportFormat::raw;
  o.type = VoxelType::u8;
  try {
    import_volume(dir.path("in.raw"), dir.path("out.vol"), o);
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--dims"), std::string::npos) << e.what();
  }
  o.type.reset();
  o.dims = Dims{2, 2, 2};
  try {
    import_volume(dir.path("in.raw"), dir.path("out.vol"), o);
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--type"), std::string::npos) << e.what();
  }
  o.type = VoxelType::u8;
  o.dims = Dims{0, 2, 2};
  EXPECT_THROW(import_volume(dir.path("in.raw"), dir.path("out.vol"), o), Error);
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"in.raw"});
}

TEST(ImportDetection, ByMagicThenExtension) {
  ScratchDirectory dir;
  auto make = [&](const std::string& name, const std::string& text) {
    std::ofstream(dir.path(name), std::ios::binary) << text;
    return detect_import_format(dir.path(name));
  };
  EXPECT_EQ(make("a.anything", "NRRD0004\n"), ImportFormat::nrrd);
  EXPECT_EQ(make("a.nhdr", "garbage"), ImportFormat::nrrd);
  EXPECT_EQ(make("a.h5", "x"), ImportFormat::hdf5);
  EXPECT_EQ(make("h.bin", std::string("\x89HDF\r\n\x1a\n", 8)), ImportFormat::hdf5);
  EXPECT_EQ(make("a.vdb", "x"), ImportFormat::vdb);
  EXPECT_EQ(make("v.dat", "ObjectFileName: v.raw\n"), ImportFormat::voreen);
  EXPECT_EQ(make("l.dat", "xx\"\0\0\0"), ImportFormat::raw);  // like lobster.dat: dims bytes, no text header
  EXPECT_EQ(make("a.raw", "x"), ImportFormat::raw);
  EXPECT_THROW(detect_import_format(dir.path("missing.raw")), Error);
  EXPECT_EQ(parse_import_format("nhdr"), ImportFormat::nrrd);
  EXPECT_EQ(parse_import_format("dat"), ImportFormat::voreen);
  EXPECT_FALSE(parse_import_format("tiff").has_value());
}

TEST(RawImport, LobsterDatAsRaw) {
  MATRYOSHKA_REQUIRE_SHARED(path, "lobster_small/lobster.dat");
  ScratchDirectory dir;
  EXPECT_EQ(detect_import_format(path), ImportFormat::raw);
  ImportOptions o;
  o.dims = Dims{120, 120, 34};
  o.type = VoxelType::u8;
  o.brick_edge = 8;
  o.encoding = BrickEncoding::zstd;
  const ImportReport r = import_volume(path, dir.path("l.vol"), o);
  EXPECT_EQ(r.format, ImportFormat::raw);
  const Volume v(dir.path("l.vol"));
  EXPECT_EQ(v.dims(), (Dims{120, 120, 34}));
  EXPECT_EQ(v.header().value_min, 0);
  EXPECT_EQ(v.header().value_max, 255);
  // The voxels, x fastest, hash to the file's SHA-256 (computed with Python's hashlib; PROVENANCE
  // states none for this file).
  std::vector<uint8_t> bytes;
  bytes.reserve(489600);
  for (uint64_t z = 0; z < 34; ++z)
    for (uint64_t y = 0; y < 120; ++y)
      for (uint64_t x = 0; x < 120; ++x) bytes.push_back(read_voxel<uint8_t>(v, x, y, z));
  EXPECT_EQ(testing::sha256_hex(bytes.data(), bytes.size()),
            "ab3e5824e00fb0ac833b00601c8fe3b48e29c957433bb3599d11a46c8b0a0bba");
  EXPECT_EQ(bytes[0], 120);
  EXPECT_EQ(bytes[1], 120);
  EXPECT_EQ(bytes[2], 34);
}

}  // namespace matryoshka
