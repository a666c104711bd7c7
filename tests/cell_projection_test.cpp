// Binning's pixel boxes (render/cell_projection.h): every build the CPU runs gives the same boxes,
// and each box is the set of pixel centres within the cell's projected extent, checked pixel by
// pixel against that extent computed in long double from the camera's own screen mapping.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "render/camera.h"
#include "render/cell_projection.h"
#include "render/cube_hull.h"
#include "render/pixel_batch.h"

namespace matryoshka {
namespace {

using Box = std::array<int32_t, 4>;

// The boxes of every build, after checking they agree with the baseline's bit for bit.
std::vector<Box> boxes_of_every_build(const CellProjection& p, const std::vector<CellVisit>& cells, uint64_t& empty) {
  std::vector<Box> baseline(cells.size()), other(cells.size());
  empty = project_cells_baseline(p, cells.data(), cells.size(), baseline.data());
  if (pixel_batch_has_avx2()) {
    EXPECT_EQ(project_cells_avx2(p, cells.data(), cells.size(), other.data()), empty);
    EXPECT_EQ(other, baseline);
  }
  if (pixel_batch_has_avx512()) {
    EXPECT_EQ(project_cells_avx512(p, cells.data(), cells.size(), other.data()), empty);
    EXPECT_EQ(other, baseline);
  }
  EXPECT_EQ(project_cells(p, cells.data(), cells.size(), other.data()), empty);
  EXPECT_EQ(other, baseline);
  return baseline;
}

TEST(CellProjection, EveryBuildGivesThePixelCentresOfTheCellsExtent) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1, 1);
  const Dims dims{60, 40, 30};
  uint64_t boxes = 0, empties = 0, wide = 0;
  for (int trial = 0; trial < 200; ++trial) {
    CameraSpec spec;
    spec.width = 16 + rng() % 300;
    spec.height = 16 + rng() % 300;
    spec.azimuth = trial % 5 == 0 ? 90.0 * (rng() % 4) : 180 * u(rng);
    spec.elevation = trial % 5 == 0 ? (rng() % 2 ? 0.0 : 90.0) : 89 * u(rng);
    spec.zoom = std::exp(2.5 * u(rng));  // cells from a twentieth of a pixel to tens of pixels
    const Camera camera = make_camera(spec, dims, {1, 1, 1});
    const CubeHull hull = project_unit_cube(camera);
    const CellProjection p(camera, hull);
    std::vector<CellVisit> cells(1 + rng() % 300);  // lengths that leave lanes over
    // Mostly where the zoomed view looks (about the volume's centre), some anywhere.
    for (CellVisit& c : cells) {
      uint32_t v[3];
      for (int a = 0; a < 3; ++a) {
        const double half = std::min(0.5, 0.7 / spec.zoom) * double(dims[a] - 1);
        const double x = rng() % 4 ? 0.5 * double(dims[a] - 1) + half * u(rng) : (dims[a] - 1) * 0.5 * (u(rng) + 1);
        v[a] = uint32_t(std::clamp(x, 0.0, double(dims[a] - 2)));
      }
      c = {v[0], v[1], v[2], 1};
    }
    uint64_t empty = 0;
    const std::vector<Box> got = boxes_of_every_build(p, cells, empty);
    uint64_t counted = 0;
    for (size_t k = 0; k < cells.size(); ++k) {
      // The extent [lo, hi] of the cell's projection on each screen axis, in long double.
      const long double corner[3] = {(long double)cells[k].x, (long double)cells[k].y, (long double)cells[k].z};
      long double lo[2], hi[2];
      const Vec3 axes[2] = {camera.screen_x, camera.screen_y};
      const double hull_min[2] = {hull.min_a, hull.min_b}, hull_max[2] = {hull.max_a, hull.max_b};
      const double origin[2] = {camera.screen_a({0, 0, 0}), camera.screen_b({0, 0, 0})};
      for (int axis = 0; axis < 2; ++axis) {
        long double s = origin[axis];
        for (int i = 0; i < 3; ++i) s += (long double)axes[axis][i] * corner[i];
        lo[axis] = s + hull_min[axis];
        hi[axis] = s + hull_max[axis];
      }
      // Pixel centres well inside the extent must be in the box, those well outside must not;
      // within a few billionths of an end (the box's widening), either.
      const uint32_t size[2] = {camera.width, camera.height};
      bool inside_any[2] = {false, false};
      const bool box_empty = got[k][0] > got[k][1] || got[k][2] > got[k][3];
      for (int axis = 0; axis < 2; ++axis)
        for (uint32_t i = 0; i < size[axis]; ++i) {
          const long double centre = i + 0.5L;
          const bool inside = centre >= lo[axis] + 1e-12L && centre <= hi[axis] - 1e-12L;
          const bool outside = centre < lo[axis] - 2e-9L || centre > hi[axis] + 2e-9L;
          inside_any[axis] |= inside;
          if (box_empty) continue;
          const bool in_box = int32_t(i) >= got[k][2 * axis] && int32_t(i) <= got[k][2 * axis + 1];
          if (inside) {
            ASSERT_TRUE(in_box) << "trial " << trial << " cell " << k << " axis " << axis << " pixel " << i;
          }
          if (outside) {
            ASSERT_FALSE(in_box) << "trial " << trial << " cell " << k << " axis " << axis << " pixel " << i;
          }
        }
      if (box_empty) {
        EXPECT_EQ(got[k], (Box{1, 0, 1, 0})) << "trial " << trial << " cell " << k;
        // Empty only where on some axis no pixel centre lies inside the extent.
        EXPECT_FALSE(inside_any[0] && inside_any[1]) << "trial " << trial << " cell " << k;
        ++counted;
      } else {
        wide += got[k][1] - got[k][0] >= 32 || got[k][3] - got[k][2] >= 32;
      }
    }
    EXPECT_EQ(empty, counted) << "trial " << trial;
    boxes += cells.size();
    empties += empty;
  }
  // Not vacuous: boxes of every kind were compared.
  EXPECT_GT(empties, boxes / 20);
  EXPECT_LT(empties, boxes / 2);
  EXPECT_GT(wide, 100u);
}

// A camera that maps to no finite screen position gives empty boxes, not garbage or a trap.
TEST(CellProjection, NonFiniteScreenPositionsGiveEmptyBoxes) {
  const Dims dims{10, 10, 10};
  const Camera camera = make_camera(CameraSpec{}, dims, {1, 1, 1});
  CellProjection p(camera, project_unit_cube(camera));
  const std::vector<CellVisit> cells{{0, 0, 0, 1}, {3, 4, 5, 1}, {8, 8, 8, 1}};
  for (double bad : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
                     -std::numeric_limits<double>::infinity()}) {
    CellProjection q = p;
    q.a0 = bad;
    uint64_t empty = 0;
    const std::vector<Box> got = boxes_of_every_build(q, cells, empty);
    EXPECT_EQ(empty, cells.size());
    for (const Box& b : got) EXPECT_EQ(b, (Box{1, 0, 1, 0}));
  }
}

}  // namespace
}  // namespace matryoshka
