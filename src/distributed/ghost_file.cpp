// Ghost files: 64-byte header, a table of parts, their voxels; CRC-32 over each (formats/partition.md).
#include "distributed/ghost_file.h"

#include <cstdint>
#include <cstring>
#include <fstream>

#include "core/byte_order.h"
#include "core/checksum.h"
#include "core/error.h"
#include "core/output_file.h"

namespace matryoshka {

namespace {
constexpr char kMagic[8] = {'M', 'A', 'T', 'R', 'Y', 'G', 'H', 'O'};
constexpr uint64_t kHeaderSize = 64, kPartSize = 48;

void encode_part(const GhostPart& p, uint8_t* out) {
  std::memset(out, 0, kPartSize);
  store_le<uint64_t>(out, p.brick);
  for (int a = 0; a < 3; ++a) store_le<uint64_t>(out + 8 + 8 * a, p.origin[a]);
  for (int a = 0; a < 3; ++a) store_le<uint32_t>(out + 32 + 4 * a, p.extent[a]);
}
}  // namespace

std::vector<uint8_t> extract_ghost_part(const Volume& volume, const GhostPart& part) {
  const BrickView b = volume.brick(part.brick);
  const uint32_t vs = voxel_size(volume.type());
  std::vector<uint8_t> out(part.voxels() * vs);
  uint8_t* dst = out.data();
  for (uint64_t z = 0; z < part.extent[2]; ++z)
    for (uint64_t y = 0; y < part.extent[1]; ++y) {
      const uint64_t lx = part.origin[0] - b.origin[0], ly = part.origin[1] + y - b.origin[1], lz = part.origin[2] + z - b.origin[2];
      const uint8_t* src = b.data + ((lz * b.extent[1] + ly) * b.extent[0] + lx) * vs;
      std::memcpy(dst, src, uint64_t(part.extent[0]) * vs);
      dst += uint64_t(part.extent[0]) * vs;
    }
  return out;
}

void write_ghost_file(const std::string& path, uint32_t block, const Volume& volume, const std::vector<GhostPart>& parts,
                      const std::vector<std::vector<uint8_t>>& voxels) {
  const uint32_t vs = voxel_size(volume.type());
  std::vector<uint8_t> table(parts.size() * kPartSize);
  uint64_t data_bytes = 0;
  for (size_t i = 0; i < parts.size(); ++i) {
    if (voxels[i].size() != parts[i].voxels() * vs) fail(path, "internal: ghost part " + std::to_string(i) + " has the wrong size");
    encode_part(parts[i], table.data() + i * kPartSize);
    data_bytes += voxels[i].size();
  }
  uint32_t data_crc = 0;
  for (const auto& v : voxels) data_crc = crc32(v.data(), v.size(), data_crc);
  uint8_t h[kHeaderSize] = {};
  std::memcpy(h, kMagic, 8);
  store_le<uint16_t>(h + 8, 1);
  store_le<uint16_t>(h + 10, 0);
  store_le<uint32_t>(h + 12, uint32_t(kHeaderSize));
  store_le<uint32_t>(h + 16, block);
  store_le<uint32_t>(h + 20, vs);
  store_le<uint64_t>(h + 24, parts.size());
  store_le<uint64_t>(h + 32, volume.fingerprint());
  store_le<uint64_t>(h + 40, data_bytes);
  store_le<uint32_t>(h + 48, crc32(table.data(), table.size()));
  store_le<uint32_t>(h + 52, data_crc);
  store_le<uint32_t>(h + 60, crc32(h, 60));
  OutputFile out(path);
  out.append(h, kHeaderSize);
  out.append(table.data(), table.size());
  for (const auto& v : voxels) out.append(v.data(), v.size());
  out.commit();
}

std::shared_ptr<BrickFence> read_ghost_file(const std::string& path, uint32_t block, const Volume& volume,
                                            const Partition& partition) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) fail(path, "cannot open block " + std::to_string(block) + "'s ghost file");
  const uint64_t size = uint64_t(in.tellg());
  const std::vector<GhostPart> expected = ghost_parts(volume.grid(), partition.blocks[block]);
  const uint32_t vs = voxel_size(volume.type());
  uint64_t expected_bytes = kHeaderSize + expected.size() * kPartSize;
  for (const GhostPart& p : expected) expected_bytes += p.voxels() * vs;
  // The expected size comes from the partition and the volume, so a bad file is never allocated for.
  if (size != expected_bytes)
    throw Error(path + ": file size: expected " + std::to_string(expected_bytes) + " bytes for block " + std::to_string(block) +
                    "'s " + std::to_string(expected.size()) + " ghost parts, found " + std::to_string(size),
                1);
  auto bytes = std::make_shared<std::vector<uint8_t>>(size);
  in.seekg(0);
  if (!in.read(reinterpret_cast<char*>(bytes->data()), std::streamsize(size))) fail(path, "read failed");
  const uint8_t* h = bytes->data();
  if (std::memcmp(h, kMagic, 8) != 0) throw Error(path + ": magic: expected MATRYGHO", 1);
  if (load_le<uint32_t>(h + 60) != crc32(h, 60)) throw Error(path + ": header_crc: mismatch (header corrupted)", 1);
  if (load_le<uint16_t>(h + 8) != 1) throw Error(path + ": version_major: expected 1", 1);
  if (load_le<uint32_t>(h + 16) != block)
    throw Error(path + ": block: expected " + std::to_string(block) + ", found " + std::to_string(load_le<uint32_t>(h + 16)), 1);
  if (load_le<uint32_t>(h + 20) != vs) throw Error(path + ": voxel_size: expected " + std::to_string(vs), 1);
  if (load_le<uint64_t>(h + 32) != volume.fingerprint())
    throw Error(path + ": volume_fingerprint: built from another volume than " + volume.path(), 1);
  if (load_le<uint64_t>(h + 24) != expected.size())
    throw Error(path + ": part_count: expected " + std::to_string(expected.size()), 1);
  const uint8_t* table = h + kHeaderSize;
  if (load_le<uint32_t>(h + 48) != crc32(table, expected.size() * kPartSize)) throw Error(path + ": table_crc: mismatch", 1);
  const uint8_t* data = table + expected.size() * kPartSize;
  if (load_le<uint32_t>(h + 52) != crc32(data, size - (data - h))) throw Error(path + ": data_crc: mismatch (voxels corrupted)", 1);
  auto fence = std::make_shared<BrickFence>();
  fence->owned = partition.brick_flags(volume.grid(), block);
  fence->owner = "rank " + std::to_string(block) + "'s block";
  uint64_t offset = 0;
  for (size_t i = 0; i < expected.size(); ++i) {
    uint8_t want[kPartSize];
    encode_part(expected[i], want);
    if (std::memcmp(want, table + i * kPartSize, kPartSize) != 0)
      throw Error(path + ": parts[" + std::to_string(i) + "]: expected brick " + std::to_string(expected[i].brick) +
                      " and the box the partition gives",
                  1);
    // Readers index a brick's view from the brick's origin (voxel v at v - origin, strides from
    // extent), so the view keeps the brick's origin and the part's strides, and `data` points
    // where the brick's origin voxel would be: every voxel of the part lands on its stored byte.
    const GhostPart& part = expected[i];
    const auto c = volume.grid().coords(part.brick);
    const auto origin = volume.grid().origin(c[0], c[1], c[2]);
    const uint64_t ex = part.extent[0], ey = part.extent[1];
    const uint64_t lead = ((part.origin[2] - origin[2]) * ey + (part.origin[1] - origin[1])) * ex + (part.origin[0] - origin[0]);
    BrickView view;
    view.data = reinterpret_cast<const uint8_t*>(reinterpret_cast<uintptr_t>(data + offset) - lead * vs);
    view.origin = origin;
    view.extent = part.extent;
    view.keep_alive = bytes;
    fence->ghosts.emplace(expected[i].brick, view);
    offset += expected[i].voxels() * vs;
  }
  return fence;
}

}  // namespace matryoshka
