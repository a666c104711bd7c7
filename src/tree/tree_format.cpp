// Tree header encoding and validation.
#include "tree/tree_format.h"

#include <cmath>
#include <cstdio>
#include <cstring>

#include "core/byte_order.h"
#include "core/checksum.h"
#include "core/error.h"

namespace matryoshka {

const char* tree_variant_name(TreeVariant variant) {
  switch (variant) {
    case TreeVariant::normal: return "normal";
    case TreeVariant::grouped: return "grouped";
    case TreeVariant::ordered: return "ordered";
    case TreeVariant::compact: return "compact";
  }
  return "?";
}

bool parse_tree_variant(const std::string& name, TreeVariant& out) {
  if (name == "normal") out = TreeVariant::normal;
  else if (name == "grouped") out = TreeVariant::grouped;
  else if (name == "ordered") out = TreeVariant::ordered;
  else if (name == "compact") out = TreeVariant::compact;
  else return false;
  return true;
}

const char* tree_section_name(int section) {
  static const char* names[kSectionCount] = {"nodes", "buckets", "boundaries", "chunk_crcs",
                                             "low_refs", "high_refs", "low_orders", "high_orders"};
  return section >= 0 && section < kSectionCount ? names[section] : "?";
}

TreeGeometry TreeGeometry::make(const Dims& voxel_dims, TreeVariant variant, uint32_t metacell_edge) {
  TreeGeometry g;
  g.record_edge = variant == TreeVariant::normal ? 1 : variant == TreeVariant::compact ? std::max(metacell_edge, 1u) : 2;
  uint32_t total = 0;
  for (int a = 0; a < 3; ++a) {
    const uint64_t cells = voxel_dims[a] - 1;
    g.record_dims[a] = (cells + g.record_edge - 1) / g.record_edge;
    const uint64_t largest = g.record_dims[a] > 0 ? g.record_dims[a] - 1 : 0;
    uint8_t bits = 1;
    while (bits < 63 && (largest >> bits) != 0) ++bits;
    g.bits[a] = bits;
    total += bits;
  }
  g.ref_bytes = std::max<uint32_t>(4, (total + 7) / 8);
  return g;
}

namespace {
enum : uint32_t {
  kOffMagic = 0, kOffMajor = 8, kOffMinor = 10, kOffHeaderSize = 12, kOffVariant = 16, kOffRefBytes = 20,
  kOffVoxelType = 24, kOffCodeMode = 28, kOffCodeOffset = 32, kOffCodeCount = 40, kOffChunkBytes = 44,
  kOffDims = 48, kOffFingerprint = 72, kOffVolumeSize = 80, kOffRecords = 88, kOffNodes = 96,
  kOffRangeLow = 104, kOffRangeHigh = 112, kOffBits = 120, kOffBitsReserved = 123, kOffFlags = 124,
  kOffFileSize = 128, kOffReserved0 = 136, kOffSections = 144, kSectionEntrySize = 24,
  kOffVolumeName = kOffSections + kSectionCount * kSectionEntrySize,
  kOffMetacellEdge = kOffVolumeName + kVolumeNameBytes, kOffReserved = kOffMetacellEdge + 4, kOffHeaderCrc = 508,
};
std::string str(uint64_t v) { return std::to_string(v); }
}  // namespace

void encode_tree_header(const TreeHeader& h, uint8_t out[kTreeHeaderSize]) {
  std::memset(out, 0, kTreeHeaderSize);
  std::memcpy(out, kTreeMagic, 8);
  store_le<uint16_t>(out + kOffMajor, h.version_major);
  store_le<uint16_t>(out + kOffMinor, h.version_minor);
  store_le<uint32_t>(out + kOffHeaderSize, kTreeHeaderSize);
  store_le<uint32_t>(out + kOffVariant, uint32_t(h.variant));
  store_le<uint32_t>(out + kOffRefBytes, h.ref_bytes);
  store_le<uint32_t>(out + kOffVoxelType, uint32_t(h.voxel_type));
  store_le<uint32_t>(out + kOffCodeMode, h.code_mode);
  store_le<int64_t>(out + kOffCodeOffset, h.code_offset);
  store_le<uint32_t>(out + kOffCodeCount, h.code_count);
  store_le<uint32_t>(out + kOffChunkBytes, h.chunk_bytes);
  for (int a = 0; a < 3; ++a) store_le<uint64_t>(out + kOffDims + 8 * a, h.dims[a]);
  store_le<uint64_t>(out + kOffFingerprint, h.volume_fingerprint);
  store_le<uint64_t>(out + kOffVolumeSize, h.volume_file_size);
  store_le<uint64_t>(out + kOffRecords, h.record_count);
  store_le<uint64_t>(out + kOffNodes, h.node_count);
  store_le<double>(out + kOffRangeLow, h.range_low);
  store_le<double>(out + kOffRangeHigh, h.range_high);
  for (int a = 0; a < 3; ++a) out[kOffBits + a] = h.coordinate_bits[a];
  store_le<uint32_t>(out + kOffFlags, h.flags);
  store_le<uint64_t>(out + kOffFileSize, h.file_size);
  store_le<uint32_t>(out + kOffMetacellEdge, h.metacell_edge);
  if (h.volume_name.size() < kVolumeNameBytes) std::memcpy(out + kOffVolumeName, h.volume_name.data(), h.volume_name.size());
  for (int s = 0; s < kSectionCount; ++s) {
    uint8_t* e = out + kOffSections + s * kSectionEntrySize;
    store_le<uint64_t>(e, h.sections[s].offset);
    store_le<uint64_t>(e + 8, h.sections[s].bytes);
    store_le<uint32_t>(e + 16, h.sections[s].crc);
  }
  store_le<uint32_t>(out + kOffHeaderCrc, crc32(out, kOffHeaderCrc));
}

TreeHeader decode_tree_header(const uint8_t* p, uint64_t available, const std::string& file) {
  if (available < kTreeHeaderSize)
    fail_format(file, "header", 0, str(kTreeHeaderSize) + " bytes", str(available) + " bytes (too short to be a tree)");
  if (std::memcmp(p, kTreeMagic, 8) != 0) fail_format(file, "magic", 0, "\"MATRYTRE\"", "other bytes (not a Matryoshka tree)");
  TreeHeader h;
  h.version_major = load_le<uint16_t>(p + kOffMajor);
  h.version_minor = load_le<uint16_t>(p + kOffMinor);
  if (h.version_major != kTreeVersionMajor)
    fail_format(file, "version_major", kOffMajor, str(kTreeVersionMajor), str(h.version_major));
  if (load_le<uint32_t>(p + kOffHeaderSize) != kTreeHeaderSize)
    fail_format(file, "header_size", kOffHeaderSize, str(kTreeHeaderSize), str(load_le<uint32_t>(p + kOffHeaderSize)));
  const uint32_t stored_crc = load_le<uint32_t>(p + kOffHeaderCrc);
  if (stored_crc != crc32(p, kOffHeaderCrc))
    fail_format(file, "header_crc", kOffHeaderCrc, "CRC-32 of bytes 0..507", "a mismatch (header corrupted)");
  const uint32_t variant = load_le<uint32_t>(p + kOffVariant);
  if (variant < 1 || variant > 4) fail_format(file, "variant", kOffVariant, "1..4", str(variant));
  h.variant = TreeVariant(variant);
  if (h.variant == TreeVariant::compact && h.version_minor < 1)
    fail_format(file, "version_minor", kOffMinor, "at least 1 for a compact tree", str(h.version_minor));
  // Bytes 464..467 were reserved in minor 0; from minor 1 they hold metacell_edge.
  h.metacell_edge = h.version_minor >= 1 ? load_le<uint32_t>(p + kOffMetacellEdge) : 0;
  if (h.variant == TreeVariant::compact) {
    if (!valid_metacell_edge(h.metacell_edge))
      fail_format(file, "metacell_edge", kOffMetacellEdge,
                  "a power of two in " + str(kMinMetacellEdge) + ".." + str(kMaxMetacellEdge) + " for a compact tree",
                  str(h.metacell_edge));
  } else if (h.metacell_edge != 0) {
    fail_format(file, "metacell_edge", kOffMetacellEdge, "0 unless the tree is compact", str(h.metacell_edge));
  }
  h.ref_bytes = load_le<uint32_t>(p + kOffRefBytes);
  const uint32_t type = load_le<uint32_t>(p + kOffVoxelType);
  if (!is_valid_voxel_type(type)) fail_format(file, "voxel_type", kOffVoxelType, "1..5", str(type));
  h.voxel_type = VoxelType(type);
  h.code_mode = load_le<uint32_t>(p + kOffCodeMode);
  if (h.code_mode > 1) fail_format(file, "code_mode", kOffCodeMode, "0 or 1", str(h.code_mode));
  if ((h.code_mode == 1) != is_float_type(h.voxel_type))
    fail_format(file, "code_mode", kOffCodeMode, "1 for float volumes, 0 for integer ones", str(h.code_mode));
  h.code_offset = load_le<int64_t>(p + kOffCodeOffset);
  h.code_count = load_le<uint32_t>(p + kOffCodeCount);
  if (h.code_count < 1 || h.code_count > 65536) fail_format(file, "code_count", kOffCodeCount, "1..65536", str(h.code_count));
  h.chunk_bytes = load_le<uint32_t>(p + kOffChunkBytes);
  if (h.chunk_bytes < 4096 || (h.chunk_bytes & (h.chunk_bytes - 1)))
    fail_format(file, "chunk_bytes", kOffChunkBytes, "a power of two >= 4096", str(h.chunk_bytes));
  for (int a = 0; a < 3; ++a) {
    h.dims[a] = load_le<uint64_t>(p + kOffDims + 8 * a);
    if (h.dims[a] < 1 || h.dims[a] > kMaxAxis)
      fail_format(file, "dims", kOffDims + 8 * a, "1..2^31-1", str(h.dims[a]));
  }
  h.volume_fingerprint = load_le<uint64_t>(p + kOffFingerprint);
  h.volume_file_size = load_le<uint64_t>(p + kOffVolumeSize);
  {
    const char* name = reinterpret_cast<const char*>(p + kOffVolumeName);
    size_t n = 0;
    while (n < kVolumeNameBytes && name[n]) ++n;
    if (n == kVolumeNameBytes) fail_format(file, "volume_name", kOffVolumeName, "a zero-terminated name", "no terminator");
    for (size_t i = n; i < kVolumeNameBytes; ++i)
      if (name[i] != 0) fail_format(file, "volume_name", kOffVolumeName + i, "zero padding", "non-zero");
    h.volume_name.assign(name, n);
    if (h.volume_name.find('/') != std::string::npos)
      fail_format(file, "volume_name", kOffVolumeName, "a file name without '/'", h.volume_name);
  }
  h.record_count = load_le<uint64_t>(p + kOffRecords);
  h.node_count = load_le<uint64_t>(p + kOffNodes);
  if (h.node_count != h.code_count) fail_format(file, "node_count", kOffNodes, str(h.code_count) + " (= code_count)", str(h.node_count));
  h.range_low = load_le<double>(p + kOffRangeLow);
  h.range_high = load_le<double>(p + kOffRangeHigh);
  if (!(std::isfinite(h.range_low) && std::isfinite(h.range_high) && h.range_low <= h.range_high))
    fail_format(file, "range", kOffRangeLow, "finite low <= high", "other values");
  for (int a = 0; a < 3; ++a) h.coordinate_bits[a] = p[kOffBits + a];
  const TreeGeometry g = TreeGeometry::make(h.dims, h.variant, h.metacell_edge);
  for (int a = 0; a < 3; ++a)
    if (h.coordinate_bits[a] != g.bits[a])
      fail_format(file, "coordinate_bits", kOffBits + a, str(g.bits[a]), str(h.coordinate_bits[a]));
  const uint32_t total_bits = uint32_t(g.bits[0]) + g.bits[1] + g.bits[2];
  if (total_bits > 64)
    fail_format(file, "coordinate_bits", kOffBits, "at most 64 bits in all (references of at most 8 bytes)",
                str(total_bits) + " bits");
  if (h.ref_bytes != g.ref_bytes) fail_format(file, "ref_bytes", kOffRefBytes, str(g.ref_bytes), str(h.ref_bytes));
  // The product of the record dims can exceed 2^64 - 1: saturate instead of wrapping.
  uint64_t max_records = 1;
  for (int a = 0; a < 3; ++a)
    if (__builtin_mul_overflow(max_records, g.record_dims[a], &max_records)) max_records = UINT64_MAX;
  if (h.record_count > max_records)
    fail_format(file, "record_count", kOffRecords, "at most " + str(max_records), str(h.record_count));
  if (h.version_minor <= kTreeVersionMinor && p[kOffBitsReserved] != 0)
    fail_format(file, "reserved", kOffBitsReserved, "0", "non-zero");
  h.flags = load_le<uint32_t>(p + kOffFlags);
  if (h.flags & ~kTreeFlagRangeLimited) fail_format(file, "flags", kOffFlags, "only bit 0", str(h.flags));
  h.file_size = load_le<uint64_t>(p + kOffFileSize);
  if (h.file_size != available)
    fail_format(file, "file_size", kOffFileSize, str(h.file_size) + " bytes on disk", str(available) + " (file truncated or extended)");
  if (h.record_count > available / h.ref_bytes)  // each reference array lies inside the file
    fail_format(file, "record_count", kOffRecords, "at most " + str(available / h.ref_bytes) + " (file size / ref_bytes)",
                str(h.record_count));
  // Reserved space must be zero in files of this minor version; later minors may use it.
  if (h.version_minor <= kTreeVersionMinor) {
    for (uint32_t i = kOffReserved0; i < kOffSections; ++i)
      if (p[i] != 0) fail_format(file, "reserved", i, "0", "non-zero");
    for (uint32_t i = h.version_minor >= 1 ? uint32_t(kOffReserved) : uint32_t(kOffMetacellEdge); i < kOffHeaderCrc; ++i)
      if (p[i] != 0) fail_format(file, "reserved", i, "0", "non-zero");
  }
  // Every section must lie inside the file and have the size the counts imply.
  const bool ordered = h.variant == TreeVariant::ordered;
  const uint64_t refs = h.record_count * h.ref_bytes + kSectionPadding;
  const uint64_t orders = ordered ? h.record_count * kOrderBytes + kSectionPadding : 0;
  for (int s = 0; s < kSectionCount; ++s) {
    const uint8_t* e = p + kOffSections + s * kSectionEntrySize;
    SectionEntry& section = h.sections[s];
    section.offset = load_le<uint64_t>(e);
    section.bytes = load_le<uint64_t>(e + 8);
    section.crc = load_le<uint32_t>(e + 16);
    const std::string field = std::string("section.") + tree_section_name(s);
    if (h.version_minor <= kTreeVersionMinor && load_le<uint32_t>(e + 20) != 0) fail_format(file, field + ".reserved", kOffSections + s * kSectionEntrySize + 20, "0", "non-zero");
    if (section.offset % 64 != 0 || section.offset < kTreeHeaderSize || section.offset > available ||
        section.bytes > available - section.offset)
      fail_format(file, field, kOffSections + s * kSectionEntrySize, "a 64-byte aligned range inside the file",
                  "offset " + str(section.offset) + " + " + str(section.bytes) + " bytes");
    uint64_t expected = 0;
    bool check = true;
    switch (s) {
      case kSectionNodes: expected = h.node_count * kNodeRecordSize; break;
      case kSectionBuckets: check = section.bytes % kBucketRecordSize == 0; expected = section.bytes; break;
      case kSectionBoundaries: expected = h.code_mode == 1 ? uint64_t(h.code_count) * 8 : 0; break;
      case kSectionChunkCrcs: {
        uint64_t chunks = 0;
        for (uint64_t bytes : {refs, refs, orders, orders}) chunks += (bytes + h.chunk_bytes - 1) / h.chunk_bytes;
        expected = chunks * 4;
        break;
      }
      case kSectionLowRefs: case kSectionHighRefs: expected = refs; break;
      default: expected = orders; break;
    }
    if (!check || section.bytes != expected)
      fail_format(file, field + ".bytes", kOffSections + s * kSectionEntrySize + 8, str(expected), str(section.bytes));
  }
  return h;
}

void encode_node(const NodeRecord& n, uint8_t* out) {
  store_le<uint64_t>(out, n.start);
  store_le<uint64_t>(out + 8, n.count);
  store_le<uint64_t>(out + 16, n.low_bucket_begin);
  store_le<uint64_t>(out + 24, n.high_bucket_begin);
  store_le<uint32_t>(out + 32, n.low_bucket_count);
  store_le<uint32_t>(out + 36, n.high_bucket_count);
  store_le<uint64_t>(out + 40, n.constant_begin);
  store_le<uint64_t>(out + 48, n.constant_count);
  store_le<uint64_t>(out + 56, 0);
}

NodeRecord decode_node(const uint8_t* in) {
  NodeRecord n;
  n.start = load_le<uint64_t>(in);
  n.count = load_le<uint64_t>(in + 8);
  n.low_bucket_begin = load_le<uint64_t>(in + 16);
  n.high_bucket_begin = load_le<uint64_t>(in + 24);
  n.low_bucket_count = load_le<uint32_t>(in + 32);
  n.high_bucket_count = load_le<uint32_t>(in + 36);
  n.constant_begin = load_le<uint64_t>(in + 40);
  n.constant_count = load_le<uint64_t>(in + 48);
  return n;
}

void encode_bucket(const BucketRecord& b, uint8_t* out) {
  store_le<uint32_t>(out, b.first_code);
  store_le<uint32_t>(out + 4, b.last_code);
  store_le<uint64_t>(out + 8, b.end);
}

BucketRecord decode_bucket(const uint8_t* in) {
  BucketRecord b;
  b.first_code = load_le<uint32_t>(in);
  b.last_code = load_le<uint32_t>(in + 4);
  b.end = load_le<uint64_t>(in + 8);
  return b;
}

}  // namespace matryoshka
