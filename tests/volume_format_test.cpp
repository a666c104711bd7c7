// The on-disk header, brick table entry and brick grid (formats/volume.md), tested on byte buffers:
// field offsets read back by hand, every validation rule, every byte flipped, and metadata for
// volumes far past 2^32 voxels without allocating them.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "core/checksum.h"
#include "core/error.h"
#include "test_support.h"
#include "volume/volume_format.h"

namespace matryoshka {
namespace {

using testing::reference_crc32;

// Little-endian reads done byte by byte, so they do not share code with the encoder.
uint64_t le(const uint8_t* p, int bytes) {
  uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}
double le_double(const uint8_t* p) {
  const uint64_t bits = le(p, 8);
  double d;
  std::memcpy(&d, &bits, 8);
  return d;
}
void put_le(uint8_t* p, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) p[i] = uint8_t(v >> (8 * i));
}
void reseal(uint8_t* header) { put_le(header + 252, reference_crc32(header, 252), 4); }

const std::string kFile = "/some/dir/volume.vol";

// A self-consistent header for a volume of `dims` whose brick table ends the file.
VolumeHeader consistent_header(const Dims& dims, uint32_t edge, VoxelType type = VoxelType::i16) {
  VolumeHeader h;
  h.type = type;
  h.brick_edge = edge;
  h.dims = dims;
  h.spacing = {0.5, 0.75, 2.0};
  h.origin = {-10.0, 0.0, 3.25};
  h.value_min = -1;
  h.value_max = 1000;
  h.value_mean = 17.5;
  const BrickGrid grid(dims, edge);
  h.brick_count = grid.brick_count();
  h.brick_table_offset = 4096 * 64;
  h.brick_table_bytes = h.brick_count * kBrickEntrySize;
  h.brick_table_crc = 0x12345678;
  h.file_size = h.brick_table_offset + h.brick_table_bytes;
  return h;
}

std::vector<uint8_t> encode(const VolumeHeader& h) {
  std::vector<uint8_t> bytes(kVolumeHeaderSize);
  encode_volume_header(h, bytes.data());
  return bytes;
}

// Decodes and returns the FormatError message ("" when decoding succeeded).
std::string decode_error(const std::vector<uint8_t>& bytes, uint64_t available) {
  try {
    decode_volume_header(bytes.data(), available, kFile);
  } catch (const FormatError& e) {
    return e.what();
  } catch (const Error& e) {
    return std::string("NOT A FormatError: ") + e.what();
  }
  return "";
}

std::string field_of(const std::string& message) {
  const auto a = message.find("field '");
  if (a == std::string::npos) return "";
  const auto b = message.find('\'', a + 7);
  return message.substr(a + 7, b - a - 7);
}

}  // namespace

TEST(Crc32, MatchesTheStandardCheckValue) {
  const char* check = "123456789";
  EXPECT_EQ(crc32(check, 9), 0xCBF43926u);
  EXPECT_EQ(reference_crc32(reinterpret_cast<const uint8_t*>(check), 9), 0xCBF43926u);
  std::vector<uint8_t> data(10007);
  for (size_t i = 0; i < data.size(); ++i) data[i] = uint8_t(i * 131 + (i >> 7));
  EXPECT_EQ(crc32(data.data(), data.size()), reference_crc32(data.data(), data.size()));
  EXPECT_EQ(crc32(data.data(), 0), 0u);
}

TEST(BrickGrid, CountsAreCeilCellsOverEdgeAtLeastOne) {
  struct Case {
    uint64_t dim;
    uint32_t edge;
    uint64_t count;
  };
  // Worked by hand: count = max(1, ceil((dim - 1) / edge)).
  const Case cases[] = {{1, 32, 1},  {2, 32, 1},  {32, 32, 1}, {33, 32, 1}, {34, 32, 2}, {65, 32, 2},
                        {66, 32, 3}, {66, 64, 2}, {66, 2, 33}, {7, 2, 3},   {13, 4, 3},  {31, 8, 4},
                        {2, 2, 1},   {3, 2, 1},   {4, 2, 2},   {256, 32, 8}, {257, 32, 8}, {258, 32, 9},
                        {257, 256, 1}, {258, 256, 2}};
  for (const Case& c : cases) {
    const BrickGrid g({c.dim, 1, c.dim}, c.edge);
    EXPECT_EQ(g.counts[0], c.count) << c.dim << " / " << c.edge;
    EXPECT_EQ(g.counts[1], 1u);
    EXPECT_EQ(g.counts[2], c.count);
  }
}

TEST(BrickGrid, BricksTileCellsWithOneVoxelApron) {
  // For every small dim and edge: brick b stores voxels [bE, min(bE+E, dim-1)], consecutive bricks
  // share exactly one voxel plane, the union is [0, dim-1], and every cell lies in brick_of(cell).
  for (uint32_t edge = 2; edge <= 256; edge *= 2) {
    for (uint64_t dim = 1; dim <= 300; ++dim) {
      const BrickGrid g({dim, 1, 1}, edge);
      uint64_t expected_next_start = 0;
      for (uint64_t b = 0; b < g.counts[0]; ++b) {
        const uint64_t first = g.origin(b, 0, 0)[0];
        const uint64_t last = std::min<uint64_t>(b * edge + edge, dim - 1);
        ASSERT_EQ(first, b * edge);
        ASSERT_EQ(g.extent(b, 0, 0)[0], last - first + 1) << dim << " " << edge << " " << b;
        ASSERT_EQ(first, expected_next_start);
        expected_next_start = last;  // the apron plane is the next brick's first plane
        if (b + 1 == g.counts[0]) ASSERT_EQ(last, dim - 1);
        else ASSERT_EQ(last, first + edge);
      }
      for (uint64_t cell = 0; cell + 1 < dim; ++cell) {
        const uint64_t b = g.brick_of(0, cell);
        ASSERT_LT(b, g.counts[0]);
        ASSERT_GE(cell, b * edge);
        ASSERT_LT(cell + 1, b * edge + g.extent(b, 0, 0)[0]);  // both corners of the cell are stored
      }
      for (uint64_t v = 0; v < dim; ++v) {
        const uint64_t b = g.brick_of(0, v);
        ASSERT_LT(v - b * edge, g.extent(b, 0, 0)[0]);
      }
    }
  }
}

TEST(BrickGrid, IndexIsXFastestAndCoordsInvertIt) {
  const BrickGrid g({7, 13, 31}, 4);  // counts 2 x 3 x 8
  ASSERT_EQ(g.counts, (Dims{2, 3, 8}));
  EXPECT_EQ(g.brick_count(), 48u);
  EXPECT_EQ(g.index(1, 0, 0), 1u);
  EXPECT_EQ(g.index(0, 1, 0), 2u);
  EXPECT_EQ(g.index(0, 0, 1), 6u);
  EXPECT_EQ(g.index(1, 2, 7), 47u);
  for (uint64_t i = 0; i < g.brick_count(); ++i) {
    const auto c = g.coords(i);
    EXPECT_EQ(g.index(c[0], c[1], c[2]), i);
  }
  // Last bricks: x voxels 4..6 (3), y voxels 8..12 (5), z voxels 28..30 (3).
  EXPECT_EQ(g.extent(1, 2, 7), (std::array<uint32_t, 3>{3, 5, 3}));
  EXPECT_EQ(g.brick_voxels(47), 45u);
  EXPECT_EQ(g.extent(0, 0, 0), (std::array<uint32_t, 3>{5, 5, 5}));
}

TEST(BrickGrid, MetadataPastTwoToThe32VoxelsNeedsNoVoxels) {
  const BrickGrid g({70000, 70000, 2}, 32);
  // 69999 cells / 32 = 2187.47 -> 2188 bricks; the last starts at 2187 * 32 = 69984 and holds 16 voxels.
  EXPECT_EQ(g.counts, (Dims{2188, 2188, 1}));
  EXPECT_EQ(g.brick_count(), 4787344u);
  EXPECT_EQ(g.extent(2187, 2187, 0), (std::array<uint32_t, 3>{16, 16, 2}));
  EXPECT_EQ(g.extent(0, 0, 0), (std::array<uint32_t, 3>{33, 33, 2}));
  EXPECT_EQ(g.origin(2187, 2187, 0), (std::array<uint64_t, 3>{69984, 69984, 0}));
  EXPECT_EQ(g.brick_of(0, 69999), 2187u);
  EXPECT_EQ(g.brick_of(1, 69984), 2187u);
  EXPECT_EQ(g.brick_of(1, 69983), 2186u);
  EXPECT_EQ(g.coords(g.brick_count() - 1), (std::array<uint64_t, 3>{2187, 2187, 0}));
  EXPECT_EQ(g.brick_voxels(g.brick_count() - 1), 512u);

  const BrickGrid max_axis({kMaxAxis, kMaxAxis, 3}, 256);
  // (2^31 - 2) cells / 256 = 8388607.99 -> 8388608 = 2^23 bricks per long axis.
  EXPECT_EQ(max_axis.counts, (Dims{1ull << 23, 1ull << 23, 1}));
  EXPECT_EQ(max_axis.brick_count(), 1ull << 46);
  EXPECT_EQ(max_axis.extent((1ull << 23) - 1, 0, 0)[0], uint32_t(kMaxAxis - ((1ull << 23) - 1) * 256));
}

TEST(CheckedArithmetic, OverflowIsAnErrorNamingTheQuantity) {
  EXPECT_EQ(checked_multiply(1ull << 32, 1ull << 31, "x"), 1ull << 63);
  EXPECT_EQ(checked_multiply(0, std::numeric_limits<uint64_t>::max(), "x"), 0u);
  try {
    checked_multiply(1ull << 32, 1ull << 32, "voxel count");
    FAIL() << "no overflow reported";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("voxel count"), std::string::npos) << e.what();
  }
  // 5000^3 fits; (2^31-1)^3 does not.
  EXPECT_EQ(checked_multiply(checked_multiply(5000, 5000, "v"), 5000, "v"), 125000000000ull);
  EXPECT_THROW(checked_multiply(checked_multiply(kMaxAxis, kMaxAxis, "v"), kMaxAxis, "v"), Error);
  EXPECT_EQ(checked_add(std::numeric_limits<uint64_t>::max() - 1, 1, "x"), std::numeric_limits<uint64_t>::max());
  EXPECT_THROW(checked_add(std::numeric_limits<uint64_t>::max(), 1, "x"), Error);
}

TEST(VolumeHeader, EncoderPutsEveryFieldAtItsSpecifiedOffset) {
  VolumeHeader h = consistent_header({7, 13, 31}, 4, VoxelType::f32);
  h.flags = kFlagQuantized;
  h.quantization_scale = 0.25;
  h.quantization_offset = -3.5;
  const auto b = encode(h);
  EXPECT_EQ(std::string(reinterpret_cast<const char*>(b.data()), 8), "MATRYVOL");
  EXPECT_EQ(le(&b[8], 2), 1u);     // version_major
  EXPECT_EQ(le(&b[10], 2), 0u);    // version_minor
  EXPECT_EQ(le(&b[12], 4), 256u);  // header_size
  EXPECT_EQ(le(&b[16], 4), 4u);    // voxel_type f32
  EXPECT_EQ(le(&b[20], 4), 4u);    // brick_edge
  EXPECT_EQ(le(&b[24], 8), 7u);
  EXPECT_EQ(le(&b[32], 8), 13u);
  EXPECT_EQ(le(&b[40], 8), 31u);
  EXPECT_EQ(le_double(&b[48]), 0.5);
  EXPECT_EQ(le_double(&b[56]), 0.75);
  EXPECT_EQ(le_double(&b[64]), 2.0);
  EXPECT_EQ(le_double(&b[72]), -10.0);
  EXPECT_EQ(le_double(&b[80]), 0.0);
  EXPECT_EQ(le_double(&b[88]), 3.25);
  EXPECT_EQ(le_double(&b[96]), -1.0);
  EXPECT_EQ(le_double(&b[104]), 1000.0);
  EXPECT_EQ(le_double(&b[112]), 17.5);
  EXPECT_EQ(le(&b[120], 8), 48u);  // brick_count 2 x 3 x 8
  EXPECT_EQ(le(&b[128], 8), 4096u * 64);
  EXPECT_EQ(le(&b[136], 8), 48u * 48);
  EXPECT_EQ(le(&b[144], 4), 0x12345678u);
  EXPECT_EQ(le(&b[148], 4), 1u);
  EXPECT_EQ(le_double(&b[152]), 0.25);
  EXPECT_EQ(le_double(&b[160]), -3.5);
  EXPECT_EQ(le(&b[168], 8), 4096u * 64 + 48 * 48);
  for (int i = 176; i < 252; ++i) EXPECT_EQ(b[i], 0) << "reserved byte " << i;
  EXPECT_EQ(le(&b[252], 4), reference_crc32(b.data(), 252));
}

TEST(VolumeHeader, DecodeReturnsWhatWasEncoded) {
  VolumeHeader h = consistent_header({7, 13, 31}, 4, VoxelType::i16);
  h.flags = kFlagQuantized;
  h.quantization_scale = -2.0;
  h.quantization_offset = 1e6;
  const auto b = encode(h);
  const VolumeHeader d = decode_volume_header(b.data(), h.file_size, kFile);
  EXPECT_EQ(d.version_major, 1);
  EXPECT_EQ(d.version_minor, 0);
  EXPECT_EQ(d.type, VoxelType::i16);
  EXPECT_EQ(d.brick_edge, 4u);
  EXPECT_EQ(d.dims, h.dims);
  EXPECT_EQ(d.spacing, h.spacing);
  EXPECT_EQ(d.origin, h.origin);
  EXPECT_EQ(d.value_min, -1.0);
  EXPECT_EQ(d.value_max, 1000.0);
  EXPECT_EQ(d.value_mean, 17.5);
  EXPECT_EQ(d.brick_count, 48u);
  EXPECT_EQ(d.brick_table_offset, h.brick_table_offset);
  EXPECT_EQ(d.brick_table_bytes, h.brick_table_bytes);
  EXPECT_EQ(d.brick_table_crc, 0x12345678u);
  EXPECT_EQ(d.flags, kFlagQuantized);
  EXPECT_EQ(d.quantization_scale, -2.0);
  EXPECT_EQ(d.quantization_offset, 1e6);
  EXPECT_EQ(d.file_size, h.file_size);
  EXPECT_EQ(d.header_crc, uint32_t(le(&b[252], 4)));
}

TEST(VolumeHeader, HugeDimensionsEncodeAndDecodeWithoutVoxels) {
  struct Case {
    Dims dims;
    uint32_t edge;
    Dims counts;
  };
  // 4095 cells / 32 = 127.97 -> 128; 4999 / 32 = 156.2 -> 157; 69999 / 32 -> 2188.
  const Case cases[] = {{{4096, 4096, 4096}, 32, {128, 128, 128}},
                        {{5000, 5000, 5000}, 32, {157, 157, 157}},
                        {{5000, 5000, 5000}, 256, {20, 20, 20}},
                        {{70000, 70000, 2}, 32, {2188, 2188, 1}},
                        {{kMaxAxis, kMaxAxis, 1}, 256, {1ull << 23, 1ull << 23, 1}}};
  for (const Case& c : cases) {
    const VolumeHeader h = consistent_header(c.dims, c.edge);
    EXPECT_EQ(h.brick_count, c.counts[0] * c.counts[1] * c.counts[2]);
    const auto b = encode(h);
    const VolumeHeader d = decode_volume_header(b.data(), h.file_size, kFile);  // reads 256 bytes only
    EXPECT_EQ(d.dims, c.dims);
    EXPECT_EQ(d.brick_count, c.counts[0] * c.counts[1] * c.counts[2]);
    EXPECT_GT(double(d.dims[0]) * double(d.dims[1]) * double(d.dims[2]), 4294967296.0);
    EXPECT_EQ(d.file_size, h.file_size);
  }
}

TEST(VolumeHeader, VoxelCountPast64BitsIsAFormatErrorNamingTheFile) {
  VolumeHeader h = consistent_header({4, 4, 4}, 2);
  h.dims = {kMaxAxis, kMaxAxis, kMaxAxis};  // each axis valid, the product is not
  auto b = encode(h);
  const std::string message = decode_error(b, h.file_size);
  EXPECT_NE(message.find(kFile), std::string::npos) << message;
  EXPECT_EQ(field_of(message), "dims") << message;
}

TEST(VolumeHeader, BrickTableSizePast64BitsIsAFormatErrorNamingTheFile) {
  // (2^31-1) x (2^31-1) x 1 voxels fit in 64 bits, but at edge 2 the (2^30-1)^2 entries of 48 bytes do not.
  VolumeHeader h = consistent_header({kMaxAxis, kMaxAxis, 1}, 2);
  const std::string message = decode_error(encode(h), h.file_size);
  EXPECT_NE(message.find(kFile), std::string::npos) << message;
  EXPECT_NE(field_of(message), "") << message;
  EXPECT_EQ(message.find("NOT A FormatError"), std::string::npos) << message;
}

TEST(VolumeHeader, EveryFieldIsValidated) {
  struct Case {
    const char* field;
    void (*mutate)(VolumeHeader&);
  };
  const double nan = std::numeric_limits<double>::quiet_NaN();
  (void)nan;
  const Case cases[] = {
      {"version_major", [](VolumeHeader& h) { h.version_major = 2; }},
      {"version_major", [](VolumeHeader& h) { h.version_major = 0; }},
      {"voxel_type", [](VolumeHeader& h) { h.type = VoxelType(0); }},
      {"voxel_type", [](VolumeHeader& h) { h.type = VoxelType(6); }},
      {"brick_edge", [](VolumeHeader& h) { h.brick_edge = 0; }},
      {"brick_edge", [](VolumeHeader& h) { h.brick_edge = 1; }},
      {"brick_edge", [](VolumeHeader& h) { h.brick_edge = 3; }},
      {"brick_edge", [](VolumeHeader& h) { h.brick_edge = 24; }},
      {"brick_edge", [](VolumeHeader& h) { h.brick_edge = 512; }},
      {"dims[0]", [](VolumeHeader& h) { h.dims[0] = 0; }},
      {"dims[1]", [](VolumeHeader& h) { h.dims[1] = 1ull << 31; }},
      {"dims[2]", [](VolumeHeader& h) { h.dims[2] = ~0ull; }},
      {"spacing[0]", [](VolumeHeader& h) { h.spacing[0] = 0; }},
      {"spacing[1]", [](VolumeHeader& h) { h.spacing[1] = -1; }},
      {"spacing[2]", [](VolumeHeader& h) { h.spacing[2] = std::numeric_limits<double>::quiet_NaN(); }},
      {"spacing[0]", [](VolumeHeader& h) { h.spacing[0] = std::numeric_limits<double>::infinity(); }},
      // Limits: subnormal (the crafted volume of issue 14), too small, too large, too anisotropic.
      {"spacing[2]", [](VolumeHeader& h) { h.spacing[2] = 1.49e-313; }},
      {"spacing[1]", [](VolumeHeader& h) { h.spacing[1] = 0.99e-100; }},
      {"spacing[0]", [](VolumeHeader& h) { h.spacing[0] = 1.01e100; }},
      {"spacing", [](VolumeHeader& h) { h.spacing = {1, 1, 1.0000001e6}; }},
      {"spacing", [](VolumeHeader& h) { h.spacing = {1e-90, 1, 1}; }},
      {"origin[1]", [](VolumeHeader& h) { h.origin[1] = std::numeric_limits<double>::quiet_NaN(); }},
      {"origin[2]", [](VolumeHeader& h) { h.origin[2] = -std::numeric_limits<double>::infinity(); }},
      {"value_min/value_max", [](VolumeHeader& h) { h.value_min = 5, h.value_max = 4; }},
      {"value_min/value_max", [](VolumeHeader& h) { h.value_min = std::numeric_limits<double>::quiet_NaN(); }},
      {"value_min/value_max", [](VolumeHeader& h) { h.value_max = std::numeric_limits<double>::infinity(); }},
      // Statistics outside the voxel type (integer codes are built from them).
      {"value_min/value_max", [](VolumeHeader& h) { h.value_max = 32768; }},
      {"value_min/value_max", [](VolumeHeader& h) { h.value_min = -1e300; }},
      {"value_min/value_max", [](VolumeHeader& h) { h.value_min = 0.5; }},
      {"value_min/value_max", [](VolumeHeader& h) { h.type = VoxelType::u16; }},  // min is -1
      {"value_min/value_max", [](VolumeHeader& h) { h.type = VoxelType::f32, h.value_max = 1e39; }},
      {"brick_count", [](VolumeHeader& h) { h.brick_count += 1; }},
      {"brick_count", [](VolumeHeader& h) { h.brick_count = 0; }},
      {"flags", [](VolumeHeader& h) { h.flags = 2; }},
      {"flags", [](VolumeHeader& h) { h.flags = 0x80000001u; }},
      {"quantization", [](VolumeHeader& h) { h.quantization_scale = 0; }},
      {"quantization", [](VolumeHeader& h) { h.quantization_scale = std::numeric_limits<double>::quiet_NaN(); }},
      {"quantization", [](VolumeHeader& h) { h.quantization_offset = std::numeric_limits<double>::infinity(); }},
      {"file_size", [](VolumeHeader& h) { h.file_size += 1; }},
      {"file_size", [](VolumeHeader& h) { h.file_size -= 1; }},
      {"brick_table_bytes", [](VolumeHeader& h) { h.brick_table_bytes -= kBrickEntrySize; }},
      {"brick_table_bytes", [](VolumeHeader& h) { h.brick_table_bytes += 1; }},
      {"brick_table_offset", [](VolumeHeader& h) { h.brick_table_offset = 0; }},
      {"brick_table_offset", [](VolumeHeader& h) { h.brick_table_offset = 192; }},  // aligned but inside the header
      {"brick_table_offset", [](VolumeHeader& h) { h.brick_table_offset += 8; }},   // unaligned
      {"brick_table_offset", [](VolumeHeader& h) { h.brick_table_offset += 64; }},  // table runs past the end
      {"brick_table_offset", [](VolumeHeader& h) { h.brick_table_offset = ~0ull - 63; }},
  };
  for (const Case& c : cases) {
    VolumeHeader h = consistent_header({7, 13, 31}, 4);
    const uint64_t available = h.file_size;
    c.mutate(h);
    const std::string message = decode_error(encode(h), available);
    EXPECT_EQ(field_of(message), c.field) << message;
    EXPECT_EQ(message.rfind(kFile + ": ", 0), 0u) << message;
  }
  // The unmutated header is accepted, and so are spacings at the limits.
  VolumeHeader h = consistent_header({7, 13, 31}, 4);
  EXPECT_EQ(decode_error(encode(h), h.file_size), "");
  h.spacing = {1e-100, 1e-100, 1e-94};
  EXPECT_EQ(decode_error(encode(h), h.file_size), "");
  h.spacing = {1e100, 1e100, 1e94};
  EXPECT_EQ(decode_error(encode(h), h.file_size), "");
}

TEST(VolumeHeader, HeaderSizeAndReservedBytesAreChecked) {
  const VolumeHeader h = consistent_header({7, 13, 31}, 4);
  auto b = encode(h);
  put_le(&b[12], 512, 4);
  reseal(b.data());
  EXPECT_EQ(field_of(decode_error(b, h.file_size)), "header_size");
  for (int i = 176; i < 252; ++i) {
    b = encode(h);
    b[i] = 0x01;
    reseal(b.data());
    EXPECT_EQ(field_of(decode_error(b, h.file_size)), "reserved") << "byte " << i;
  }
}

TEST(VolumeHeader, NewerMinorVersionIsReadAndItsReservedBytesIgnored) {
  // Minor versions add fields in reserved space: a 1.0 reader must accept a 1.1 file that uses it.
  VolumeHeader h = consistent_header({7, 13, 31}, 4);
  h.version_minor = 1;
  auto b = encode(h);
  b[200] = 0xAB;
  b[251] = 0x01;
  reseal(b.data());
  EXPECT_EQ(decode_error(b, h.file_size), "");
  EXPECT_EQ(decode_volume_header(b.data(), h.file_size, kFile).version_minor, 1);
}

TEST(VolumeHeader, EveryFlippedBitOrByteIsRefusedWithTheRightField) {
  const VolumeHeader h = consistent_header({7, 13, 31}, 4);
  const auto good = encode(h);
  ASSERT_EQ(decode_error(good, h.file_size), "");
  for (int i = 0; i < int(kVolumeHeaderSize); ++i) {
    const char* expected = i < 8 ? "magic" : i < 10 ? "version_major" : (i >= 12 && i < 16) ? "header_size" : "header_crc";
    for (int bit = 0; bit <= 8; ++bit) {
      auto b = good;
      b[i] ^= bit == 8 ? 0xFF : uint8_t(1u << bit);
      const std::string message = decode_error(b, h.file_size);
      ASSERT_EQ(field_of(message), expected) << "byte " << i << " bit " << bit << ": " << message;
      ASSERT_NE(message.find(kFile), std::string::npos);
    }
  }
}

TEST(VolumeHeader, ShortInputIsRefused) {
  const VolumeHeader h = consistent_header({7, 13, 31}, 4);
  const auto b = encode(h);
  for (uint64_t n : {0ull, 1ull, 8ull, 255ull}) {
    const std::string message = decode_error(b, n);
    EXPECT_EQ(field_of(message), "header") << message;
    EXPECT_NE(message.find("too short"), std::string::npos) << message;
  }
}

TEST(BrickEntry, FieldsSitAtTheirSpecifiedOffsets) {
  BrickEntry e;
  e.offset = 0x0102030405060708ull;
  e.stored_bytes = 4097;
  e.value_min = -2.5;
  e.value_max = 7.0;
  e.encoding = BrickEncoding::zstd;
  e.crc = 0xDEADBEEF;
  uint8_t b[kBrickEntrySize];
  std::memset(b, 0xCC, sizeof b);
  encode_brick_entry(e, b);
  EXPECT_EQ(le(b + 0, 8), 0x0102030405060708ull);
  EXPECT_EQ(le(b + 8, 8), 4097u);
  EXPECT_EQ(le_double(b + 16), -2.5);
  EXPECT_EQ(le_double(b + 24), 7.0);
  EXPECT_EQ(le(b + 32, 4), 1u);
  EXPECT_EQ(le(b + 36, 4), 0xDEADBEEFu);
  for (int i = 40; i < 48; ++i) EXPECT_EQ(b[i], 0);
  const BrickEntry d = decode_brick_entry(b);
  EXPECT_EQ(d.offset, e.offset);
  EXPECT_EQ(d.stored_bytes, e.stored_bytes);
  EXPECT_EQ(d.value_min, e.value_min);
  EXPECT_EQ(d.value_max, e.value_max);
  EXPECT_EQ(d.encoding, BrickEncoding::zstd);
  EXPECT_EQ(d.crc, e.crc);
}

}  // namespace matryoshka
