// read_region against the array the volume was written from: odd shapes, boxes crossing bricks,
// raw and zstd bricks; the bricks it reads are those the box meets, counted independently.
#include <gtest/gtest.h>

#include <cstring>
#include <random>
#include <set>
#include <vector>

#include "core/error.h"
#include "test_support.h"
#include "volume/volume.h"
#include "volume/volume_region.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;

TEST(VolumeRegion, MatchesSourceArrayForBoxesCrossingBricks) {
  ScratchDirectory dir;
  const Dims dims{13, 9, 11};
  std::vector<uint16_t> source(dims[0] * dims[1] * dims[2]);
  std::mt19937 rng(7);
  for (auto& v : source) v = uint16_t(rng());
  for (BrickEncoding encoding : {BrickEncoding::raw, BrickEncoding::zstd}) {
    VolumeDescription d;
    d.dims = dims;
    d.type = VoxelType::u16;
    d.brick_edge = 4;
    d.encoding = encoding;
    const std::string path = dir.path(encoding == BrickEncoding::raw ? "raw.vol" : "zstd.vol");
    write_volume(path, d, source.data());
    std::uniform_int_distribution<uint64_t> pick(0, 1000);
    for (int trial = 0; trial < 200; ++trial) {
      Volume volume(path);
      VoxelBox box;
      for (int a = 0; a < 3; ++a) {
        uint64_t p = pick(rng) % (dims[a] + 1), q = pick(rng) % (dims[a] + 1);
        if (p > q) std::swap(p, q);
        box.begin[a] = p;
        box.end[a] = q;
      }
      if (trial == 0) box = VoxelBox{{0, 0, 0}, {dims[0], dims[1], dims[2]}};
      std::vector<uint16_t> out(box.voxels(), 0xDEAD);
      read_region(volume, box, out.data());
      uint64_t k = 0;
      for (uint64_t z = box.begin[2]; z < box.end[2]; ++z)
        for (uint64_t y = box.begin[1]; y < box.end[1]; ++y)
          for (uint64_t x = box.begin[0]; x < box.end[0]; ++x, ++k)
            ASSERT_EQ(out[k], source[(z * dims[1] + y) * dims[0] + x]) << x << " " << y << " " << z;
      // Independently: the bricks owning a voxel of the box. Brick b along an axis owns voxels
      // [4b, 4b+4), the last brick (index (dim-2)/4) also the top voxel.
      std::set<uint64_t> expected;
      const uint64_t counts[3] = {(dims[0] - 1 + 3) / 4, (dims[1] - 1 + 3) / 4, (dims[2] - 1 + 3) / 4};
      for (uint64_t z = box.begin[2]; z < box.end[2]; ++z)
        for (uint64_t y = box.begin[1]; y < box.end[1]; ++y)
          for (uint64_t x = box.begin[0]; x < box.end[0]; ++x) {
            const uint64_t bx = std::min(x / 4, counts[0] - 1), by = std::min(y / 4, counts[1] - 1),
                           bz = std::min(z / 4, counts[2] - 1);
            expected.insert(bx + counts[0] * (by + counts[1] * bz));
          }
      const auto bricks = region_bricks(volume, box);
      EXPECT_EQ(std::set<uint64_t>(bricks.begin(), bricks.end()), expected);
      uint64_t stored = 0;
      for (uint64_t b : expected) stored += volume.brick_entry(b).stored_bytes;
      EXPECT_EQ(volume.bricks_touched(), expected.size());
      EXPECT_EQ(volume.bytes_touched(), stored);
    }
  }
}

TEST(VolumeRegion, RefusesBoxesOutsideTheVolume) {
  ScratchDirectory dir;
  std::vector<uint8_t> source(5 * 6 * 7, 3);
  VolumeDescription d;
  d.dims = {5, 6, 7};
  write_volume(dir.path("v.vol"), d, source.data());
  Volume volume(dir.path("v.vol"));
  uint8_t sink[256];
  EXPECT_THROW(read_region(volume, VoxelBox{{0, 0, 0}, {6, 1, 1}}, sink), Error);
  EXPECT_THROW(read_region(volume, VoxelBox{{3, 0, 0}, {2, 1, 1}}, sink), Error);
  try {
    read_region(volume, VoxelBox{{0, 0, 0}, {1, 1, 8}}, sink);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("region z [0, 8) is not inside [0, 7)"), std::string::npos) << e.what();
  }
  read_region(volume, VoxelBox{{2, 2, 2}, {2, 5, 5}}, sink);  // empty box: nothing read
  EXPECT_EQ(volume.bricks_touched(), 0u);
}

}  // namespace
}  // namespace matryoshka
