// The volume reader against the spec: a file assembled byte by byte from formats/volume.md, and
// files corrupted in every header byte, every brick-table field, every brick byte, and truncated
// at every offset. Each must be refused with a one-line FormatError naming the file and the field.
#include <fcntl.h>
#include <unistd.h>
#include <zstd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <algorithm>
#include <string>
#include <vector>

#include "core/error.h"
#include "test_support.h"
#include "volume/brick_accessor.h"
#include "volume/volume.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
using testing::reference_crc32;

void put(std::vector<uint8_t>& b, size_t at, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) b[at + i] = uint8_t(v >> (8 * i));
}
void put_double(std::vector<uint8_t>& b, size_t at, double d) {
  uint64_t bits;
  std::memcpy(&bits, &d, 8);
  put(b, at, bits, 8);
}
uint64_t get(const std::vector<uint8_t>& b, size_t at, int bytes) {
  uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | b[at + i];
  return v;
}
std::vector<uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& path, const std::vector<uint8_t>& b) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), std::streamsize(b.size()));
}
// Recomputes the brick table CRC (into the header) and then the header CRC, as a writer would.
void reseal(std::vector<uint8_t>& file) {
  const uint64_t table = get(file, 128, 8), table_bytes = get(file, 136, 8);
  put(file, 144, reference_crc32(file.data() + table, table_bytes), 4);
  put(file, 252, reference_crc32(file.data(), 252), 4);
}

// Changes single bytes of a file in place (no truncation, so a long run of edits stays cheap).
class ByteEditor {
 public:
  explicit ByteEditor(const std::string& path) : fd_(::open(path.c_str(), O_WRONLY)) { EXPECT_GE(fd_, 0) << path; }
  ~ByteEditor() { ::close(fd_); }
  void set(uint64_t offset, uint8_t value) { EXPECT_EQ(::pwrite(fd_, &value, 1, off_t(offset)), 1); }

 private:
  int fd_;
};

// Opens the volume (and, when `brick` >= 0, reads that brick); returns the error message or "".
std::string open_error(const std::string& path, int64_t brick = -1) {
  try {
    Volume v(path);
    if (brick >= 0) v.brick(uint64_t(brick));
    else v.verify_all();
  } catch (const FormatError& e) {
    return e.what();
  } catch (const Error& e) {
    return std::string("(Error) ") + e.what();
  } catch (const std::exception& e) {
    return std::string("UNEXPECTED EXCEPTION ") + e.what();
  }
  return "";
}
std::string field_of(const std::string& message) {
  const auto a = message.find("field '");
  if (a == std::string::npos) return "";
  const auto b = message.find('\'', a + 7);
  return message.substr(a + 7, b - a - 7);
}

// A small volume written by the library: 5 x 4 x 3 u16, edge 2 -> 2 x 2 x 1 bricks.
constexpr Dims kSmallDims{5, 4, 3};
std::vector<uint16_t> small_voxels() {
  std::vector<uint16_t> v(5 * 4 * 3);
  for (size_t i = 0; i < v.size(); ++i) v[i] = uint16_t(40000 - 977 * i);
  return v;
}
std::string write_small(const ScratchDirectory& dir, const std::string& name, BrickEncoding encoding) {
  VolumeDescription d;
  d.dims = kSmallDims;
  d.type = VoxelType::u16;
  d.brick_edge = 2;
  d.encoding = encoding;
  const auto voxels = small_voxels();
  const std::string path = dir.path(name);
  write_volume(path, d, voxels.data());
  return path;
}

}  // namespace

// --- the spec, byte by byte -------------------------------------------------------------------------
// A 4 x 2 x 2 u16 volume, brick edge 2: 2 x 1 x 1 bricks. Brick 0 stores x = 0..2 (3 x 2 x 2 voxels,
// raw, at 4096), brick 1 stores x = 2..3 (2 x 2 x 2 voxels, one zstd frame, at 256). The table
// (2 x 48 bytes) follows brick 0 at the next 64-byte boundary, 4160; the file ends at 4256.
TEST(VolumeSpec, HandBuiltFileIsAcceptedAndReadAsSpecified) {
  ScratchDirectory dir;
  auto value = [](uint64_t x, uint64_t y, uint64_t z) { return uint16_t(1000 + x + 10 * y + 100 * z); };
  std::vector<uint8_t> file(4256, 0);
  // Brick 0 raw: voxels x 0..2, y 0..1, z 0..1, x fastest.
  std::vector<uint8_t> brick0;
  for (int z = 0; z < 2; ++z)
    for (int y = 0; y < 2; ++y)
      for (int x = 0; x < 3; ++x) brick0.push_back(uint8_t(value(x, y, z))), brick0.push_back(uint8_t(value(x, y, z) >> 8));
  ASSERT_EQ(brick0.size(), 24u);
  std::memcpy(file.data() + 4096, brick0.data(), brick0.size());
  // Brick 1 zstd: voxels x 2..3.
  std::vector<uint8_t> brick1_raw;
  for (int z = 0; z < 2; ++z)
    for (int y = 0; y < 2; ++y)
      for (int x = 2; x < 4; ++x)
        brick1_raw.push_back(uint8_t(value(x, y, z))), brick1_raw.push_back(uint8_t(value(x, y, z) >> 8));
  std::vector<uint8_t> brick1(ZSTD_compressBound(brick1_raw.size()));
  const size_t z1 = ZSTD_compress(brick1.data(), brick1.size(), brick1_raw.data(), brick1_raw.size(), 19);
  ASSERT_FALSE(ZSTD_isError(z1));
  ASSERT_LT(z1, 4096u - 256u);
  std::memcpy(file.data() + 256, brick1.data(), z1);
  // Brick table at 4160.
  auto entry = [&](size_t i, uint64_t offset, uint64_t stored, double mn, double mx, uint32_t encoding,
                   const uint8_t* bytes) {
    const size_t at = 4160 + 48 * i;
    put(file, at + 0, offset, 8);
    put(file, at + 8, stored, 8);
    put_double(file, at + 16, mn);
    put_double(file, at + 24, mx);
    put(file, at + 32, encoding, 4);
    put(file, at + 36, reference_crc32(bytes, stored), 4);
  };
  entry(0, 4096, 24, 1000, 1112, 0, brick0.data());   // min (0,0,0), max (2,1,1) incl. the apron x = 2
  entry(1, 256, z1, 1002, 1113, 1, brick1.data());    // min (2,0,0), max (3,1,1)
  // Header.
  std::memcpy(file.data(), "MATRYVOL", 8);
  put(file, 8, 1, 2);      // version_major
  put(file, 10, 0, 2);     // version_minor
  put(file, 12, 256, 4);   // header_size
  put(file, 16, 2, 4);     // voxel_type u16
  put(file, 20, 2, 4);     // brick_edge
  put(file, 24, 4, 8), put(file, 32, 2, 8), put(file, 40, 2, 8);
  put_double(file, 48, 0.5), put_double(file, 56, 1.0), put_double(file, 64, 2.0);
  put_double(file, 72, 1.0), put_double(file, 80, -2.0), put_double(file, 88, 3.0);
  put_double(file, 96, 1000);     // min
  put_double(file, 104, 1113);    // max
  put_double(file, 112, 1056.5);  // mean = 1000 + 1.5 + 10 * 0.5 + 100 * 0.5
  put(file, 120, 2, 8);           // brick_count
  put(file, 128, 4160, 8);        // brick_table_offset
  put(file, 136, 96, 8);          // brick_table_bytes
  put(file, 148, 0, 4);           // flags
  put_double(file, 152, 1.0);     // quantization_scale
  put_double(file, 160, 0.0);     // quantization_offset
  put(file, 168, 4256, 8);        // file_size
  reseal(file);                   // brick_table_crc (144) and header_crc (252)
  const std::string path = dir.path("spec.vol");
  write_bytes(path, file);

  const Volume v(path);
  const VolumeHeader& h = v.header();
  EXPECT_EQ(v.type(), VoxelType::u16);
  EXPECT_EQ(v.dims(), (Dims{4, 2, 2}));
  EXPECT_EQ(h.brick_edge, 2u);
  EXPECT_EQ(h.spacing, (std::array<double, 3>{0.5, 1.0, 2.0}));
  EXPECT_EQ(h.origin, (std::array<double, 3>{1.0, -2.0, 3.0}));
  EXPECT_EQ(h.value_min, 1000);
  EXPECT_EQ(h.value_max, 1113);
  EXPECT_EQ(h.value_mean, 1056.5);
  EXPECT_EQ(h.brick_count, 2u);
  EXPECT_EQ(v.grid().counts, (Dims{2, 1, 1}));
  for (uint64_t z = 0; z < 2; ++z)
    for (uint64_t y = 0; y < 2; ++y)
      for (uint64_t x = 0; x < 4; ++x) {
        EXPECT_EQ(v.voxel(x, y, z), double(value(x, y, z))) << x << y << z;
        EXPECT_EQ(read_voxel<uint16_t>(v, x, y, z), value(x, y, z));
      }
  const BrickView b0 = v.brick(0);
  EXPECT_EQ(b0.data, v.file().data() + 4096);  // raw bricks are served in place from the mapping
  EXPECT_EQ(b0.extent, (std::array<uint32_t, 3>{3, 2, 2}));
  EXPECT_EQ(std::memcmp(b0.data, brick0.data(), 24), 0);
  const BrickView b1 = v.brick(1);
  EXPECT_EQ(b1.extent, (std::array<uint32_t, 3>{2, 2, 2}));
  EXPECT_EQ(b1.origin, (std::array<uint64_t, 3>{2, 0, 0}));
  EXPECT_EQ(std::memcmp(b1.data, brick1_raw.data(), 16), 0);
  EXPECT_EQ(v.brick_entry(1).encoding, BrickEncoding::zstd);
  EXPECT_EQ(v.brick_entry(1).value_max, 1113);
  EXPECT_NO_THROW(v.verify_all());

  // The library's encoder produces exactly the header we built by hand.
  uint8_t reencoded[kVolumeHeaderSize];
  encode_volume_header(h, reencoded);
  EXPECT_EQ(std::memcmp(reencoded, file.data(), kVolumeHeaderSize), 0);
}

TEST(VolumeSpec, HandBuiltSingleVoxelQuantizedFile) {
  // 1 x 1 x 1 f64: one brick of one voxel at 4096, table at 4160, file 4208; quantised flag set.
  ScratchDirectory dir;
  std::vector<uint8_t> file(4208, 0);
  put_double(file, 4096, -42.25);
  put(file, 4160, 4096, 8);
  put(file, 4168, 8, 8);
  put_double(file, 4176, -42.25);
  put_double(file, 4184, -42.25);
  put(file, 4192, 0, 4);
  put(file, 4196, reference_crc32(file.data() + 4096, 8), 4);
  std::memcpy(file.data(), "MATRYVOL", 8);
  put(file, 8, 1, 2);
  put(file, 12, 256, 4);
  put(file, 16, 5, 4);
  put(file, 20, 256, 4);
  for (int a = 0; a < 3; ++a) put(file, 24 + 8 * a, 1, 8), put_double(file, 48 + 8 * a, 1.0);
  put_double(file, 96, -42.25), put_double(file, 104, -42.25), put_double(file, 112, -42.25);
  put(file, 120, 1, 8);
  put(file, 128, 4160, 8);
  put(file, 136, 48, 8);
  put(file, 148, 1, 4);
  put_double(file, 152, 0.125);
  put_double(file, 160, 7.0);
  put(file, 168, 4208, 8);
  reseal(file);
  const std::string path = dir.path("one.vol");
  write_bytes(path, file);
  const Volume v(path);
  EXPECT_EQ(v.type(), VoxelType::f64);
  EXPECT_EQ(v.voxel_count(), 1u);
  EXPECT_EQ(v.cell_count(), 0u);
  EXPECT_EQ(v.voxel(0, 0, 0), -42.25);
  EXPECT_EQ(v.header().flags, kFlagQuantized);
  EXPECT_EQ(v.header().quantization_scale, 0.125);
  EXPECT_EQ(v.header().quantization_offset, 7.0);
  EXPECT_THROW(v.voxel(1, 0, 0), Error);
}

TEST(VolumeSpec, WriterOutputFollowsTheLayoutRules) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, encoding == BrickEncoding::raw ? "r.vol" : "z.vol", encoding);
    const auto file = read_bytes(path);
    EXPECT_EQ(get(file, 168, 8), file.size());
    const uint64_t table = get(file, 128, 8);
    EXPECT_EQ(table % 64, 0u);
    EXPECT_EQ(table + get(file, 136, 8), file.size());  // the writer puts the table last
    for (size_t i = 256; i < 4096; ++i) ASSERT_EQ(file[i], 0) << "header padding byte " << i;
    for (uint64_t i = 0; i < 4; ++i) {
      const uint64_t at = table + 48 * i;
      const uint64_t offset = get(file, at, 8), stored = get(file, at + 8, 8);
      EXPECT_GE(offset, 4096u);
      EXPECT_EQ(offset % (encoding == BrickEncoding::raw ? 4096 : 64), 0u);
      EXPECT_EQ(get(file, at + 32, 4), uint64_t(encoding));
      EXPECT_EQ(get(file, at + 36, 4), reference_crc32(file.data() + offset, stored));
      if (encoding == BrickEncoding::zstd) {
        // One frame whose content is the brick.
        EXPECT_EQ(ZSTD_findFrameCompressedSize(file.data() + offset, stored), stored);
      }
    }
  }
}

// --- corruption -------------------------------------------------------------------------------------
TEST(VolumeCorruption, EveryHeaderByteFlippedIsRefusedNamingFileAndField) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    const auto good = read_bytes(path);
    ASSERT_EQ(open_error(path), "");
    ByteEditor editor(path);
    for (uint64_t i = 0; i < 256; ++i) {
      editor.set(i, good[i] ^ 0x5A);
      const std::string message = open_error(path);
      const char* expected = i < 8 ? "magic" : i < 10 ? "version_major" : (i >= 12 && i < 16) ? "header_size" : "header_crc";
      ASSERT_EQ(field_of(message), expected) << "byte " << i << ": " << message;
      ASSERT_EQ(message.rfind(path + ": field '", 0), 0u) << message;
      ASSERT_EQ(message.find('\n'), std::string::npos);
      editor.set(i, good[i]);
    }
    EXPECT_EQ(open_error(path), "");
  }
}

TEST(VolumeCorruption, EveryBrickTableByteFlippedFailsTheTableCrc) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    const auto good = read_bytes(path);
    const uint64_t table = get(good, 128, 8);
    ByteEditor editor(path);
    for (uint64_t i = table; i < good.size(); ++i) {
      editor.set(i, good[i] ^ 0x01);
      const std::string message = open_error(path);
      ASSERT_EQ(field_of(message), "brick_table_crc") << "byte " << i << ": " << message;
      ASSERT_NE(message.find(path), std::string::npos);
      editor.set(i, good[i]);
    }
  }
}

TEST(VolumeCorruption, EachBrickEntryFieldIsValidatedEvenWithValidChecksums) {
  ScratchDirectory dir;
  struct Case {
    const char* field;  // after "brick[i]."
    BrickEncoding encoding;
    void (*mutate)(std::vector<uint8_t>& file, size_t entry);
  };
  const Case cases[] = {
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e, 0, 8); }},
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e, 255, 8); }},
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e, f.size(), 8); }},
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e, ~0ull, 8); }},
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e, get(f, e, 8) + 64, 8); }},
      {"offset", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, ~0ull, 8); }},
      {"offset", BrickEncoding::zstd, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, f.size(), 8); }},
      {"stored_bytes", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, get(f, e + 8, 8) + 1, 8); }},
      {"stored_bytes", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, get(f, e + 8, 8) - 2, 8); }},
      {"stored_bytes", BrickEncoding::zstd, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, 0, 8); }},
      {"stored_bytes", BrickEncoding::zstd, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 8, 118, 8); }},  // > ZSTD_compressBound(54) = 117, inside the file
      {"value_min", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put_double(f, e + 16, 1e9); }},
      {"value_min", BrickEncoding::zstd,
       [](std::vector<uint8_t>& f, size_t e) { put_double(f, e + 24, std::numeric_limits<double>::quiet_NaN()); }},
      {"encoding", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 32, 2, 4); }},
      {"encoding", BrickEncoding::zstd, [](std::vector<uint8_t>& f, size_t e) { put(f, e + 32, 0xFFFFFFFFu, 4); }},
      {"reserved", BrickEncoding::raw, [](std::vector<uint8_t>& f, size_t e) { f[e + 40] = 1; }},
      {"reserved", BrickEncoding::zstd, [](std::vector<uint8_t>& f, size_t e) { f[e + 47] = 0x80; }},
  };
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    const auto good = read_bytes(path);
    const uint64_t table = get(good, 128, 8);
    for (const Case& c : cases) {
      if (c.encoding != encoding) continue;
      for (size_t i = 0; i < 4; ++i) {
        auto bad = good;
        c.mutate(bad, table + 48 * i);
        reseal(bad);
        write_bytes(path, bad);
        const std::string message = open_error(path);
        const std::string expected = "brick[" + std::to_string(i) + "]." + c.field;
        EXPECT_EQ(field_of(message), expected) << message;
        EXPECT_EQ(message.rfind(path + ": ", 0), 0u) << message;
      }
    }
  }
}

TEST(VolumeCorruption, WrongBrickCrcIsFoundOnFirstAccessNotAtOpen) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    auto file = read_bytes(path);
    const uint64_t table = get(file, 128, 8);
    put(file, table + 48 * 2 + 36, get(file, table + 48 * 2 + 36, 4) ^ 1, 4);
    reseal(file);
    write_bytes(path, file);
    const Volume v(path);  // opening checks header and table only
    EXPECT_NO_THROW(v.brick(0));
    EXPECT_NO_THROW(v.brick(1));
    EXPECT_NO_THROW(v.brick(3));
    for (int attempt = 0; attempt < 2; ++attempt) {  // a failed brick stays unverified
      try {
        v.brick(2);
        ADD_FAILURE() << "corrupt brick served";
      } catch (const FormatError& e) {
        EXPECT_EQ(field_of(e.what()), "brick[2].crc") << e.what();
        EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
      }
    }
    EXPECT_THROW(v.verify_all(), FormatError);
  }
}

TEST(VolumeCorruption, EveryBrickDataByteFlippedIsCaughtOnAccess) {
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    const auto good = read_bytes(path);
    const uint64_t table = get(good, 128, 8);
    ByteEditor editor(path);
    for (uint64_t i = 0; i < 4; ++i) {
      const uint64_t offset = get(good, table + 48 * i, 8), stored = get(good, table + 48 * i + 8, 8);
      for (uint64_t at = offset; at < offset + stored; ++at) {
        editor.set(at, good[at] ^ 0x10);
        EXPECT_EQ(field_of(open_error(path, -1)), "brick[" + std::to_string(i) + "].crc");  // verify_all
        const std::string message = open_error(path, int64_t(i));
        ASSERT_EQ(field_of(message), "brick[" + std::to_string(i) + "].crc") << message;
        ASSERT_NE(message.find(path), std::string::npos);
        editor.set(at, good[at]);
      }
    }
    EXPECT_EQ(open_error(path), "");
  }
}

TEST(VolumeCorruption, ZstdFrameThatDoesNotDecodeToTheBrickIsRefused) {
  ScratchDirectory dir;
  const std::string path = write_small(dir, "v.vol", BrickEncoding::zstd);
  const auto good = read_bytes(path);
  const uint64_t table = get(good, 128, 8);
  const uint64_t offset = get(good, table, 8), stored = get(good, table + 8, 8);
  // (a) garbage with a matching CRC; (b) a valid frame of the wrong size; (c) a frame cut short.
  std::vector<std::vector<uint8_t>> payloads;
  payloads.push_back(std::vector<uint8_t>(stored, 0xEE));
  {
    std::vector<uint8_t> raw(10, 7), frame(ZSTD_compressBound(10));
    frame.resize(ZSTD_compress(frame.data(), frame.size(), raw.data(), raw.size(), 1));
    payloads.push_back(frame);
  }
  payloads.push_back(std::vector<uint8_t>(good.begin() + offset, good.begin() + offset + stored - 1));
  for (const auto& payload : payloads) {
    ASSERT_LE(payload.size(), stored);
    auto bad = good;
    std::copy(payload.begin(), payload.end(), bad.begin() + offset);
    put(bad, table + 8, payload.size(), 8);
    put(bad, table + 36, reference_crc32(payload.data(), payload.size()), 4);
    reseal(bad);
    write_bytes(path, bad);
    const std::string message = open_error(path, 0);
    EXPECT_EQ(field_of(message), "brick[0] zstd frame") << message;
    EXPECT_EQ(message.rfind(path + ": ", 0), 0u) << message;
  }
}

TEST(VolumeCorruption, TruncationAtEveryOffsetIsRefused) {
  // Every offset of the zstd file (4.5 KB); for the raw file (16 KB, bricks page-aligned) every
  // offset below 1024, every 7th after that, and the bytes around each brick and the table.
  ScratchDirectory dir;
  for (BrickEncoding encoding : {BrickEncoding::zstd, BrickEncoding::raw}) {
    const std::string path = write_small(dir, "v.vol", encoding);
    const auto good = read_bytes(path);
    const uint64_t size = good.size(), table = get(good, 128, 8);
    std::vector<uint64_t> boundaries = {table, size};
    for (uint64_t i = 0; i < 4; ++i) {
      boundaries.push_back(get(good, table + 48 * i, 8));
      boundaries.push_back(get(good, table + 48 * i, 8) + get(good, table + 48 * i + 8, 8));
    }
    ASSERT_EQ(open_error(path), "");
    for (uint64_t n = size; n-- > 0;) {
      bool wanted = encoding == BrickEncoding::zstd || n < 1024 || n % 7 == 0;
      for (uint64_t b : boundaries) wanted = wanted || (n + 2 >= b && n <= b + 2);
      if (!wanted) continue;
      ASSERT_EQ(::truncate(path.c_str(), off_t(n)), 0);
      const std::string message = open_error(path);
      ASSERT_EQ(field_of(message), n < 256 ? "header" : "file_size") << n << ": " << message;
      ASSERT_EQ(message.rfind(path + ": ", 0), 0u) << message;
    }
  }
}

TEST(VolumeCorruption, AppendedBytesAreRefused) {
  ScratchDirectory dir;
  const std::string path = write_small(dir, "v.vol", BrickEncoding::raw);
  auto file = read_bytes(path);
  file.push_back(0);
  write_bytes(path, file);
  EXPECT_EQ(field_of(open_error(path)), "file_size");
}

TEST(VolumeCorruption, NonVolumeFilesAreRefused) {
  ScratchDirectory dir;
  const std::string text = dir.path("notes.txt");
  write_bytes(text, std::vector<uint8_t>(1000, 'a'));
  EXPECT_EQ(field_of(open_error(text)), "magic");
  const std::string empty = dir.path("empty.vol");
  write_bytes(empty, {});
  EXPECT_EQ(field_of(open_error(empty)), "header");
  const std::string missing = dir.path("missing.vol");
  EXPECT_NE(open_error(missing).find(missing + ": cannot open"), std::string::npos);
  EXPECT_NE(open_error(dir.root().string()).find("not a regular file"), std::string::npos);
}

// --- reading ----------------------------------------------------------------------------------------
TEST(VolumeReader, ZstdBricksReadCorrectlyThroughATinyCache) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {19, 23, 17};
  d.type = VoxelType::i16;
  d.brick_edge = 4;
  d.encoding = BrickEncoding::zstd;
  std::vector<int16_t> voxels(19 * 23 * 17);
  for (size_t i = 0; i < voxels.size(); ++i) voxels[i] = int16_t(int(i * 7919 % 65536) - 32768);
  const std::string path = dir.path("z.vol");
  write_volume(path, d, voxels.data());
  VolumeOpenOptions options;
  options.cache_bytes = 1;  // every insertion evicts the previous brick
  const Volume v(path, options);
  for (uint64_t z = 0; z < 17; ++z)
    for (uint64_t y = 0; y < 23; ++y)
      for (uint64_t x = 0; x < 19; ++x)
        ASSERT_EQ(read_voxel<int16_t>(v, x, y, z), voxels[(z * 23 + y) * 19 + x]);
  // Each brick's checksum work and bytes are counted once however often it was decoded.
  EXPECT_EQ(v.bricks_touched(), v.grid().brick_count());
  uint64_t stored = 0;
  for (uint64_t i = 0; i < v.grid().brick_count(); ++i) stored += v.brick_entry(i).stored_bytes;
  EXPECT_EQ(v.bytes_touched(), stored);
}

TEST(VolumeReader, RawBricksAreServedInPlaceFromThePageAlignedMapping) {
  ScratchDirectory dir;
  const std::string path = write_small(dir, "v.vol", BrickEncoding::raw);
  const Volume v(path);
  for (uint64_t i = 0; i < v.grid().brick_count(); ++i) {
    const BrickEntry e = v.brick_entry(i);
    EXPECT_EQ(e.offset % 4096, 0u);
    const BrickView b = v.brick(i);
    EXPECT_EQ(b.data, v.file().data() + e.offset);
    EXPECT_FALSE(b.keep_alive);
  }
  EXPECT_EQ(v.bricks_touched(), 4u);
}

// The accessor's cell-to-brick shortcut (the last brick's cell range) against a direct read of
// every corner, for cells visited in an order that jumps between bricks in both directions and
// into the last, clamped brick of each axis, through a table small enough to evict.
TEST(BrickAccessor, EveryCellsCornersComeFromItsBrickInAnyOrder) {
  ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {21, 18, 13};  // partial last bricks on every axis
  d.type = VoxelType::u16;
  d.brick_edge = 4;
  std::vector<uint16_t> voxels(21 * 18 * 13);
  for (size_t i = 0; i < voxels.size(); ++i) voxels[i] = uint16_t(i * 40503u);
  const std::string path = dir.path("a.vol");
  write_volume(path, d, voxels.data());
  const Volume v(path);
  BrickAccessor accessor(v);
  std::mt19937 rng(9);
  uint64_t c[3] = {0, 0, 0};
  const uint64_t cells[3] = {20, 17, 12};
  for (int n = 0; n < 20000; ++n) {
    // Mostly neighbours of the previous cell (the shortcut), sometimes a jump anywhere.
    for (int a = 0; a < 3; ++a) {
      const int64_t step = rng() % 8 == 0 ? int64_t(rng() % cells[a]) - int64_t(c[a]) : int64_t(rng() % 3) - 1;
      c[a] = uint64_t(std::clamp<int64_t>(int64_t(c[a]) + step, 0, int64_t(cells[a]) - 1));
    }
    const BrickView& b = accessor.brick_of_cell(c[0], c[1], c[2]);
    for (int k = 0; k < 8; ++k) {
      const uint64_t x = c[0] + (k & 1), y = c[1] + ((k >> 1) & 1), z = c[2] + (k >> 2);
      ASSERT_GE(x, b.origin[0]);
      ASSERT_GE(y, b.origin[1]);
      ASSERT_GE(z, b.origin[2]);
      ASSERT_LT(x - b.origin[0], b.extent[0]);
      ASSERT_LT(y - b.origin[1], b.extent[1]);
      ASSERT_LT(z - b.origin[2], b.extent[2]);
      const uint16_t* data = reinterpret_cast<const uint16_t*>(b.data);
      const uint64_t local = ((z - b.origin[2]) * b.extent[1] + (y - b.origin[1])) * b.extent[0] + (x - b.origin[0]);
      ASSERT_EQ(data[local], voxels[(z * 18 + y) * 21 + x]) << "cell " << c[0] << "," << c[1] << "," << c[2] << " corner " << k;
    }
  }
}

TEST(VolumeReader, OutOfRangeVoxelIsAnErrorNamingTheFile) {
  ScratchDirectory dir;
  const std::string path = write_small(dir, "v.vol", BrickEncoding::raw);
  const Volume v(path);
  EXPECT_EQ(v.voxel(4, 3, 2), double(small_voxels().back()));
  for (auto xyz : {std::array<uint64_t, 3>{5, 0, 0}, {0, 4, 0}, {0, 0, 3}, {~0ull, 0, 0}}) {
    try {
      v.voxel(xyz[0], xyz[1], xyz[2]);
      ADD_FAILURE();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
      EXPECT_NE(std::string(e.what()).find("outside"), std::string::npos);
    }
  }
}

}  // namespace matryoshka
