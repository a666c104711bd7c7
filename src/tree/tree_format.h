// The on-disk layout of an interval tree file (formats/tree.md): header, section table, node and
// bucket records. Reader and writer share these definitions.
#pragma once
#include <array>
#include <cstdint>
#include <string>

#include "volume/volume_format.h"

namespace matryoshka {

constexpr char kTreeMagic[8] = {'M', 'A', 'T', 'R', 'Y', 'T', 'R', 'E'};
constexpr uint16_t kTreeVersionMajor = 1;
constexpr uint16_t kTreeVersionMinor = 1;  // 1.1 added the compact variant
constexpr uint32_t kTreeHeaderSize = 512;
constexpr uint32_t kTreeChunkBytes = 1u << 20;  // big sections carry one CRC per chunk
constexpr uint32_t kNodeRecordSize = 64;
constexpr uint32_t kBucketRecordSize = 16;
constexpr uint32_t kOrderBytes = 3;  // eight 3-bit cell indices
constexpr uint32_t kSectionPadding = 8;  // zero bytes after each reference array, for 8-byte loads

enum class TreeVariant : uint32_t { normal = 1, grouped = 2, ordered = 3, compact = 4 };
// Compact trees index metacells of E x E x E cells, E a power of two in this range and at most the
// volume's brick edge (so a metacell's cells lie in one brick).
constexpr uint32_t kMinMetacellEdge = 4, kMaxMetacellEdge = 64, kDefaultMetacellEdge = 8;
constexpr bool valid_metacell_edge(uint32_t e) {
  return e >= kMinMetacellEdge && e <= kMaxMetacellEdge && (e & (e - 1)) == 0;
}
const char* tree_variant_name(TreeVariant variant);
bool parse_tree_variant(const std::string& name, TreeVariant& out);

enum TreeSection : int {
  kSectionNodes = 0, kSectionBuckets, kSectionBoundaries, kSectionChunkCrcs,
  kSectionLowRefs, kSectionHighRefs, kSectionLowOrders, kSectionHighOrders, kSectionCount
};
const char* tree_section_name(int section);
constexpr int kFirstChunkedSection = kSectionLowRefs;

constexpr uint32_t kTreeFlagRangeLimited = 1u << 0;
constexpr uint32_t kVolumeNameBytes = 128;  // UTF-8, zero-padded; longer names are not stored

struct SectionEntry {
  uint64_t offset = 0;
  uint64_t bytes = 0;
  uint32_t crc = 0;  // whole-section CRC for the small sections; 0 for chunked ones
};

struct TreeHeader {
  uint16_t version_major = kTreeVersionMajor, version_minor = kTreeVersionMinor;
  TreeVariant variant = TreeVariant::normal;
  uint32_t ref_bytes = 4;
  VoxelType voxel_type = VoxelType::u8;
  uint32_t code_mode = 0;  // 0 integer codes, 1 boundary codes
  int64_t code_offset = 0;
  uint32_t code_count = 1;
  uint32_t chunk_bytes = kTreeChunkBytes;
  Dims dims{1, 1, 1};  // the volume's voxel dims
  uint64_t volume_fingerprint = 0;
  uint64_t volume_file_size = 0;
  std::string volume_name;  // file name of the volume (no directory), so `query TREE` can find it
  uint64_t record_count = 0;  // cells (normal), 2x2x2 groups (grouped, ordered) or metacells (compact)
  uint32_t metacell_edge = 0;  // compact: cells per metacell edge; 0 for the other variants
  uint64_t node_count = 0;
  double range_low = 0, range_high = 0;  // isovalues the tree answers
  std::array<uint8_t, 3> coordinate_bits{1, 1, 1};
  uint32_t flags = 0;
  uint64_t file_size = 0;
  std::array<SectionEntry, kSectionCount> sections{};
};

// Node p (code c = p - 1) of the implicit in-order tree: its entries are [start, start + count) of
// both reference arrays. The low list is sorted by lower code ascending, the high list by upper code
// descending; buckets summarise each list (see formats/tree.md).
struct NodeRecord {
  uint64_t start = 0, count = 0;
  uint64_t low_bucket_begin = 0, high_bucket_begin = 0;
  uint32_t low_bucket_count = 0, high_bucket_count = 0;
  uint64_t constant_begin = 0;  // low-list position (relative) of entries with lower = upper = c
  uint64_t constant_count = 0;
};
// Entries [previous end, end) of a list have codes in [first_code, last_code].
struct BucketRecord {
  uint32_t first_code = 0, last_code = 0;
  uint64_t end = 0;  // relative to the node's start
};

void encode_tree_header(const TreeHeader& header, uint8_t out[kTreeHeaderSize]);
TreeHeader decode_tree_header(const uint8_t* bytes, uint64_t available, const std::string& file);
void encode_node(const NodeRecord& node, uint8_t* out);
NodeRecord decode_node(const uint8_t* in);
void encode_bucket(const BucketRecord& bucket, uint8_t* out);
BucketRecord decode_bucket(const uint8_t* in);

// Geometry shared by builder and reader.
struct TreeGeometry {
  Dims record_dims{0, 0, 0};  // cells or groups per axis
  std::array<uint8_t, 3> bits{1, 1, 1};
  uint32_t ref_bytes = 4;
  uint32_t record_edge = 1;  // cells per record along each axis: 1, 2 or the metacell edge
  static TreeGeometry make(const Dims& voxel_dims, TreeVariant variant, uint32_t metacell_edge = 0);
  uint64_t pack(uint64_t x, uint64_t y, uint64_t z) const {
    return x | (y << bits[0]) | (z << (bits[0] + bits[1]));
  }
};

}  // namespace matryoshka
