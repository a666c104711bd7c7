// The batched front half of the per-pixel work (render/pixel_batch.h) against its scalar
// reference, bit for bit, in both its builds; and the no-root proof against the long-double
// reference solver on the stiff cases: it may only ever rule out rays that truly have no root.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "render/camera.h"
#include "render/cube_hull.h"
#include "render/cubic.h"
#include "render/intersect.h"
#include "render/pixel_batch.h"

namespace matryoshka {
namespace {

// A cell's corners from one of several stiff families: random, corners on the isovalue, a
// saddle through the cell, a sphere shell grazed tangentially, huge and tiny scales, a large
// common offset, constant cells.
void stiff_corners(std::mt19937& rng, int family, double q, double out[8]) {
  std::uniform_real_distribution<double> u(-1, 1);
  for (int k = 0; k < 8; ++k) out[k] = q + u(rng);
  const double x0 = u(rng), y0 = u(rng), z0 = u(rng);
  switch (family % 7) {
    case 0: break;
    case 1: out[rng() % 8] = q, out[rng() % 8] = q; break;
    case 2:
      for (int k = 0; k < 8; ++k) out[k] = q + ((k & 1) - 0.5 - 0.3 * x0) * (((k >> 1) & 1) - 0.5 - 0.3 * y0);
      break;
    case 3:
      for (int k = 0; k < 8; ++k) {
        const double x = (k & 1) - 0.5 - x0, y = ((k >> 1) & 1) - 0.5 - y0, z = (k >> 2) - 0.5 - z0;
        out[k] = q + x * x + y * y + z * z - 0.25;
      }
      break;
    case 4: {
      const double scale = family % 2 ? 1e-30 : 1e30;
      for (int k = 0; k < 8; ++k) out[k] = q + (out[k] - q) * scale;
      break;
    }
    case 5:
      for (int k = 0; k < 8; ++k) out[k] = 1e6 + q + (out[k] - q) * 1e-3;
      break;
    case 6:
      for (int k = 0; k < 8; ++k) out[k] = q;
      break;
  }
}

TEST(PixelBatch, NoRootProofNeverHidesARootOfTheReferenceSolver) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> p(0, 1), u(-1, 1);
  uint64_t proved = 0, rays = 0;
  for (int trial = 0; trial < 200000; ++trial) {
    double q = 0.1 * u(rng);
    double corners[8];
    stiff_corners(rng, trial, q, corners);
    if (trial % 7 == 5) q += 1e6;  // the offset family carries its isovalue along
    Vec3 d = normalize(Vec3{u(rng), u(rng), u(rng)});
    if (trial % 5 == 0) d = normalize(Vec3{1, 1e-9 * u(rng), 0});  // nearly axis-aligned
    const Vec3 entry{p(rng), p(rng), p(rng)};
    double length = 1e300;
    for (int a = 0; a < 3; ++a) {
      if (d[a] > 0) length = std::min(length, (1 - entry[a]) / d[a]);
      if (d[a] < 0) length = std::min(length, -entry[a] / d[a]);
    }
    if (trial % 11 == 0) length *= 1e-7;  // a ray that clips a corner
    const Cubic f = Trilinear::from_corners(corners).along(entry, d, q);
    ++rays;
    if (!cubic_has_no_root(f, length)) continue;
    ++proved;
    double r[3];
    double rho[8];
    for (int k = 0; k < 8; ++k) rho[k] = corners[k] - q;
    ASSERT_EQ(intersect_reference(ray_cubic(rho, entry, d), length, r), 0) << "trial " << trial;
    ASSERT_EQ(intersect_exact(f, length, r), 0) << "trial " << trial;
  }
  // Most rays through a cell that spans q still miss the surface; the proof must catch many.
  EXPECT_GT(proved, rays / 4) << proved << " of " << rays;
}

// Random cameras (axis-aligned ones included, where the clip takes its slab branch), cells near
// the grid's far faces, several surfaces, pixels around each cell's projection; every build the
// CPU can run (baseline, AVX2, AVX-512).
TEST(PixelBatch, EveryBuildEqualsTheScalarReferenceBitForBit) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  const Dims dims{40, 33, 21};
  const Dims cells{dims[0] - 1, dims[1] - 1, dims[2] - 1};
  uint64_t compared = 0, met = 0, candidates = 0, cubics_compared = 0;
  for (int trial = 0; trial < 400; ++trial) {
    CameraSpec spec;
    spec.width = 64 + rng() % 64;
    spec.height = 48 + rng() % 64;
    spec.azimuth = trial % 4 == 0 ? 90.0 * (rng() % 4) : 180 * u(rng);
    spec.elevation = trial % 4 == 0 ? (rng() % 2 ? 0.0 : 90.0) : 89 * u(rng);
    spec.zoom = 1 + 0.5 * (u(rng) + 1);  // cells of 2-5 pixels, all on the screen
    const std::array<double, 3> spacing = trial % 3 ? std::array<double, 3>{1, 1, 1} : std::array<double, 3>{0.5, 2, 1.25};
    const Camera camera = make_camera(spec, dims, spacing);
    const CubeHull hull = project_unit_cube(camera);
    const int surfaces = 1 + trial % 4;
    double isovalues[32];
    for (int s = 0; s < surfaces; ++s) isovalues[s] = 0.3 * u(rng);
    for (bool exact : {true, false}) {
      const PixelBatchFrame frame(camera, cells, isovalues, surfaces, exact);
      PixelBatch batch;
      for (int c = 0; c < 8 && !batch.full(); ++c) {
        uint32_t cell[3];
        for (int a = 0; a < 3; ++a) cell[a] = rng() % 3 == 0 ? uint32_t(cells[a] - 1) : uint32_t(rng() % cells[a]);
        double corners[8];
        stiff_corners(rng, int(rng() % 7), isovalues[0], corners);
        const Trilinear field = Trilinear::from_corners(corners);
        const Vec3 corner{double(cell[0]), double(cell[1]), double(cell[2])};
        const double a = camera.screen_a(corner), b = camera.screen_b(corner);
        const uint32_t mask = surfaces == 32 ? ~0u : (1u << surfaces) - 1;
        for (int k = 0; k < 12 && !batch.full(); ++k) {
          // Pixels of the cell's projected box and a pixel around it; only on the screen, as the
          // renderer clamps the box to it.
          std::uniform_real_distribution<double> ua(hull.min_a - 1, hull.max_a + 1), ub(hull.min_b - 1, hull.max_b + 1);
          const int32_t i = std::clamp(int32_t(std::floor(a + ua(rng))), 0, int32_t(spec.width) - 1);
          const int32_t j = std::clamp(int32_t(std::floor(b + ub(rng))), 0, int32_t(spec.height) - 1);
          // Any non-empty set of the surfaces, not always one holding the first.
          uint32_t spans = mask & uint32_t(rng());
          if (spans == 0) spans = 1u << (rng() % surfaces);
          batch.add(i, j, cell, frame.last_faces(cell), spans, field, uint32_t(c));
        }
      }
      PixelBatch scalar = batch, baseline = batch, avx2 = batch, avx512 = batch;
      const int n_scalar = test_pixel_batch_scalar(frame, scalar);
      const int n_baseline = test_pixel_batch_baseline(frame, baseline);
      ASSERT_EQ(n_baseline, n_scalar) << "trial " << trial;
      std::vector<const PixelBatch*> builds{&baseline};
      if (pixel_batch_has_avx2()) {
        ASSERT_EQ(test_pixel_batch_avx2(frame, avx2), n_scalar) << "trial " << trial;
        builds.push_back(&avx2);
      }
      if (pixel_batch_has_avx512()) {
        ASSERT_EQ(test_pixel_batch_avx512(frame, avx512), n_scalar) << "trial " << trial;
        builds.push_back(&avx512);
      }
      met += n_scalar;
      for (int k = 0; k < batch.count; ++k) {
        ++compared;
        candidates += scalar.candidates[k] != 0;
        for (const PixelBatch* v : builds) {
          ASSERT_EQ(v->candidates[k], scalar.candidates[k]) << "trial " << trial << " pair " << k;
          if (!scalar.candidates[k]) continue;
          // The segment the shader will use: identical bits.
          EXPECT_EQ(std::memcmp(&v->t0[k], &scalar.t0[k], 8), 0) << "trial " << trial << " pair " << k;
          EXPECT_EQ(std::memcmp(&v->length[k], &scalar.length[k], 8), 0);
          EXPECT_EQ(std::memcmp(&v->ex[k], &scalar.ex[k], 8), 0);
          EXPECT_EQ(std::memcmp(&v->ey[k], &scalar.ey[k], 8), 0);
          EXPECT_EQ(std::memcmp(&v->ez[k], &scalar.ez[k], 8), 0);
          // The cubics the survivors' solve reads instead of forming them: Trilinear::along's
          // bits, for every candidate surface that has a slot.
          for (int s = 0; s < PixelBatch::kCubicSurfaces && exact; ++s) {
            if (!((scalar.candidates[k] >> s) & 1)) continue;
            const double* got[4] = {&v->fa[s][k], &v->fb[s][k], &v->fc[s][k], &v->fd[s][k]};
            const double* want[4] = {&scalar.fa[s][k], &scalar.fb[s][k], &scalar.fc[s][k], &scalar.fd[s][k]};
            for (int q = 0; q < 4; ++q) EXPECT_EQ(std::memcmp(got[q], want[q], 8), 0) << "trial " << trial << " pair " << k;
            cubics_compared += v == builds[0];
          }
        }
      }
    }
  }
  // Not vacuous: many pairs meet their cell, and many of those are left for the solver.
  EXPECT_GT(met, compared / 8);
  EXPECT_GT(candidates, met / 10);
  EXPECT_GT(cubics_compared, candidates / 8);
}

// The survivors' simple crossings solved in lanes (solve_root_batch) against bracketed_root, one
// at a time, bit for bit, in every build the CPU runs: rays through the stiff cells, batches of
// every fill (lanes left over), and crossings built to take each of the solver's exits (a root on
// the secant point, Newton leaving the bracket, the iteration count of slow convergence).
TEST(PixelBatch, RootBatchEqualsBracketedRootBitForBitInEveryBuild) {
  std::mt19937 rng(23);
  std::uniform_real_distribution<double> p(0, 1), u(-1, 1);
  struct Crossing {
    Cubic f;
    double length, v0, v1;
  };
  std::vector<Crossing> crossings;
  for (int trial = 0; crossings.size() < 20000 && trial < 2000000; ++trial) {
    double q = 0.1 * u(rng);
    double corners[8];
    stiff_corners(rng, trial, q, corners);
    if (trial % 7 == 5) q += 1e6;
    Vec3 d = normalize(Vec3{u(rng), u(rng), u(rng)});
    if (trial % 5 == 0) d = normalize(Vec3{1, 1e-9 * u(rng), 0});
    const Vec3 entry{p(rng), p(rng), p(rng)};
    double length = 1e300;
    for (int a = 0; a < 3; ++a) {
      if (d[a] > 0) length = std::min(length, (1 - entry[a]) / d[a]);
      if (d[a] < 0) length = std::min(length, -entry[a] / d[a]);
    }
    if (trial % 11 == 0) length *= 1e-7;
    Crossing c{Trilinear::from_corners(corners).along(entry, d, q), length, 0, 0};
    if (simple_crossing(c.f, c.length, c.v0, c.v1)) crossings.push_back(c);
  }
  // Exits the random ones may miss: a line whose root is the secant point itself (f = 0 there);
  // steep cubics where Newton's step leaves the bracket; a nearly double root.
  for (int k = 0; k < 64; ++k) {
    Crossing line{{0, 0, 1, -0.5 * (k + 1) / 65.0}, 1, 0, 0};
    line.v0 = line.f(0), line.v1 = line.f(1);
    crossings.push_back(line);
    Crossing steep{{1e6 * (k + 1), -1.5e6 * (k + 1), 0.1, -1e-3}, 1, 0, 0};
    if (simple_crossing(steep.f, steep.length, steep.v0, steep.v1)) crossings.push_back(steep);
    Crossing flat{{1, -1.5 + 1e-8 * k, 0.75, -0.125 + 1e-9}, 1, 0, 0};
    if (simple_crossing(flat.f, flat.length, flat.v0, flat.v1)) crossings.push_back(flat);
  }
  std::shuffle(crossings.begin(), crossings.end(), rng);
  ASSERT_GT(crossings.size(), 10000u);
  std::vector<void (*)(RootBatch&)> builds{solve_root_batch_baseline, solve_root_batch};
  if (pixel_batch_has_avx2()) builds.push_back(solve_root_batch_avx2);
  if (pixel_batch_has_avx512()) builds.push_back(solve_root_batch_avx512);
  int most_iterations = 0, at_secant = 0;
  size_t next = 0;
  for (int fill = 1; next < crossings.size(); fill = fill % RootBatch::kCapacity + 1) {
    RootBatch batch;
    std::vector<double> expected;
    for (; batch.count < fill && next < crossings.size(); ++next) {
      const Crossing& c = crossings[next];
      batch.add(c.f, c.length, c.v0, c.v1);
      int iterations = 0;
      expected.push_back(bracketed_root(c.f, 0, c.length, c.v0, c.v1, &iterations));
      most_iterations = std::max(most_iterations, iterations);
      at_secant += iterations == 1 && c.f(expected.back()) == 0;
    }
    for (auto solve : builds) {
      RootBatch solved = batch;
      solve(solved);
      for (int k = 0; k < batch.count; ++k)
        ASSERT_EQ(std::memcmp(&solved.root[k], &expected[k], 8), 0)
            << "entry " << next - batch.count + k << ": " << solved.root[k] << " against " << expected[k];
    }
  }
  // Not vacuous: the exits taken include a root hit exactly and a slow convergence.
  EXPECT_GT(at_secant, 0);
  EXPECT_GE(most_iterations, 6);
}

}  // namespace
}  // namespace matryoshka
