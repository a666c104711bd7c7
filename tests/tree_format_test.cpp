// formats/tree.md, held to the files: trees built by the library are parsed here BY HAND from the
// specification (header fields at the spec's offsets, the section table, node and bucket records,
// references unpacked by the spec's bit layout) and every stored fact is checked against answers
// computed in this file from the volume's voxels. Nothing here decodes through tree_format.h; the
// library is used only to write volumes and trees, and for the reader's accept/refuse behaviour.
#include <gtest/gtest.h>
#include <zlib.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "core/error.h"
#include "test_support.h"
#include "tree/interval_tree.h"
#include "tree/tree_build.h"
#include "tree/tree_format.h"
#include "tree/tree_shape.h"
#include "volume/volume.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

// ---------------------------------------------------------------------------------------------
// Bytes.

std::vector<uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& path, const std::vector<uint8_t>& b) {
  std::ofstream(path, std::ios::binary | std::ios::trunc).write(reinterpret_cast<const char*>(b.data()), std::streamsize(b.size()));
}
uint64_t le(const std::vector<uint8_t>& b, uint64_t at, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | b.at(at + uint64_t(i));
  return v;
}
void put_le(std::vector<uint8_t>& b, uint64_t at, uint64_t v, int n) {
  for (int i = 0; i < n; ++i) b.at(at + uint64_t(i)) = uint8_t(v >> (8 * i));
}
double le_f64(const std::vector<uint8_t>& b, uint64_t at) {
  const uint64_t v = le(b, at, 8);
  double d;
  std::memcpy(&d, &v, 8);
  return d;
}
void put_f64(std::vector<uint8_t>& b, uint64_t at, double d) {
  uint64_t v;
  std::memcpy(&v, &d, 8);
  put_le(b, at, v, 8);
}
uint32_t zcrc(const uint8_t* p, uint64_t n) { return uint32_t(::crc32(0L, n ? p : Z_NULL, uInt(n))); }
// Recomputes a tree header's CRC (bytes 0..507, stored at 508) after a test edits a field.
void reseal_tree_header(std::vector<uint8_t>& b) { put_le(b, 508, zcrc(b.data(), 508), 4); }
// Same for a volume header (bytes 0..251, stored at 252), formats/volume.md.
void reseal_volume_header(std::vector<uint8_t>& b) { put_le(b, 252, zcrc(b.data(), 252), 4); }

// Bits per axis by the spec: the bit width of (records per axis - 1), at least 1.
uint32_t spec_bits(uint64_t records) {
  const uint64_t largest = records > 0 ? records - 1 : 0;
  uint32_t bits = 0;
  while (bits < 64 && (largest >> bits) != 0) ++bits;
  return std::max<uint32_t>(1, bits);
}

// ---------------------------------------------------------------------------------------------
// The tree file, parsed from formats/tree.md alone.

struct Section {
  uint64_t offset, bytes;
  uint32_t crc;
};
struct Node {
  uint64_t start, count, low_bucket_begin, high_bucket_begin;
  uint32_t low_bucket_count, high_bucket_count;
  uint64_t constant_begin, constant_count, reserved;
};
struct Bucket {
  uint32_t first_code, last_code;
  uint64_t end;
};
struct ParsedTree {
  std::vector<uint8_t> bytes;
  uint16_t major, minor;
  uint32_t header_size, variant, ref_bytes, voxel_type, code_mode, code_count, chunk_bytes, flags;
  int64_t code_offset;
  uint64_t dims[3], fingerprint, volume_file_size, record_count, node_count, file_size;
  double range_low, range_high;
  std::string volume_name;
  uint8_t bits[3];
  Section sections[8];
  std::vector<double> boundaries;
  std::vector<Node> nodes;
  std::vector<Bucket> buckets;
  std::vector<uint64_t> refs[2];     // low, high
  std::vector<uint32_t> orders[2];   // ordered trees only
};

ParsedTree parse_by_hand(const std::string& path) {
  ParsedTree t;
  t.bytes = read_bytes(path);
  const auto& b = t.bytes;
  EXPECT_GE(b.size(), 512u);
  EXPECT_EQ(std::string(b.begin(), b.begin() + 8), "MATRYTRE");
  t.major = uint16_t(le(b, 8, 2));
  t.minor = uint16_t(le(b, 10, 2));
  t.header_size = uint32_t(le(b, 12, 4));
  t.variant = uint32_t(le(b, 16, 4));
  t.ref_bytes = uint32_t(le(b, 20, 4));
  t.voxel_type = uint32_t(le(b, 24, 4));
  t.code_mode = uint32_t(le(b, 28, 4));
  t.code_offset = int64_t(le(b, 32, 8));
  t.code_count = uint32_t(le(b, 40, 4));
  t.chunk_bytes = uint32_t(le(b, 44, 4));
  for (int a = 0; a < 3; ++a) t.dims[a] = le(b, 48 + 8 * a, 8);
  t.fingerprint = le(b, 72, 8);
  t.volume_file_size = le(b, 80, 8);
  t.record_count = le(b, 88, 8);
  t.node_count = le(b, 96, 8);
  t.range_low = le_f64(b, 104);
  t.range_high = le_f64(b, 112);
  for (int a = 0; a < 3; ++a) t.bits[a] = b[120 + a];
  EXPECT_EQ(b[123], 0) << "reserved byte 123";
  t.flags = uint32_t(le(b, 124, 4));
  t.file_size = le(b, 128, 8);
  for (uint64_t i = 136; i < 144; ++i) EXPECT_EQ(b[i], 0) << "reserved byte " << i;
  for (int s = 0; s < 8; ++s) {
    const uint64_t e = 144 + 24 * uint64_t(s);
    t.sections[s] = {le(b, e, 8), le(b, e + 8, 8), uint32_t(le(b, e + 16, 4))};
    EXPECT_EQ(le(b, e + 20, 4), 0u) << "section " << s << " reserved";
  }
  // volume_name: a zero-terminated file name in 336..463, zero-padded.
  {
    uint64_t n = 0;
    while (n < 128 && b[336 + n]) ++n;
    EXPECT_LT(n, 128u) << "volume_name unterminated";
    t.volume_name.assign(reinterpret_cast<const char*>(b.data() + 336), n);
    for (uint64_t i = 336 + n; i < 464; ++i) EXPECT_EQ(b[i], 0) << "volume_name padding " << i;
  }
  // From minor 1, bytes 464..467 are metacell_edge (checked by the caller); the rest is reserved.
  for (uint64_t i = t.minor >= 1 ? 468 : 464; i < 508; ++i) EXPECT_EQ(b[i], 0) << "reserved byte " << i;
  EXPECT_EQ(le(b, 508, 4), zcrc(b.data(), 508)) << "header_crc";

  const Section& nodes = t.sections[0];
  for (uint64_t i = 0; i < t.node_count; ++i) {
    const uint64_t at = nodes.offset + 64 * i;
    t.nodes.push_back({le(b, at, 8), le(b, at + 8, 8), le(b, at + 16, 8), le(b, at + 24, 8), uint32_t(le(b, at + 32, 4)),
                       uint32_t(le(b, at + 36, 4)), le(b, at + 40, 8), le(b, at + 48, 8), le(b, at + 56, 8)});
  }
  const Section& buckets = t.sections[1];
  for (uint64_t i = 0; i < buckets.bytes / 16; ++i) {
    const uint64_t at = buckets.offset + 16 * i;
    t.buckets.push_back({uint32_t(le(b, at, 4)), uint32_t(le(b, at + 4, 4)), le(b, at + 8, 8)});
  }
  if (t.code_mode == 1)
    for (uint64_t i = 0; i < t.code_count; ++i) t.boundaries.push_back(le_f64(b, t.sections[2].offset + 8 * i));
  for (int list = 0; list < 2; ++list) {
    const Section& refs = t.sections[4 + list];
    for (uint64_t i = 0; i < t.record_count; ++i) t.refs[list].push_back(le(b, refs.offset + i * t.ref_bytes, int(t.ref_bytes)));
    if (t.variant == 3) {
      const Section& orders = t.sections[6 + list];
      for (uint64_t i = 0; i < t.record_count; ++i) t.orders[list].push_back(uint32_t(le(b, orders.offset + 3 * i, 3)));
    }
  }
  return t;
}

// Unpacks a reference by the spec: x | y << bx | z << (bx + by).
void unpack(const ParsedTree& t, uint64_t v, uint64_t& x, uint64_t& y, uint64_t& z) {
  x = v & ((uint64_t(1) << t.bits[0]) - 1);
  y = (v >> t.bits[0]) & ((uint64_t(1) << t.bits[1]) - 1);
  z = v >> (t.bits[0] + t.bits[1]);
}

// ---------------------------------------------------------------------------------------------
// Independent answers from the voxels.

struct Voxels {
  uint64_t dims[3];
  std::vector<double> v;
  double at(uint64_t x, uint64_t y, uint64_t z) const { return v[(z * dims[1] + y) * dims[0] + x]; }
  explicit Voxels(const Volume& volume) {
    for (int a = 0; a < 3; ++a) dims[a] = volume.dims()[a];
    v.resize(dims[0] * dims[1] * dims[2]);
    for (uint64_t z = 0; z < dims[2]; ++z)
      for (uint64_t y = 0; y < dims[1]; ++y)
        for (uint64_t x = 0; x < dims[0]; ++x) v[(z * dims[1] + y) * dims[0] + x] = volume.voxel(x, y, z);
  }
  uint64_t cells(int a) const { return dims[a] - 1; }
  // min/max over the 8 corners of cell (x, y, z).
  std::pair<double, double> cell(uint64_t x, uint64_t y, uint64_t z) const {
    double mn = 1e300, mx = -1e300;
    for (int k = 0; k < 8; ++k) {
      const double s = at(x + (k & 1), y + ((k >> 1) & 1), z + (k >> 2));
      mn = std::min(mn, s);
      mx = std::max(mx, s);
    }
    return {mn, mx};
  }
  bool cell_exists(uint64_t x, uint64_t y, uint64_t z) const { return x < cells(0) && y < cells(1) && z < cells(2); }
};

// The value interval of the record (x, y, z) with `edge` cells per record edge, over its cells
// that exist (groups and metacells at the far faces are partial).
std::pair<double, double> record_interval(const Voxels& vox, uint64_t edge, uint64_t x, uint64_t y, uint64_t z) {
  double mn = 1e300, mx = -1e300;
  for (uint64_t k = 0; k < edge * edge * edge; ++k) {
    const uint64_t cx = edge * x + k % edge, cy = edge * y + (k / edge) % edge, cz = edge * z + k / (edge * edge);
    if (!vox.cell_exists(cx, cy, cz)) continue;
    const auto [a, b] = vox.cell(cx, cy, cz);
    mn = std::min(mn, a);
    mx = std::max(mx, b);
  }
  return {mn, mx};
}

// The lower and upper codes of a value interval, by the spec.
std::pair<uint32_t, uint32_t> codes_of(const ParsedTree& t, double mn, double mx) {
  if (t.code_mode == 0) return {uint32_t(int64_t(mn) - t.code_offset), uint32_t(int64_t(mx) - t.code_offset)};
  uint32_t lo = 0, hi = uint32_t(t.boundaries.size()) - 1;
  for (uint32_t i = 0; i < t.boundaries.size(); ++i)
    if (t.boundaries[i] <= mn) lo = i;  // largest B <= min
  for (uint32_t i = uint32_t(t.boundaries.size()); i-- > 0;)
    if (t.boundaries[i] >= mx) hi = i;  // smallest B >= max
  return {lo, hi};
}

// The node of an interval by brute force: among positions lo+1 .. hi+1, the one of highest level.
uint32_t highest_node(uint32_t lo, uint32_t hi) {
  uint32_t best = lo + 1;
  for (uint32_t p = lo + 1; p <= hi + 1; ++p)
    if (std::countr_zero(p) > std::countr_zero(best)) best = p;
  return best;
}

// Expected buckets of one list from its codes in list order, by the spec's rule.
std::vector<Bucket> spec_buckets(const std::vector<uint32_t>& codes) {
  std::vector<std::pair<uint32_t, uint64_t>> runs;
  for (uint32_t c : codes)
    if (!runs.empty() && runs.back().first == c) ++runs.back().second;
    else runs.push_back({c, 1});
  std::vector<Bucket> out;
  uint64_t position = 0, in_open = 0;
  bool open = false;
  for (const auto& [code, n] : runs) {
    if (n >= 32 && open) open = false;  // a big run closes the open bucket and stands alone
    if (!open) {
      out.push_back({code, code, 0});
      in_open = 0;
      open = true;
    }
    position += n;
    in_open += n;
    out.back().last_code = code;
    out.back().end = position;
    if (in_open >= 32) open = false;
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Entry order within runs of equal codes (formats/tree.md, "Entry order").

// The Morton code of (i, j, k): bits interleaved ... k1 j1 i1 k0 j0 i0, i in the lowest bit.
uint64_t morton3(uint64_t i, uint64_t j, uint64_t k) {
  uint64_t m = 0;
  for (int b = 0; b < 21; ++b)
    m |= ((i >> b) & 1) << (3 * b) | ((j >> b) & 1) << (3 * b + 1) | ((k >> b) & 1) << (3 * b + 2);
  return m;
}

// Counts adjacent entries of one run (same node, list and code; a low list's constant entries of
// its centre code are a run of their own) that break the writer's order: brick index ascending,
// then the Morton code (`morton`) or the z, y, x raster index (otherwise) of the record's
// coordinates relative to its brick's first record. `edge`: cells per record edge.
uint64_t entry_order_violations(const ParsedTree& t, const Voxels& vox, uint64_t edge, uint64_t brick_edge, bool morton) {
  const uint64_t per = brick_edge / edge;  // records per brick edge
  uint64_t bricks[3];
  for (int a = 0; a < 3; ++a) bricks[a] = (vox.cells(a) + brick_edge - 1) / brick_edge;
  auto interval = [&](uint64_t x, uint64_t y, uint64_t z) {
    const auto [mn, mx] = record_interval(vox, edge, x, y, z);
    return codes_of(t, mn, mx);
  };
  auto position = [&](uint64_t x, uint64_t y, uint64_t z) {
    const uint64_t bx = x / per, by = y / per, bz = z / per;
    const uint64_t brick = bx + bricks[0] * (by + bricks[1] * bz);
    const uint64_t i = x - bx * per, j = y - by * per, k = z - bz * per;
    return std::pair<uint64_t, uint64_t>{brick, morton ? morton3(i, j, k) : (k * per + j) * per + i};
  };
  uint64_t violations = 0;
  for (uint32_t p = 1; p <= t.node_count; ++p) {
    const Node& n = t.nodes[p - 1];
    const uint32_t c = p - 1;
    for (int list = 0; list < 2; ++list) {
      uint64_t previous_run = ~0ull;
      std::pair<uint64_t, uint64_t> previous_position;
      for (uint64_t e = n.start; e < n.start + n.count; ++e) {
        uint64_t x, y, z;
        unpack(t, t.refs[list][e], x, y, z);
        const auto [lo, hi] = interval(x, y, z);
        const uint64_t run = list == 1 ? hi : lo == c ? (uint64_t(c) << 1) | (hi == c ? 0 : 1) : uint64_t(lo) << 1;
        const auto here = position(x, y, z);
        if (run == previous_run && !(previous_position < here)) ++violations;
        previous_run = run;
        previous_position = here;
      }
    }
  }
  return violations;
}

// ---------------------------------------------------------------------------------------------
// The whole-file check.

void check_tree_against_spec(const std::string& volume_path, const std::string& tree_path, uint32_t variant,
                             bool want_multiple_chunks = false) {
  SCOPED_TRACE(tree_path + " variant " + std::to_string(variant));
  const Volume volume(volume_path);
  const Voxels vox(volume);
  const std::vector<uint8_t> vol_bytes = read_bytes(volume_path);
  const ParsedTree t = parse_by_hand(tree_path);
  const bool ordered = variant == 3, compact = variant == 4;
  const bool is_float = t.voxel_type == 4 || t.voxel_type == 5;
  // Cells per record edge: 1 (normal), 2 (grouped, ordered), metacell_edge (compact, at 464).
  const uint64_t edge = compact ? le(t.bytes, 464, 4) : variant == 1 ? 1 : 2;

  // Header.
  EXPECT_EQ(t.major, 1);
  EXPECT_EQ(t.minor, compact ? 1 : 0);  // the lowest minor version that describes the file
  if (compact) {
    EXPECT_TRUE(edge >= 4 && edge <= 64 && (edge & (edge - 1)) == 0) << edge;
    EXPECT_EQ(volume.grid().edge % edge, 0u) << "a metacell must lie in one brick";
  } else {
    EXPECT_EQ(le(t.bytes, 464, 4), 0u);
  }
  EXPECT_EQ(t.header_size, 512u);
  EXPECT_EQ(t.variant, variant);
  EXPECT_EQ(t.voxel_type, le(vol_bytes, 16, 4));
  EXPECT_EQ(t.code_mode, is_float ? 1u : 0u);
  EXPECT_EQ(t.chunk_bytes, 1u << 20);
  for (int a = 0; a < 3; ++a) EXPECT_EQ(t.dims[a], le(vol_bytes, 24 + 8 * a, 8));
  EXPECT_EQ(t.fingerprint, (le(vol_bytes, 252, 4) << 32) | le(vol_bytes, 144, 4));
  EXPECT_EQ(t.volume_file_size, vol_bytes.size());
  EXPECT_EQ(t.node_count, t.code_count);
  const double vmin = le_f64(vol_bytes, 96), vmax = le_f64(vol_bytes, 104);
  EXPECT_EQ(t.range_low, vmin);
  EXPECT_EQ(t.range_high, vmax);
  EXPECT_EQ(t.flags, 0u);
  EXPECT_EQ(t.file_size, t.bytes.size());
  EXPECT_EQ(t.file_size % 64, 0u);
  if (!is_float) {
    EXPECT_EQ(t.code_offset, int64_t(vmin));
    EXPECT_EQ(t.code_count, uint32_t(vmax - vmin + 1));
  } else {
    EXPECT_EQ(t.code_offset, 0);
    ASSERT_EQ(t.boundaries.size(), t.code_count);
    EXPECT_EQ(t.boundaries.front(), vmin);
    EXPECT_EQ(t.boundaries.back(), vmax);
    for (size_t i = 1; i < t.boundaries.size(); ++i) EXPECT_LT(t.boundaries[i - 1], t.boundaries[i]);
  }
  uint64_t rdims[3], total_bits = 0;
  for (int a = 0; a < 3; ++a) {
    rdims[a] = (vox.cells(a) + edge - 1) / edge;
    EXPECT_EQ(t.bits[a], spec_bits(rdims[a])) << "axis " << a;
    total_bits += t.bits[a];
  }
  EXPECT_EQ(t.ref_bytes, std::max<uint64_t>(4, (total_bits + 7) / 8));
  EXPECT_EQ(t.record_count, rdims[0] * rdims[1] * rdims[2]);

  // Section table: sizes by the spec's formulas, alignment, order, small-section CRCs.
  const uint64_t refs_bytes = t.record_count * t.ref_bytes + 8, orders_bytes = ordered ? t.record_count * 3 + 8 : 0;
  const uint64_t chunks = 2 * ((refs_bytes + t.chunk_bytes - 1) / t.chunk_bytes) + 2 * ((orders_bytes + t.chunk_bytes - 1) / t.chunk_bytes);
  const uint64_t expected_bytes[8] = {64 * t.node_count, 16 * t.buckets.size(), is_float ? 8ull * t.code_count : 0,
                                      4 * chunks, refs_bytes, refs_bytes, orders_bytes, orders_bytes};
  uint64_t previous_end = 512;
  for (int s = 0; s < 8; ++s) {
    const Section& e = t.sections[s];
    EXPECT_EQ(e.bytes, expected_bytes[s]) << "section " << s;
    EXPECT_EQ(e.offset % 64, 0u) << "section " << s;
    EXPECT_GE(e.offset, previous_end) << "section " << s;  // the writer's order: 0..7, no overlap
    EXPECT_LE(e.offset + e.bytes, t.file_size);
    previous_end = e.offset + e.bytes;
    if (s < 4) EXPECT_EQ(e.crc, zcrc(t.bytes.data() + e.offset, e.bytes)) << "section " << s;
    else EXPECT_EQ(e.crc, 0u) << "section " << s;
  }
  for (int s = 4; s < 8; ++s)  // the 8 trailing bytes of the big sections are zero
    if (t.sections[s].bytes) {
      for (uint64_t i = t.sections[s].bytes - 8; i < t.sections[s].bytes; ++i) EXPECT_EQ(t.bytes[t.sections[s].offset + i], 0);
    }
  // Bytes outside every section (header excepted) are zero padding.
  {
    std::vector<bool> covered(t.bytes.size(), false);
    for (uint64_t i = 0; i < 512; ++i) covered[i] = true;
    for (const Section& e : t.sections)
      for (uint64_t i = e.offset; i < e.offset + e.bytes; ++i) covered[i] = true;
    for (uint64_t i = 0; i < t.bytes.size(); ++i)
      if (!covered[i]) {
        ASSERT_EQ(t.bytes[i], 0) << "padding byte " << i;
      }
  }

  // Chunk CRCs: one per chunk_bytes chunk of sections 4..7 in order, last chunk of each short.
  {
    uint64_t k = 0, multi = 0;
    for (int s = 4; s < 8; ++s) {
      const Section& e = t.sections[s];
      if (e.bytes > t.chunk_bytes) ++multi;
      for (uint64_t at = 0; at < e.bytes; at += t.chunk_bytes, ++k) {
        const uint64_t n = std::min<uint64_t>(t.chunk_bytes, e.bytes - at);
        EXPECT_EQ(le(t.bytes, t.sections[3].offset + 4 * k, 4), zcrc(t.bytes.data() + e.offset + at, n))
            << "section " << s << " chunk " << at / t.chunk_bytes;
      }
    }
    EXPECT_EQ(k, chunks);
    if (want_multiple_chunks) {
      EXPECT_GT(multi, 0u) << "the test volume should give sections of several chunks";
    }
  }

  // Records: each cell (normal) or group (grouped, ordered) exactly once per list.
  std::map<uint64_t, int> seen[2];
  for (int list = 0; list < 2; ++list)
    for (uint64_t r : t.refs[list]) {
      uint64_t x, y, z;
      unpack(t, r, x, y, z);
      ASSERT_TRUE(x < rdims[0] && y < rdims[1] && z < rdims[2]) << "reference " << r << " outside the volume";
      ++seen[list][(z * rdims[1] + y) * rdims[0] + x];
    }
  for (int list = 0; list < 2; ++list) {
    EXPECT_EQ(seen[list].size(), rdims[0] * rdims[1] * rdims[2]) << "list " << list;
    for (const auto& [key, n] : seen[list]) ASSERT_EQ(n, 1) << "record " << key << " list " << list;
  }

  // The value interval of a record, from the voxels.
  auto interval = [&](uint64_t x, uint64_t y, uint64_t z) { return record_interval(vox, edge, x, y, z); };

  // The writer's entry order within runs of equal codes: Morton within bricks, z-y-x for metacells.
  EXPECT_EQ(entry_order_violations(t, vox, edge, volume.grid().edge, !compact), 0u);

  // Nodes, lists, buckets.
  uint64_t expected_start = 0, bucket_cursor = 0;
  for (uint32_t p = 1; p <= t.node_count; ++p) {
    const Node& n = t.nodes[p - 1];
    const uint32_t c = p - 1;
    SCOPED_TRACE("node p=" + std::to_string(p));
    EXPECT_EQ(n.start, expected_start);
    EXPECT_EQ(n.reserved, 0u);
    expected_start += n.count;
    ASSERT_LE(n.start + n.count, t.record_count);
    std::vector<uint32_t> list_codes[2];
    std::multiset<uint64_t> members[2];
    uint64_t lower_below_c = 0, constants = 0;
    for (int list = 0; list < 2; ++list)
      for (uint64_t i = n.start; i < n.start + n.count; ++i) {
        uint64_t x, y, z;
        unpack(t, t.refs[list][i], x, y, z);
        members[list].insert(t.refs[list][i]);
        const auto [mn, mx] = interval(x, y, z);
        const auto [lo, hi] = codes_of(t, mn, mx);
        ASSERT_LE(lo, c) << "entry " << i << " does not contain the centre code";
        ASSERT_GE(hi, c) << "entry " << i << " does not contain the centre code";
        ASSERT_EQ(highest_node(lo, hi), p) << "entry " << i << " [" << lo << ", " << hi << "] is not at its highest node";
        if (list == 0) {
          // Low list: lower ascending; within the centre code's run the constant entries come first.
          const uint64_t key = lo == c ? (uint64_t(c) << 1) | (hi == c ? 0 : 1) : uint64_t(lo) << 1;
          if (!list_codes[0].empty()) {
            uint64_t x0, y0, z0;
            unpack(t, t.refs[0][i - 1], x0, y0, z0);
            const auto [pmn, pmx] = interval(x0, y0, z0);
            const auto [plo, phi] = codes_of(t, pmn, pmx);
            const uint64_t previous = plo == c ? (uint64_t(c) << 1) | (phi == c ? 0 : 1) : uint64_t(plo) << 1;
            ASSERT_LE(previous, key) << "low list out of order at entry " << i;
          }
          list_codes[0].push_back(lo);
          if (lo < c) ++lower_below_c;
          if (lo == c && hi == c) ++constants;
        } else {
          if (!list_codes[1].empty()) {
            ASSERT_GE(list_codes[1].back(), hi) << "high list out of order at entry " << i;
          }
          list_codes[1].push_back(hi);
        }
        // Ordered trees: the order bytes sort the group's cells as specified.
        if (ordered) {
          const uint32_t packed = t.orders[list][i];
          std::vector<int> order;
          for (int k = 0; k < 8; ++k) order.push_back(int((packed >> (3 * k)) & 7));
          std::vector<int> valid, absent;
          for (int k = 0; k < 8; ++k)
            (vox.cell_exists(2 * x + (k & 1), 2 * y + ((k >> 1) & 1), 2 * z + (k >> 2)) ? valid : absent).push_back(k);
          auto value = [&](int k) {
            const auto r = vox.cell(2 * x + (k & 1), 2 * y + ((k >> 1) & 1), 2 * z + (k >> 2));
            return list == 0 ? r.first : -r.second;  // min ascending, max descending
          };
          std::vector<int> expected = valid;
          std::stable_sort(expected.begin(), expected.end(), [&](int a, int b) { return value(a) < value(b); });
          expected.insert(expected.end(), absent.begin(), absent.end());  // ascending k
          ASSERT_EQ(order, expected) << "order bytes of entry " << i << " list " << list;
        }
      }
    EXPECT_EQ(members[0], members[1]) << "low and high lists of a node hold different records";
    EXPECT_EQ(n.constant_begin, lower_below_c);
    EXPECT_EQ(n.constant_count, constants);
    // Buckets: the writer's layout (low then high buckets, node by node) and the spec's rule.
    EXPECT_EQ(n.low_bucket_begin, bucket_cursor);
    EXPECT_EQ(n.high_bucket_begin, bucket_cursor + n.low_bucket_count);
    bucket_cursor += n.low_bucket_count + n.high_bucket_count;
    for (int list = 0; list < 2; ++list) {
      const std::vector<Bucket> expected = spec_buckets(list_codes[list]);
      const uint64_t begin = list == 0 ? n.low_bucket_begin : n.high_bucket_begin;
      const uint32_t count = list == 0 ? n.low_bucket_count : n.high_bucket_count;
      ASSERT_EQ(count, expected.size()) << "list " << list;
      uint64_t from = 0;
      for (uint32_t k = 0; k < count; ++k) {
        const Bucket& got = t.buckets[begin + k];
        EXPECT_EQ(got.first_code, expected[k].first_code) << "list " << list << " bucket " << k;
        EXPECT_EQ(got.last_code, expected[k].last_code) << "list " << list << " bucket " << k;
        EXPECT_EQ(got.end, expected[k].end) << "list " << list << " bucket " << k;
        // The partition property directly: every entry in [from, end) has a code in the bucket's range.
        const uint32_t a = std::min(got.first_code, got.last_code), b = std::max(got.first_code, got.last_code);
        for (uint64_t i = from; i < got.end; ++i) ASSERT_TRUE(list_codes[list][i] >= a && list_codes[list][i] <= b);
        EXPECT_EQ(list_codes[list][from], got.first_code);
        EXPECT_EQ(list_codes[list][got.end - 1], got.last_code);
        from = got.end;
      }
      EXPECT_EQ(from, n.count);
    }
  }
  EXPECT_EQ(expected_start, t.record_count);
  EXPECT_EQ(bucket_cursor, t.buckets.size());
}

// A u8 volume of few levels (many ties, constant cells and groups) with odd cell counts (partial groups).
std::string write_levels_u8(const ScratchDirectory& dir, const std::string& name, uint64_t nx, uint64_t ny, uint64_t nz,
                            int levels, uint32_t seed, uint32_t brick = 4) {
  std::mt19937 rng(seed);
  std::vector<uint8_t> v(nx * ny * nz);
  for (uint64_t z = 0; z < nz; ++z)
    for (uint64_t y = 0; y < ny; ++y)
      for (uint64_t x = 0; x < nx; ++x) {
        // Smooth plateaus, noise in one corner, a constant slab at z <= 2 (constant cells and groups);
        // all offset from 0 so that code_offset matters.
        const int smooth = int((x + 2 * y + 3 * z) / 5) % levels;
        const int noisy = int(rng() % uint32_t(levels));
        const int value = z <= 2 ? levels / 2 : (x > nx / 2 && y > ny / 2) ? noisy : smooth;
        v[(z * ny + y) * nx + x] = uint8_t(10 + value);
      }
  VolumeDescription d;
  d.dims = {nx, ny, nz};
  d.brick_edge = brick;
  write_volume(dir.path(name), d, v.data());
  return dir.path(name);
}

std::string build(const std::string& volume_path, const std::string& tree_path, TreeVariant variant) {
  Volume volume(volume_path);
  TreeBuildOptions o;
  o.variant = variant;
  o.show_progress = false;
  build_tree(volume, tree_path, o);
  return tree_path;
}

// ---------------------------------------------------------------------------------------------

TEST(TreeFormat, EveryVariantOfASmallU8TreeParsesByHandAsSpecified) {
  ScratchDirectory dir;
  const std::string vol = write_levels_u8(dir, "v.vol", 12, 10, 9, 40, 7);  // cells 11 x 9 x 8
  for (uint32_t variant : {1u, 2u, 3u, 4u})
    check_tree_against_spec(vol, build(vol, dir.path(std::to_string(variant) + ".tree"), TreeVariant(variant)), variant);
}

TEST(TreeFormat, EntriesOfEqualCodesAreBrickMajorMortonWithinABrick) {
  ScratchDirectory dir;
  // Few levels (long runs of equal codes), bricks of 8 and 16 cells (Morton and raster order differ
  // within a brick), odd cell counts (partial bricks and groups).
  for (uint32_t brick : {8u, 16u}) {
    const std::string vol = write_levels_u8(dir, "v" + std::to_string(brick) + ".vol", 37, 30, 27, 4, 5, brick);
    const Volume volume(vol);
    const Voxels vox(volume);
    for (uint32_t variant : {1u, 2u, 3u}) {
      SCOPED_TRACE("brick " + std::to_string(brick) + " variant " + std::to_string(variant));
      const ParsedTree t = parse_by_hand(build(vol, dir.path("t.tree"), TreeVariant(variant)));
      const uint64_t edge = variant == 1 ? 1 : 2;
      EXPECT_EQ(entry_order_violations(t, vox, edge, brick, true), 0u);
      // The check can fail: these runs are not in raster order within the bricks.
      EXPECT_GT(entry_order_violations(t, vox, edge, brick, false), 0u);
    }
  }
}

TEST(TreeFormat, BigRunsAndConstantRegionsMakeSingleCodeBucketsAndConstantRuns) {
  ScratchDirectory dir;
  // Three levels only: runs of hundreds of equal codes, large constant regions.
  const std::string vol = write_levels_u8(dir, "v.vol", 17, 16, 13, 3, 9, 8);
  for (uint32_t variant : {1u, 2u, 3u}) {
    const std::string tree = build(vol, dir.path("t.tree"), TreeVariant(variant));
    check_tree_against_spec(vol, tree, variant);
    const ParsedTree t = parse_by_hand(tree);
    uint64_t constants = 0, single_code_big = 0;
    for (const Node& n : t.nodes) constants += n.constant_count;
    uint64_t previous_end = 0;
    for (uint32_t p = 1; p <= t.node_count; ++p)
      for (uint32_t k = 0; k < t.nodes[p - 1].low_bucket_count; ++k) {
        const Bucket& b = t.buckets[t.nodes[p - 1].low_bucket_begin + k];
        const uint64_t from = k == 0 ? 0 : previous_end;
        if (b.first_code == b.last_code && b.end - from >= 32) ++single_code_big;
        previous_end = b.end;
      }
    EXPECT_GT(constants, 0u) << "variant " << variant;
    EXPECT_GT(single_code_big, 0u) << "variant " << variant;
  }
}

TEST(TreeFormat, FloatTreeUsesBoundaryCodesAsSpecified) {
  ScratchDirectory dir;
  std::mt19937 rng(3);
  const Dims dims{11, 9, 8};
  std::vector<float> v(dims[0] * dims[1] * dims[2]);
  for (auto& x : v) x = float(int(rng() % 900)) * 0.013f - 2.5f;
  VolumeDescription d;
  d.dims = dims;
  d.type = VoxelType::f32;
  d.brick_edge = 4;
  write_volume(dir.path("f.vol"), d, v.data());
  for (uint32_t variant : {1u, 2u, 3u, 4u}) {
    const std::string tree = build(dir.path("f.vol"), dir.path("f.tree"), TreeVariant(variant));
    check_tree_against_spec(dir.path("f.vol"), tree, variant);
    const ParsedTree t = parse_by_hand(tree);
    EXPECT_EQ(t.code_mode, 1u);
    EXPECT_EQ(t.voxel_type, 4u);
    EXPECT_GE(t.code_count, 2u);
  }
}

TEST(TreeFormat, ChunkChecksumsCoverEveryMebibyteOfTheBigSections) {
  ScratchDirectory dir;
  // 66^3 voxels: 274,625 cells, so each normal reference array spans 2 chunks.
  const std::string vol = write_levels_u8(dir, "big.vol", 66, 66, 66, 60, 5, 32);
  check_tree_against_spec(vol, build(vol, dir.path("n.tree"), TreeVariant::normal), 1, /*want_multiple_chunks=*/true);
  check_tree_against_spec(vol, build(vol, dir.path("o.tree"), TreeVariant::ordered), 3);
}

TEST(TreeFormat, NodeOfIsTheHighestNodeContainingTheInterval) {
  for (uint32_t lo = 0; lo < 300; ++lo)
    for (uint32_t hi = lo; hi < 300; ++hi) ASSERT_EQ(TreeShape::node_of(lo, hi), highest_node(lo, hi)) << lo << " " << hi;
  // The bit formula of the spec, spelled out once more, on the same range.
  for (uint32_t lo = 0; lo < 300; ++lo)
    for (uint32_t hi = lo; hi < 300; ++hi) {
      const uint32_t a = lo + 1, b = hi + 1;
      uint32_t node = a;
      if (a != b) {
        const uint32_t k = 31 - uint32_t(std::countl_zero(a ^ b));
        node = a % (2u << k) == 0 ? a : (b >> k) << k;
      }
      ASSERT_EQ(node, highest_node(lo, hi));
    }
  // Shape: the root is the smallest 2^(h-1) with 2^h - 1 >= m.
  for (uint32_t m : {1u, 2u, 3u, 4u, 7u, 8u, 255u, 256u, 65536u}) {
    uint32_t root = 1;
    while (2 * root - 1 < m) root *= 2;
    EXPECT_EQ(TreeShape::make(m).root, root) << m;
  }
}

TEST(TreeFormat, ReferenceWidthsFromTheGeometryAlone) {
  struct Case {
    Dims dims;
    TreeVariant variant;
    Dims records;
    std::array<uint8_t, 3> bits;
    uint32_t ref_bytes;
  };
  const Case cases[] = {
      {{256, 256, 256}, TreeVariant::normal, {255, 255, 255}, {8, 8, 8}, 4},
      {{256, 256, 256}, TreeVariant::grouped, {128, 128, 128}, {7, 7, 7}, 4},
      {{256, 256, 256}, TreeVariant::ordered, {128, 128, 128}, {7, 7, 7}, 4},
      {{4097, 4097, 4097}, TreeVariant::normal, {4096, 4096, 4096}, {12, 12, 12}, 5},
      {{4097, 4097, 4097}, TreeVariant::ordered, {2048, 2048, 2048}, {11, 11, 11}, 5},
      {{70000, 70000, 2}, TreeVariant::normal, {69999, 69999, 1}, {17, 17, 1}, 5},
      {{70000, 70000, 2}, TreeVariant::grouped, {35000, 35000, 1}, {16, 16, 1}, 5},
      {{2, 2, 2}, TreeVariant::normal, {1, 1, 1}, {1, 1, 1}, 4},
      {{1, 5, 5}, TreeVariant::normal, {0, 4, 4}, {1, 2, 2}, 4},
      {{3, 3, 3}, TreeVariant::grouped, {1, 1, 1}, {1, 1, 1}, 4},
      {{2000000, 2000000, 3}, TreeVariant::normal, {1999999, 1999999, 2}, {21, 21, 1}, 6},
  };
  // Compact trees: metacells of E^3 cells, the worked widths of formats/tree.md.
  {
    const TreeGeometry g = TreeGeometry::make({3073, 3073, 3073}, TreeVariant::compact, 8);
    EXPECT_EQ(g.record_dims, (Dims{384, 384, 384}));
    EXPECT_EQ(g.bits, (std::array<uint8_t, 3>{9, 9, 9}));
    EXPECT_EQ(g.ref_bytes, 4u);
    const TreeGeometry h = TreeGeometry::make({4097, 4097, 4097}, TreeVariant::compact, 8);
    EXPECT_EQ(h.record_dims, (Dims{512, 512, 512}));
    EXPECT_EQ(h.ref_bytes, 4u);
    const TreeGeometry odd = TreeGeometry::make({10, 18, 2}, TreeVariant::compact, 4);  // cells 9, 17, 1
    EXPECT_EQ(odd.record_dims, (Dims{3, 5, 1}));
  }
  for (const Case& c : cases) {
    const TreeGeometry g = TreeGeometry::make(c.dims, c.variant);
    SCOPED_TRACE(std::to_string(c.dims[0]) + "x" + std::to_string(c.dims[1]) + "x" + std::to_string(c.dims[2]) + " " +
                 tree_variant_name(c.variant));
    uint64_t total = 0;
    for (int a = 0; a < 3; ++a) {
      EXPECT_EQ(g.record_dims[a], c.records[a]);
      EXPECT_EQ(g.bits[a], c.bits[a]);
      EXPECT_EQ(g.bits[a], spec_bits(c.records[a]));  // the spec's formula agrees with the table
      total += c.bits[a];
    }
    EXPECT_EQ(g.ref_bytes, c.ref_bytes);
    EXPECT_EQ(g.ref_bytes, std::max<uint64_t>(4, (total + 7) / 8));
    // The packing of the largest record reaches exactly the top bit of the total width.
    const uint64_t largest = g.pack(c.records[0] ? c.records[0] - 1 : 0, c.records[1] ? c.records[1] - 1 : 0,
                                    c.records[2] ? c.records[2] - 1 : 0);
    EXPECT_LT(largest, total >= 64 ? ~0ull : (1ull << total));
  }
}

// A tree built from formats/tree.md alone, byte by byte, for the 3 x 2 x 2 u8 volume of the spec's
// example (every row 5 6 7): the reader accepts it, answers from it, and the library's builder
// writes exactly the same bytes.
TEST(TreeFormat, HandBuiltTreeFromTheSpecIsAcceptedAndMatchesTheBuilder) {
  ScratchDirectory dir;
  const uint8_t voxels[12] = {5, 6, 7, 5, 6, 7, 5, 6, 7, 5, 6, 7};
  VolumeDescription d;
  d.dims = {3, 2, 2};
  d.brick_edge = 2;
  write_volume(dir.path("e.vol"), d, voxels);
  const std::vector<uint8_t> vol = read_bytes(dir.path("e.vol"));

  // codes: offset 5, count 3; shape: root 2; both cells ([0,1] and [1,2]) at node 2 (centre 1).
  std::vector<uint8_t> b(960, 0);
  std::memcpy(b.data(), "MATRYTRE", 8);
  put_le(b, 8, 1, 2);
  put_le(b, 10, 0, 2);
  put_le(b, 12, 512, 4);
  put_le(b, 16, 1, 4);         // normal
  put_le(b, 20, 4, 4);         // ref_bytes
  put_le(b, 24, 1, 4);         // u8
  put_le(b, 28, 0, 4);         // integer codes
  put_le(b, 32, 5, 8);         // code_offset
  put_le(b, 40, 3, 4);         // code_count
  put_le(b, 44, 1u << 20, 4);  // chunk_bytes
  put_le(b, 48, 3, 8);
  put_le(b, 56, 2, 8);
  put_le(b, 64, 2, 8);
  put_le(b, 72, (le(vol, 252, 4) << 32) | le(vol, 144, 4), 8);
  put_le(b, 80, vol.size(), 8);
  put_le(b, 88, 2, 8);  // records
  put_le(b, 96, 3, 8);  // nodes
  put_f64(b, 104, 5);
  put_f64(b, 112, 7);
  b[120] = b[121] = b[122] = 1;
  put_le(b, 128, 960, 8);
  std::memcpy(b.data() + 336, "e.vol", 5);  // volume_name
  const uint64_t offsets[8] = {512, 704, 768, 768, 832, 896, 960, 960}, sizes[8] = {192, 32, 0, 8, 16, 16, 0, 0};
  // nodes: p=1 empty, p=2 {start 0, count 2, low buckets [0,1), high [1,2), constant_begin 1}, p=3 empty.
  auto node = [&](int p, uint64_t start, uint64_t count, uint64_t lb, uint64_t hb, uint32_t lc, uint32_t hc, uint64_t cb) {
    const uint64_t at = 512 + 64 * uint64_t(p - 1);
    put_le(b, at, start, 8);
    put_le(b, at + 8, count, 8);
    put_le(b, at + 16, lb, 8);
    put_le(b, at + 24, hb, 8);
    put_le(b, at + 32, lc, 4);
    put_le(b, at + 36, hc, 4);
    put_le(b, at + 40, cb, 8);
  };
  node(1, 0, 0, 0, 0, 0, 0, 0);
  node(2, 0, 2, 0, 1, 1, 1, 1);
  node(3, 2, 0, 2, 2, 0, 0, 0);
  // buckets: low {0, 1, end 2}; high {2, 1, end 2} (first_code is the first in list order).
  put_le(b, 704, 0, 4), put_le(b, 708, 1, 4), put_le(b, 712, 2, 8);
  put_le(b, 720, 2, 4), put_le(b, 724, 1, 4), put_le(b, 728, 2, 8);
  // references: cell (0,0,0) = 0 and (1,0,0) = 1. Low: lower codes 0, 1. High: upper codes 2, 1.
  put_le(b, 832, 0, 4), put_le(b, 836, 1, 4);
  put_le(b, 896, 1, 4), put_le(b, 900, 0, 4);
  put_le(b, 768, zcrc(b.data() + 832, 16), 4);
  put_le(b, 772, zcrc(b.data() + 896, 16), 4);
  for (int s = 0; s < 8; ++s) {
    put_le(b, 144 + 24 * uint64_t(s), offsets[s], 8);
    put_le(b, 152 + 24 * uint64_t(s), sizes[s], 8);
    if (s < 4) put_le(b, 160 + 24 * uint64_t(s), zcrc(b.data() + offsets[s], sizes[s]), 4);
  }
  reseal_tree_header(b);
  write_bytes(dir.path("hand.tree"), b);

  Volume volume(dir.path("e.vol"));
  IntervalTree tree(dir.path("hand.tree"));
  EXPECT_NO_THROW(tree.verify_all());
  auto count = [&](double q) {
    std::vector<ActiveCell> cells;
    tree.query(volume, q, [&](std::span<const ActiveCell> s) { cells.insert(cells.end(), s.begin(), s.end()); });
    return cells;
  };
  EXPECT_EQ(count(5), (std::vector<ActiveCell>{{0, 0, 0}}));
  EXPECT_EQ(count(6).size(), 2u);
  EXPECT_EQ(count(6.5), (std::vector<ActiveCell>{{1, 0, 0}}));
  EXPECT_EQ(count(7), (std::vector<ActiveCell>{{1, 0, 0}}));
  EXPECT_TRUE(count(4.5).empty());

  build(dir.path("e.vol"), dir.path("lib.tree"), TreeVariant::normal);
  EXPECT_TRUE(read_bytes(dir.path("lib.tree")) == b) << "the builder's bytes differ from the spec's example";
}

// The reader refuses `path` with an error naming the file and `field`.
::testing::AssertionResult refuses_naming(const std::string& path, const std::string& field) {
  try {
    IntervalTree tree(path);
  } catch (const Error& e) {
    const std::string m = e.what();
    if (m.find(path) != std::string::npos && m.find(field) != std::string::npos) return ::testing::AssertionSuccess();
    return ::testing::AssertionFailure() << "error does not name " << field << ": " << m;
  }
  return ::testing::AssertionFailure() << "accepted";
}
#define EXPECT_THAT_THROWS_FIELD(path, field) EXPECT_TRUE(refuses_naming(path, field))

// Headers edited field by field (CRC recomputed so that the field check is what fails).
TEST(TreeFormat, BadHeaderFieldsGiveClearErrorsNamingTheField) {
  ScratchDirectory dir;
  const std::string vol = write_levels_u8(dir, "v.vol", 9, 8, 7, 20, 1);
  const std::vector<uint8_t> good = read_bytes(build(vol, dir.path("t.tree"), TreeVariant::ordered));
  struct Case {
    const char* what;
    uint64_t at;
    uint64_t value;
    int bytes;
    const char* field;
  };
  const Case cases[] = {
      {"version 2.0", 8, 2, 2, "'version_major' at byte 8"},
      {"version 0.0", 8, 0, 2, "'version_major' at byte 8"},
      {"variant 0", 16, 0, 4, "'variant' at byte 16"},
      {"variant 5", 16, 5, 4, "'variant' at byte 16"},
      {"compact variant in a minor-0 file", 16, 4, 4, "'version_minor' at byte 10"},
      {"boundary codes for a u8 volume", 28, 1, 4, "'code_mode' at byte 28"},
      {"code mode 2", 28, 2, 4, "'code_mode' at byte 28"},
      {"f32 volume type with integer codes", 24, 4, 4, "'code_mode' at byte 28"},
      {"header size", 12, 256, 4, "'header_size' at byte 12"},
      {"ref_bytes", 20, 5, 4, "'ref_bytes' at byte 20"},
      {"coordinate bits", 121, 9, 1, "'coordinate_bits' at byte 121"},
      {"flags", 124, 2, 4, "'flags' at byte 124"},
      {"chunk bytes", 44, 3000, 4, "'chunk_bytes' at byte 44"},
      {"node count", 96, 7, 8, "'node_count' at byte 96"},
      {"record count", 88, 1ull << 40, 8, "'record_count' at byte 88"},
      {"reserved", 480, 1, 1, "'reserved' at byte 480"},
      {"section reserved", 144 + 24 * 5 + 20, 1, 4, "'section.high_refs.reserved'"},
      {"section size", 144 + 24 * 4 + 8, 12, 8, "'section.low_refs.bytes'"},
      {"section alignment", 144 + 24 * 1, 520, 8, "'section.buckets'"},
  };
  for (const Case& c : cases) {
    std::vector<uint8_t> bad = good;
    put_le(bad, c.at, c.value, c.bytes);
    reseal_tree_header(bad);
    write_bytes(dir.path("bad.tree"), bad);
    try {
      IntervalTree tree(dir.path("bad.tree"));
      ADD_FAILURE() << c.what << ": accepted";
    } catch (const Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(dir.path("bad.tree")), std::string::npos) << c.what << ": " << m;
      EXPECT_NE(m.find(c.field), std::string::npos) << c.what << ": " << m;
      EXPECT_EQ(m.find('\n'), std::string::npos) << c.what << ": " << m;
    }
  }
  // A minor-1 field outside a compact tree.
  {
    std::vector<uint8_t> bad = good;
    put_le(bad, 10, 1, 2);
    put_le(bad, 464, 8, 4);
    reseal_tree_header(bad);
    write_bytes(dir.path("bad.tree"), bad);
    EXPECT_THAT_THROWS_FIELD(dir.path("bad.tree"), "'metacell_edge' at byte 464");
  }
  // Compact trees: version 1.1, metacell_edge a power of two in 4..64, the rest reserved.
  {
    const std::vector<uint8_t> compact = read_bytes(build(vol, dir.path("c.tree"), TreeVariant::compact));
    EXPECT_EQ(le(compact, 10, 2), 1u);
    EXPECT_EQ(le(compact, 16, 4), 4u);
    EXPECT_EQ(le(compact, 464, 4), 4u);  // the default 8, clamped to the volume's 4-cell bricks
    const Case compact_cases[] = {{"metacell 6", 464, 6, 4, "'metacell_edge' at byte 464"},
                                  {"metacell 2", 464, 2, 4, "'metacell_edge' at byte 464"},
                                  {"metacell 128", 464, 128, 4, "'metacell_edge' at byte 464"},
                                  {"reserved after metacell_edge", 470, 1, 1, "'reserved' at byte 470"}};
    for (const Case& c : compact_cases) {
      std::vector<uint8_t> bad = compact;
      put_le(bad, c.at, c.value, c.bytes);
      reseal_tree_header(bad);
      write_bytes(dir.path("bad.tree"), bad);
      EXPECT_THAT_THROWS_FIELD(dir.path("bad.tree"), c.field) << c.what;
    }
  }
  // A newer minor version: reserved bytes are ignored (still CRC-covered), the file opens.
  std::vector<uint8_t> newer = good;
  put_le(newer, 10, 2, 2);
  newer[480] = 7;
  newer[123] = 1;
  put_le(newer, 144 + 20, 9, 4);
  reseal_tree_header(newer);
  write_bytes(dir.path("newer.tree"), newer);
  EXPECT_NO_THROW(IntervalTree tree(dir.path("newer.tree")));
}

// A node record's reserved bytes and a hostile record_count whose sizes would wrap 64 bits.
TEST(TreeFormat, ReaderRefusesReservedNodeBytesAndSizesThatOverflow) {
  ScratchDirectory dir;
  const std::string vol = write_levels_u8(dir, "v.vol", 9, 8, 7, 20, 1);
  const std::vector<uint8_t> good = read_bytes(build(vol, dir.path("t.tree"), TreeVariant::normal));
  {
    std::vector<uint8_t> bad = good;
    const uint64_t nodes = le(bad, 144, 8), bytes = le(bad, 152, 8);
    bad[nodes + 64 * 3 + 60] = 1;
    put_le(bad, 160, zcrc(bad.data() + nodes, bytes), 4);
    reseal_tree_header(bad);
    write_bytes(dir.path("bad.tree"), bad);
    try {
      IntervalTree tree(dir.path("bad.tree"));
      ADD_FAILURE() << "non-zero node reserved bytes accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("'node[3].reserved'"), std::string::npos) << e.what();
    }
  }
  {
    // dims (2^22, 2^21 + 1, 2^21 + 1): 22 + 21 + 21 = 64 coordinate bits, 8-byte references, and
    // record_count = 2^62 makes record_count * 8 + 8 wrap to 8. One node holding all 2^62 "records".
    std::vector<uint8_t> b(768, 0);
    std::memcpy(b.data(), "MATRYTRE", 8);
    put_le(b, 8, 1, 2);
    put_le(b, 12, 512, 4);
    put_le(b, 16, 1, 4);
    put_le(b, 20, 8, 4);
    put_le(b, 24, 1, 4);
    put_le(b, 40, 1, 4);
    put_le(b, 44, 1u << 20, 4);
    put_le(b, 48, 1ull << 22, 8);
    put_le(b, 56, (1ull << 21) + 1, 8);
    put_le(b, 64, (1ull << 21) + 1, 8);
    put_le(b, 88, 1ull << 62, 8);
    put_le(b, 96, 1, 8);
    b[120] = 22, b[121] = 21, b[122] = 21;
    put_le(b, 128, 768, 8);
    put_le(b, 512 + 8, 1ull << 62, 8);  // node 1: count 2^62
    const uint64_t offsets[8] = {512, 576, 576, 576, 640, 704, 768, 768}, sizes[8] = {64, 0, 0, 8, 8, 8, 0, 0};
    put_le(b, 576, zcrc(b.data() + 640, 8), 4);
    put_le(b, 580, zcrc(b.data() + 704, 8), 4);
    for (int s = 0; s < 8; ++s) {
      put_le(b, 144 + 24 * uint64_t(s), offsets[s], 8);
      put_le(b, 152 + 24 * uint64_t(s), sizes[s], 8);
      if (s < 4) put_le(b, 160 + 24 * uint64_t(s), zcrc(b.data() + offsets[s], sizes[s]), 4);
    }
    reseal_tree_header(b);
    write_bytes(dir.path("wrap.tree"), b);
    try {
      IntervalTree tree(dir.path("wrap.tree"));
      ADD_FAILURE() << "a record_count whose reference arrays wrap 64 bits was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("'record_count'"), std::string::npos) << e.what();
    }
    // More than 64 coordinate bits: refused, not truncated.
    b[120] = 23;
    put_le(b, 48, 1ull << 23, 8);
    reseal_tree_header(b);
    write_bytes(dir.path("wide.tree"), b);
    try {
      IntervalTree tree(dir.path("wide.tree"));
      ADD_FAILURE() << "65 coordinate bits accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("'coordinate_bits'"), std::string::npos) << e.what();
    }
  }
}

// The volume identity: another volume (same dims and type), or the same one rewritten, is refused.
TEST(TreeFormat, TreeRecordsItsVolumeAndRefusesAnother) {
  ScratchDirectory dir;
  const std::string a = write_levels_u8(dir, "a.vol", 9, 8, 7, 20, 1);
  const std::string b = write_levels_u8(dir, "b.vol", 9, 8, 7, 20, 2);
  const std::string tree_path = build(a, dir.path("a.tree"), TreeVariant::grouped);
  const ParsedTree t = parse_by_hand(tree_path);
  const std::vector<uint8_t> va = read_bytes(a), vb = read_bytes(b);
  EXPECT_EQ(t.fingerprint, (le(va, 252, 4) << 32) | le(va, 144, 4));
  EXPECT_NE(t.fingerprint, (le(vb, 252, 4) << 32) | le(vb, 144, 4));
  IntervalTree tree(tree_path);
  Volume other(b);
  try {
    tree.query(other, 15, [](std::span<const ActiveCell>) {});
    ADD_FAILURE() << "query against another volume ran";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("different volume"), std::string::npos) << e.what();
  }
}

// Volume statistics are not checked by the volume reader; a volume whose value_max lies must make
// the builder fail cleanly (integer codes would otherwise index past the cursor arrays).
TEST(TreeFormat, BuilderRefusesAVolumeWhoseStatisticsDoNotCoverItsVoxels) {
  ScratchDirectory dir;
  const std::string vol = write_levels_u8(dir, "v.vol", 9, 8, 7, 20, 1);
  std::vector<uint8_t> bytes = read_bytes(vol);
  put_f64(bytes, 104, le_f64(bytes, 104) - 5);  // value_max
  reseal_volume_header(bytes);
  write_bytes(dir.path("lying.vol"), bytes);
  Volume volume(dir.path("lying.vol"));
  TreeBuildOptions o;
  o.show_progress = false;
  for (TreeVariant variant : {TreeVariant::normal, TreeVariant::ordered}) {
    o.variant = variant;
    try {
      build_tree(volume, dir.path("x.tree"), o);
      ADD_FAILURE() << "built a tree from a volume whose statistics lie";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("value_min..value_max"), std::string::npos) << e.what();
    }
    EXPECT_FALSE(std::filesystem::exists(dir.path("x.tree")));
  }
}

// A range-limited tree (flags bit 0) answers only isovalues inside [range_low, range_high].
TEST(TreeFormat, RangeLimitedTreeRecordsItsRangeAndRefusesIsovaluesOutside) {
  ScratchDirectory dir;
  const std::string vol = write_levels_u8(dir, "v.vol", 12, 10, 9, 40, 7);
  Volume volume(vol);
  TreeBuildOptions o;
  o.variant = TreeVariant::normal;
  o.range_low = 20;
  o.range_high = 30;
  o.show_progress = false;
  build_tree(volume, dir.path("r.tree"), o);
  const ParsedTree t = parse_by_hand(dir.path("r.tree"));
  EXPECT_EQ(t.flags, 1u);
  EXPECT_EQ(t.range_low, 20);
  EXPECT_EQ(t.range_high, 30);
  // Records kept: exactly the cells with max >= 20 and min <= 30.
  const Voxels vox(volume);
  uint64_t kept = 0;
  for (uint64_t z = 0; z < vox.cells(2); ++z)
    for (uint64_t y = 0; y < vox.cells(1); ++y)
      for (uint64_t x = 0; x < vox.cells(0); ++x) {
        const auto [mn, mx] = vox.cell(x, y, z);
        if (mx >= 20 && mn <= 30) ++kept;
      }
  EXPECT_EQ(t.record_count, kept);
  IntervalTree tree(dir.path("r.tree"));
  EXPECT_NO_THROW(tree.query(volume, 25, [](std::span<const ActiveCell>) {}));
  EXPECT_THROW(tree.query(volume, 12, [](std::span<const ActiveCell>) {}), Error);
  EXPECT_THROW(tree.query(volume, 30.5, [](std::span<const ActiveCell>) {}), Error);
}

}  // namespace
}  // namespace matryoshka
