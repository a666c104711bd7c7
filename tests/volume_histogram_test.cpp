// The viewer's histogram against a plain loop over every voxel, and its sampling bound.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "test_support.h"
#include "volume/volume.h"
#include "volume/volume_histogram.h"
#include "volume/volume_writer.h"

namespace matryoshka {
namespace {

TEST(VolumeHistogram, CountsEveryVoxelOnceLikeAPlainLoop) {
  testing::ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {45, 33, 70};  // odd sizes: partial bricks, aprons on every side
  d.type = VoxelType::u16;
  d.brick_edge = 16;
  std::vector<uint16_t> voxels(d.dims[0] * d.dims[1] * d.dims[2]);
  std::mt19937 rng(7);
  for (auto& v : voxels) v = uint16_t(rng() % 5000);
  {
    VolumeWriter w(dir.path("h.vol"), d);
    w.write_slices(voxels.data(), d.dims[2]);
    w.finish();
  }
  Volume volume(dir.path("h.vol"));
  const uint32_t bins = 50;
  const VolumeHistogram h = compute_histogram(volume, bins);
  EXPECT_FALSE(h.sampled());
  EXPECT_EQ(h.voxels, voxels.size());
  std::vector<uint64_t> expected(bins, 0);
  const double lo = volume.header().value_min, hi = volume.header().value_max, width = (hi - lo) / bins;
  for (uint16_t v : voxels) expected[std::min<uint64_t>(bins - 1, uint64_t((v - lo) / width))]++;
  EXPECT_EQ(h.counts, expected);
}

TEST(VolumeHistogram, SamplesWholeBricksWithinTheBudget) {
  testing::ScratchDirectory dir;
  VolumeDescription d;
  d.dims = {128, 128, 128};
  d.brick_edge = 16;
  std::vector<uint8_t> voxels(d.dims[0] * d.dims[1] * d.dims[2]);
  for (size_t i = 0; i < voxels.size(); ++i) voxels[i] = uint8_t(i * 2654435761u >> 24);
  {
    VolumeWriter w(dir.path("s.vol"), d);
    w.write_slices(voxels.data(), d.dims[2]);
    w.finish();
  }
  Volume volume(dir.path("s.vol"));
  const VolumeHistogram h = compute_histogram(volume, 16, 40 * 4096);  // room for 40 of the 512 bricks
  EXPECT_TRUE(h.sampled());
  EXPECT_EQ(h.bricks_total, 512u);
  EXPECT_LE(h.bricks_read, 41u);
  EXPECT_GE(h.bricks_read, 39u);
  EXPECT_EQ(h.voxels, h.bricks_read * 4096);
  EXPECT_LE(volume.bricks_touched(), h.bricks_read);
  uint64_t total = 0;
  for (uint64_t c : h.counts) total += c;
  EXPECT_EQ(total, h.voxels);
}

}  // namespace
}  // namespace matryoshka
