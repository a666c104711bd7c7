// NRRD import: the shared real datasets (dims, type, spacing, value range and the SHA-256 of the
// voxels read back, all from PROVENANCE.md), and small NRRDs made here for each header feature
// and each way a header or payload can be wrong.
#include <zlib.h>

#include <algorithm>
#include <cmath>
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

// The voxels of a volume, x fastest, assembled from its bricks.
std::vector<uint8_t> voxel_bytes(const Volume& v) {
  const uint64_t vs = voxel_size(v.type()), dx = v.dims()[0], dy = v.dims()[1];
  std::vector<uint8_t> out(v.voxel_count() * vs);
  for (uint64_t i = 0; i < v.grid().brick_count(); ++i) {
    const BrickView b = v.brick(i);
    for (uint64_t z = 0; z < b.extent[2]; ++z)
      for (uint64_t y = 0; y < b.extent[1]; ++y)
        std::memcpy(out.data() + (((b.origin[2] + z) * dy + b.origin[1] + y) * dx + b.origin[0]) * vs,
                    b.data + (z * b.extent[1] + y) * b.extent[0] * vs, b.extent[0] * vs);
  }
  return out;
}

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  return names;
}

void write_text(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }
void append_bytes(const std::string& path, const void* data, size_t n) {
  std::ofstream out(path, std::ios::binary | std::ios::app);
  out.write(static_cast<const char*>(data), std::streamsize(n));
}
void append_gzip(const std::string& path, const void* data, size_t n) {
  gzFile f = gzopen(path.c_str(), "ab");
  ASSERT_NE(f, nullptr);
  ASSERT_EQ(gzwrite(f, data, unsigned(n)), int(n));
  gzclose(f);
}

struct SharedCase {
  const char* header;
  Dims dims;
  VoxelType type;
  std::array<double, 3> spacing;
  double min, max;
  const char* sha256;  // of the raw voxels, x fastest (PROVENANCE.md)
};

void check_shared(const SharedCase& c, const std::string& input) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    ImportOptions o;
    o.encoding = encoding;
    o.brick_edge = encoding == BrickEncoding::raw ? 32 : 16;
    const std::string out = dir.path("out.vol");
    const ImportReport r = import_volume(input, out, o);
    EXPECT_EQ(r.format, ImportFormat::nrrd);
    EXPECT_EQ(r.dims, c.dims);
    const Volume v(out);
    EXPECT_EQ(v.dims(), c.dims);
    EXPECT_EQ(v.type(), c.type);
    EXPECT_EQ(v.header().spacing, c.spacing);
    EXPECT_EQ(v.header().origin, (std::array<double, 3>{0, 0, 0}));
    EXPECT_EQ(v.header().value_min, c.min);
    EXPECT_EQ(v.header().value_max, c.max);
    const auto bytes = voxel_bytes(v);
    EXPECT_EQ(testing::sha256_hex(bytes.data(), bytes.size()), c.sha256) << c.header;
  }
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"out.vol"});
}

}  // namespace

TEST(NrrdImport, AneurismGzip) {
  MATRYOSHKA_REQUIRE_SHARED(path, "aneurism/aneurism.nhdr");
  check_shared({"aneurism", {256, 256, 256}, VoxelType::u8, {1, 1, 1}, 0, 255,
                "2826a66db406f19bdd9e38cfe42a80b861fbce34a947c24ce511f07f1c160b83"},
               path);
}

TEST(NrrdImport, Bucky) {
  MATRYOSHKA_REQUIRE_SHARED(path, "bucky/Bucky_32x32x32_uint8.nhdr");
  check_shared({"bucky", {32, 32, 32}, VoxelType::u8, {1, 1, 1}, 0, 255,
                "8976ab31eb1944d2c9bbbe825935357cd25f65b48d3e13ba45427bf80418232d"},
               path);
}

TEST(NrrdImport, NeghipOddDims) {
  MATRYOSHKA_REQUIRE_SHARED(path, "neghip/vtk_neghip_66x66x66_uint8.nhdr");
  check_shared({"neghip", {66, 66, 66}, VoxelType::u8, {1, 1, 1}, 0, 255,
                "a8032bb45132a1a87a0ef5989c37f7946fa42846c6016af5dddbbdb6fd3ec4cc"},
               path);
}

TEST(NrrdImport, HeadsqSignedAnisotropic) {
  MATRYOSHKA_REQUIRE_SHARED(path, "headsq/vtk_headsq_64x64x93_int16.nhdr");
  check_shared({"headsq", {64, 64, 93}, VoxelType::i16, {3.2, 3.2, 1.5}, 0, 3926,
                "74011a3339b1a56ca85c8c6920a46c0f80bddcc660bd9f78512888e06c496ce3"},
               path);
}

TEST(NrrdImport, HydrogenFloat) {
  MATRYOSHKA_REQUIRE_SHARED(path, "hydrogen/vtk_hydrogen_orbital_64x64x64_float32.nhdr");
  check_shared({"hydrogen", {64, 64, 64}, VoxelType::f32, {1, 1, 1}, 0, 1,
                "789756a94c4e8b43d04f7f89455f568d2fdb8dcb2d2170b75e078edc1b56d0b2"},
               path);
}

TEST(NrrdImport, LobsterDetachedHeaderPointingAtDat) {
  MATRYOSHKA_REQUIRE_SHARED(path, "lobster_small/lobster_120x120x34_uint8.nhdr");
  // PROVENANCE.md gives no SHA-256 for lobster.dat; this one was computed with Python's hashlib
  // over the 489,600 file bytes (which PROVENANCE says are the voxels, x fastest, junk first 3 bytes
  // included), and is checked against the file itself below.
  const SharedCase c{"lobster", {120, 120, 34}, VoxelType::u8, {1, 1, 1}, 0, 255,
                     "ab3e5824e00fb0ac833b00601c8fe3b48e29c957433bb3599d11a46c8b0a0bba"};
  std::ifstream in(fs::path(path).parent_path() / "lobster.dat", std::ios::binary);
  const std::vector<uint8_t> raw(std::istreambuf_iterator<char>(in), {});
  ASSERT_EQ(raw.size(), 489600u);
  ASSERT_EQ(testing::sha256_hex(raw.data(), raw.size()), c.sha256);
  EXPECT_EQ(raw[0], 120);  // the dims-in-the-data quirk is imported as is
  EXPECT_EQ(raw[2], 34);
  check_shared(c, path);
}

// --- NRRDs made here --------------------------------------------------------------------------------
TEST(NrrdImport, AttachedRawAndGzipPayloads) {
  ScratchDirectory dir;
  std::vector<uint16_t> v(5 * 3 * 4);
  for (size_t i = 0; i < v.size(); ++i) v[i] = uint16_t(i * 1000 + 7);
  const std::string header_raw = "NRRD0004\n# a comment\ntype: unsigned short\ndimension: 3\nsizes: 5 3 4\n"
                                 "spacings: 0.5 2 3\nendian: little\nencoding: raw\nkey:=value\n\n";
  write_text(dir.path("a.nrrd"), header_raw);
  append_bytes(dir.path("a.nrrd"), v.data(), v.size() * 2);
  std::string header_gz = header_raw;
  header_gz.replace(header_gz.find("encoding: raw"), 13, "encoding: gzip");
  write_text(dir.path("g.nrrd"), header_gz);
  append_gzip(dir.path("g.nrrd"), v.data(), v.size() * 2);
  for (const char* name : {"a.nrrd", "g.nrrd"}) {
    import_volume(dir.path(name), dir.path("out.vol"), {});
    const Volume vol(dir.path("out.vol"));
    EXPECT_EQ(vol.dims(), (Dims{5, 3, 4}));
    EXPECT_EQ(vol.type(), VoxelType::u16);
    EXPECT_EQ(vol.header().spacing, (std::array<double, 3>{0.5, 2, 3}));
    EXPECT_EQ(voxel_bytes(vol), std::vector<uint8_t>(reinterpret_cast<uint8_t*>(v.data()),
                                                      reinterpret_cast<uint8_t*>(v.data() + v.size())))
        << name;
  }
}

TEST(NrrdImport, BigEndianSkipsSpaceDirectionsAndOrigin) {
  ScratchDirectory dir;
  const float values[8] = {1.5f, -2.0f, 3.25f, 0.0f, 1e-3f, 7.0f, -8.5f, 100.0f};
  std::vector<uint8_t> payload = {'j', 'u', 'n', 'k'};  // byte skip: 4
  for (float f : values) {
    uint8_t b[4];
    std::memcpy(b, &f, 4);
    for (int k = 3; k >= 0; --k) payload.push_back(b[k]);  // big-endian
  }
  std::ofstream(dir.path("data.bin"), std::ios::binary).write(reinterpret_cast<const char*>(payload.data()), payload.size());
  write_text(dir.path("d.nhdr"),
             "NRRD0005\ntype: float\ndimension: 3\nsizes: 2 2 2\nspace: right-anterior-superior\n"
             "space directions: (0,0,3) (0,4,0) (0.6,0.8,0)\nspace origin: (10,-20,30.5)\n"
             "endian: big\nencoding: raw\nbyte skip: 4\ndata file: data.bin\n");
  import_volume(dir.path("d.nhdr"), dir.path("out.vol"), {});
  const Volume v(dir.path("out.vol"));
  EXPECT_EQ(v.type(), VoxelType::f32);
  EXPECT_EQ(v.header().spacing, (std::array<double, 3>{3, 4, 1}));  // lengths of the direction vectors
  EXPECT_EQ(v.header().origin, (std::array<double, 3>{10, -20, 30.5}));
  for (int i = 0; i < 8; ++i) EXPECT_EQ(v.voxel(i & 1, (i >> 1) & 1, i >> 2), double(values[i])) << i;
  EXPECT_EQ(v.header().value_min, -8.5);
  EXPECT_EQ(v.header().value_max, 100);

  // byte skip -1: the data are the last bytes of the file; line skip skips text lines.
  std::vector<uint8_t> tail = {'h', 'e', 'a', 'd', 'e', 'r', '\n', 'x', '\n'};
  for (uint8_t i = 0; i < 8; ++i) tail.push_back(uint8_t(200 + i));
  std::ofstream(dir.path("tail.bin"), std::ios::binary).write(reinterpret_cast<const char*>(tail.data()), tail.size());
  write_text(dir.path("t1.nhdr"), "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nbyte skip: -1\ndata file: tail.bin\n");
  write_text(dir.path("t2.nhdr"), "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nline skip: 2\ndata file: tail.bin\n");
  for (const char* name : {"t1.nhdr", "t2.nhdr"}) {
    import_volume(dir.path(name), dir.path("out.vol"), {});
    const Volume t(dir.path("out.vol"));
    for (int i = 0; i < 8; ++i) EXPECT_EQ(t.voxel(i & 1, (i >> 1) & 1, i >> 2), 200 + i) << name;
  }
}

TEST(NrrdImport, SpacingOptionOverridesTheHeader) {
  ScratchDirectory dir;
  const uint8_t v[8] = {0, 1, 2, 3, 4, 5, 6, 7};
  write_text(dir.path("a.nrrd"), "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nspacings: 1 1 1\nencoding: raw\n\n");
  append_bytes(dir.path("a.nrrd"), v, 8);
  ImportOptions o;
  o.spacing = std::array<double, 3>{0.25, 0.5, 4};
  import_volume(dir.path("a.nrrd"), dir.path("out.vol"), o);
  EXPECT_EQ(Volume(dir.path("out.vol")).header().spacing, (std::array<double, 3>{0.25, 0.5, 4}));
}

TEST(NrrdImport, BadHeadersAndPayloadsAreRefusedAndLeaveNothing) {
  struct Case {
    const char* header;  // "%" is replaced by the payload as attached data
    const char* message;
  };
  const Case cases[] = {
      {"NRRX0004\ntype: uint8\n", "magic"},
      {"NRRD0004\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n%", "'type'"},
      {"NRRD0004\ntype: uint8\nsizes: 2 2 2\nencoding: raw\n\n%", "'dimension'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nencoding: raw\n\n%", "'sizes'"},
      {"NRRD0004\ntype: int32\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n%", "field 'type'"},
      {"NRRD0004\ntype: uint8\ndimension: 4\nsizes: 1 2 2 2\nencoding: raw\n\n%", "field 'dimension'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 0 2\nencoding: raw\n\n%", "field 'sizes'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2.5 2\nencoding: raw\n\n%", "field 'sizes'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 two 2\nencoding: raw\n\n%", "field 'sizes'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nspacings: 1 0 1\nencoding: raw\n\n%", "field 'spacings'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nspacings: 1 1\nencoding: raw\n\n%", "field 'spacings'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n\n%", "field 'encoding'"},
      {"NRRD0004\ntype: uint16\ndimension: 3\nsizes: 2 2 2\nendian: middle\nencoding: raw\n\n%", "field 'endian'"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: LIST\nslice0\n", "multi-file"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: missing.raw\n", "missing.raw"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 3\nencoding: raw\n\n%", "bytes"},  // payload too short
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n", "blank line"},
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 3\nencoding: gzip\n\n#", "gzip"},      // gzip too short
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\n\n%", "gzip"},      // not gzip at all
      {"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 1\nencoding: gzip\n\n#", "longer"},    // 8 bytes for 4 voxels
  };
  const uint8_t payload[8] = {1, 2, 3, 4, 5, 6, 7, 8};
  for (const Case& c : cases) {
    ScratchDirectory in, out;
    const std::string input = in.path("bad.nrrd");
    std::string header = c.header;
    const auto mark = header.find_first_of("%#");
    const char kind = mark == std::string::npos ? 0 : header[mark];
    if (mark != std::string::npos) header.erase(mark);
    write_text(input, header);
    if (kind == '%') append_bytes(input, payload, 8);
    if (kind == '#') append_gzip(input, payload, 8);
    try {
      import_volume(input, out.path("out.vol"), {});
      ADD_FAILURE() << "accepted: " << c.header;
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(c.message), std::string::npos) << m;
      EXPECT_NE(m.find(in.root().string()), std::string::npos) << "no file named: " << m;
      EXPECT_EQ(m.find('\n'), std::string::npos) << m;
    }
    EXPECT_TRUE(entries(out.root()).empty()) << c.header;
  }
}

TEST(NrrdImport, TruncatedAndCorruptGzipAreRefusedAndLeaveNothing) {
  ScratchDirectory in;
  std::vector<uint8_t> v(40 * 30 * 20);
  uint32_t s = 1;
  for (auto& x : v) x = uint8_t((s = s * 1103515245u + 12345u) >> 24);  // incompressible
  write_text(in.path("v.nhdr"), "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 40 30 20\nencoding: gzip\ndata file: v.raw.gz\n");
  write_text(in.path("v.raw.gz"), "");
  append_gzip(in.path("v.raw.gz"), v.data(), v.size());
  std::ifstream f(in.path("v.raw.gz"), std::ios::binary);
  const std::vector<uint8_t> gz(std::istreambuf_iterator<char>(f), {});
  {
    ScratchDirectory out;
    import_volume(in.path("v.nhdr"), out.path("ok.vol"), {});
    EXPECT_EQ(voxel_bytes(Volume(out.path("ok.vol"))), v);
  }
  for (size_t cut : {size_t(0), size_t(5), size_t(10), gz.size() / 3, gz.size() / 2, gz.size() - 9, gz.size() - 1}) {
    std::ofstream(in.path("v.raw.gz"), std::ios::binary | std::ios::trunc)
        .write(reinterpret_cast<const char*>(gz.data()), std::streamsize(cut));
    ScratchDirectory out;
    try {
      import_volume(in.path("v.nhdr"), out.path("out.vol"), {});
      // Even a cut in the 8-byte trailer (CRC-32 + length) after the last voxel must be noticed.
      ADD_FAILURE() << "accepted a gzip stream cut at " << cut << " of " << gz.size();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("v.raw.gz"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("gzip"), std::string::npos) << e.what();
    }
    EXPECT_TRUE(entries(out.root()).empty()) << cut;
  }
  // Corruption inside the deflate data, and in the CRC-32 trailer alone (the voxels decode fine;
  // only the checksum says they are wrong).
  for (size_t at : {size_t(100), size_t(5000), gz.size() / 2, gz.size() - 8, gz.size() - 5}) {
    auto corrupt = gz;
    corrupt[at] ^= 0x20;
    std::ofstream(in.path("v.raw.gz"), std::ios::binary | std::ios::trunc)
        .write(reinterpret_cast<const char*>(corrupt.data()), std::streamsize(corrupt.size()));
    ScratchDirectory out;
    try {
      import_volume(in.path("v.nhdr"), out.path("out.vol"), {});
      ADD_FAILURE() << "accepted gzip data corrupted at byte " << at << " of " << gz.size();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("v.raw.gz: gzip"), std::string::npos) << e.what();
    }
    EXPECT_TRUE(entries(out.root()).empty());
  }
}

}  // namespace matryoshka
