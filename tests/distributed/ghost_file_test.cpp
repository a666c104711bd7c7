// Ghost files (formats/partition.md) against the volume they were cut from: the fence's views give
// back, at brick indexing (v - origin, strides from extent, as the cell shader reads them), the
// very voxels Volume::voxel reads; a file that does not match is refused naming the field.
#include <gtest/gtest.h>

#include <fstream>

#include "core/error.h"
#include "distributed/ghost_file.h"
#include "test_support.h"

namespace matryoshka {
namespace {

using testing::run_cli;
using testing::ScratchDirectory;

TEST(GhostFile, ViewsServeTheOwnersVoxelsAndBadFilesAreRefused) {
  ScratchDirectory dir;
  const std::string path = dir.path("v.vol");
  ASSERT_EQ(run_cli("generate noise --dims 45 38 29 --brick 8 --type u16 -o " + path).exit_code, 0);
  const Volume volume(path);
  const Partition partition = split_bricks(volume.grid(), 5);
  for (uint32_t r = 0; r < partition.ranks; ++r) {
    const std::vector<GhostPart> parts = ghost_parts(volume.grid(), partition.blocks[r]);
    std::vector<std::vector<uint8_t>> voxels;
    for (const GhostPart& p : parts) voxels.push_back(extract_ghost_part(volume, p));
    const std::string ghost = dir.path("g" + std::to_string(r));
    write_ghost_file(ghost, r, volume, parts, voxels);
    const auto fence = read_ghost_file(ghost, r, volume, partition);
    ASSERT_EQ(fence->ghosts.size(), parts.size());
    for (const GhostPart& p : parts) {
      const BrickView& view = fence->ghosts.at(p.brick);
      const uint16_t* data = reinterpret_cast<const uint16_t*>(view.data);
      for (uint64_t z = p.origin[2]; z < p.origin[2] + p.extent[2]; ++z)
        for (uint64_t y = p.origin[1]; y < p.origin[1] + p.extent[1]; ++y)
          for (uint64_t x = p.origin[0]; x < p.origin[0] + p.extent[0]; ++x) {
            const uint64_t i = ((z - view.origin[2]) * view.extent[1] + (y - view.origin[1])) * view.extent[0] + (x - view.origin[0]);
            ASSERT_EQ(double(data[i]), volume.voxel(x, y, z)) << "block " << r << " voxel " << x << "," << y << "," << z;
          }
    }
    // The fenced volume refuses a brick that is neither its own nor a ghost.
    Volume fenced(path);
    fenced.set_fence(fence);
    for (uint64_t b = 0; b < volume.grid().brick_count(); ++b)
      if (!fence->owned[b] && !fence->ghosts.count(b)) {
        EXPECT_THROW(fenced.brick(b), Error);
        break;
      }
  }
  // Damage: a flipped voxel, a cut file, the wrong block.
  const std::string ghost = dir.path("g1");
  std::string bytes;
  {
    std::ifstream in(ghost, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  auto expect_refused = [&](const std::string& content, uint32_t block, const std::string& mention) {
    const std::string bad = dir.path("bad");
    std::ofstream(bad, std::ios::binary | std::ios::trunc).write(content.data(), std::streamsize(content.size()));
    try {
      read_ghost_file(bad, block, volume, partition);
      ADD_FAILURE() << "accepted; expected " << mention;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(mention), std::string::npos) << e.what();
    }
  };
  std::string flipped = bytes;
  flipped.back() ^= 1;
  expect_refused(flipped, 1, "data_crc");
  expect_refused(bytes.substr(0, bytes.size() - 2), 1, "file size");
  std::string header = bytes;
  header[30] ^= 1;
  expect_refused(header, 1, "header_crc");
  expect_refused(bytes, 2, dir.path("bad") + ": ");  // block 1's file as block 2's: its size or its block field
}

}  // namespace
}  // namespace matryoshka
