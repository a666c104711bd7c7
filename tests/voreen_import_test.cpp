// Voreen .dat import: the shared Nucleon, every Format the importer knows, and bad headers.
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

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  return names;
}

}  // namespace

TEST(VoreenImport, Nucleon) {
  MATRYOSHKA_REQUIRE_SHARED(path, "nucleon/nucleon.dat");
  ScratchDirectory dir;
  EXPECT_EQ(detect_import_format(path), ImportFormat::voreen);
  const ImportReport r = import_volume(path, dir.path("n.vol"), {});
  EXPECT_EQ(r.format, ImportFormat::voreen);
  const Volume v(dir.path("n.vol"));
  EXPECT_EQ(v.dims(), (Dims{41, 41, 41}));
  EXPECT_EQ(v.type(), VoxelType::u8);
  EXPECT_EQ(v.header().spacing, (std::array<double, 3>{1, 1, 1}));
  EXPECT_EQ(v.header().value_min, 0);    // PROVENANCE: values 0..249
  EXPECT_EQ(v.header().value_max, 249);
  std::vector<uint8_t> bytes;
  for (uint64_t z = 0; z < 41; ++z)
    for (uint64_t y = 0; y < 41; ++y)
      for (uint64_t x = 0; x < 41; ++x) bytes.push_back(read_voxel<uint8_t>(v, x, y, z));
  // PROVENANCE.md gives the MD5 (ea067b38...); this SHA-256 of the same 68,921 bytes was computed with
  // Python's hashlib, whose MD5 of the file matched PROVENANCE's.
  EXPECT_EQ(testing::sha256_hex(bytes.data(), bytes.size()),
            "6fe2992a994f6150d7300c3c5a143ba9e8aa4bb9f38c77ce0d9b512ebd286c60");
}

TEST(VoreenImport, FormatsSliceThicknessAndRelativeObjectFile) {
  ScratchDirectory dir;
  fs::create_directories(dir.root() / "sub");
  struct Case {
    const char* format;
    VoxelType type;
  };
  for (const Case c : {Case{"UCHAR", VoxelType::u8}, Case{"USHORT", VoxelType::u16}, Case{"USHORT_12", VoxelType::u16},
                       Case{"SHORT", VoxelType::i16}, Case{"FLOAT", VoxelType::f32}, Case{"DOUBLE", VoxelType::f64}}) {
    const uint32_t vs = voxel_size(c.type);
    std::vector<uint8_t> raw(3 * 2 * 4 * vs);
    dispatch_voxel_type(c.type, [&](auto tag) {
      using T = decltype(tag);
      for (int i = 0; i < 24; ++i) {
        const T v = T(i * 5 + 1);
        std::memcpy(raw.data() + i * vs, &v, vs);
      }
      return 0;
    });
    std::ofstream(dir.path("sub/data.raw"), std::ios::binary).write(reinterpret_cast<const char*>(raw.data()), raw.size());
    std::ofstream(dir.path("sub/v.dat")) << "ObjectFileName:\tdata.raw\r\nResolution: 3 2 4\r\nSliceThickness: 0.5 0.5 2.5\r\n"
                                         << "Format:  " << c.format << "\r\nObjectModel: I\r\n";
    import_volume(dir.path("sub/v.dat"), dir.path("out.vol"), {});
    const Volume v(dir.path("out.vol"));
    EXPECT_EQ(v.type(), c.type) << c.format;
    EXPECT_EQ(v.dims(), (Dims{3, 2, 4}));
    EXPECT_EQ(v.header().spacing, (std::array<double, 3>{0.5, 0.5, 2.5}));
    for (int i = 0; i < 24; ++i) EXPECT_EQ(v.voxel(i % 3, (i / 3) % 2, i / 6), i * 5 + 1) << c.format;
  }
}

TEST(VoreenImport, BadHeadersAreRefusedAndLeaveNothing) {
  struct Case {
    const char* dat;
    const char* message;
  };
  const Case cases[] = {
      {"ObjectFileName: d.raw\nFormat: UCHAR\n", "'Resolution'"},
      {"ObjectFileName: d.raw\nResolution: 2 2\nFormat: UCHAR\n", "field 'Resolution'"},
      {"ObjectFileName: d.raw\nResolution: 2 0 2\nFormat: UCHAR\n", "field 'Resolution'"},
      {"ObjectFileName: d.raw\nResolution: 2 -2 2\nFormat: UCHAR\n", "field 'Resolution'"},
      {"ObjectFileName: d.raw\nResolution: 2 2 2\n", "'Format'"},
      {"ObjectFileName: d.raw\nResolution: 2 2 2\nFormat: INT\n", "field 'Format'"},
      {"ObjectFileName: d.raw\nResolution: 2 2 2\nSliceThickness: 1 -1 1\nFormat: UCHAR\n", "field 'SliceThickness'"},
      {"Resolution: 2 2 2\nFormat: UCHAR\n", "'ObjectFileName'"},
      {"ObjectFileName: missing.raw\nResolution: 2 2 2\nFormat: UCHAR\n", "missing.raw"},
      {"ObjectFileName: d.raw\nResolution: 2 2 3\nFormat: UCHAR\n", "bytes"},  // d.raw holds 8 bytes
  };
  for (const Case& c : cases) {
    ScratchDirectory in, out;
    std::ofstream(in.path("d.raw"), std::ios::binary) << "12345678";
    std::ofstream(in.path("v.dat")) << c.dat;
    try {
      import_volume(in.path("v.dat"), out.path("out.vol"), {});
      ADD_FAILURE() << "accepted: " << c.dat;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(c.message), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(in.root().string()), std::string::npos) << e.what();
    }
    EXPECT_TRUE(entries(out.root()).empty());
  }
}

}  // namespace matryoshka
