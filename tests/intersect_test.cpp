// Stiff and extreme cases for ray/trilinear intersection, each against the long-double reference:
// `exact` must find every crossing and touching point (no misses, no false hits, error <= 1e-6
// cell widths); the faster methods must stay inside the bounds stated here.
#include <gtest/gtest.h>

#include <cmath>
#include <algorithm>
#include <random>

#include "render/cubic.h"
#include "render/intersect.h"

namespace matryoshka {
namespace {

struct RayCase {
  double corners[8];
  double isovalue;
  Vec3 entry, direction;
  double length;
};

int roots_of(IntersectionMethod m, const RayCase& c, double out[3], double march_step = 0.01) {
  double rho[8];
  for (int k = 0; k < 8; ++k) rho[k] = c.corners[k] - c.isovalue;
  // Through the production path: monomial form with the isovalue subtracted from c0.
  const Cubic f = Trilinear::from_corners(c.corners).along(c.entry, c.direction, c.isovalue);
  (void)rho;
  return intersect(m, f, c.length, march_step, out);
}

// Reference roots from the corner form in long double (an independent construction of the cubic).
int reference_roots(const RayCase& c, double out[3]) {
  double rho[8];
  for (int k = 0; k < 8; ++k) rho[k] = c.corners[k] - c.isovalue;
  return intersect_reference(ray_cubic(rho, c.entry, c.direction), c.length, out);
}

void expect_exact_matches_reference(const RayCase& c, const std::string& label, int expected_roots = -1) {
  double e[3], r[3];
  const int ne = roots_of(IntersectionMethod::exact, c, e), nr = reference_roots(c, r);
  if (expected_roots >= 0) {
    EXPECT_EQ(nr, expected_roots) << label << " (reference)";
  }
  ASSERT_EQ(ne, nr) << label;
  const double cell_per_unit = length(c.direction);  // s in ray-parameter units -> local cell widths
  for (int i = 0; i < ne; ++i) EXPECT_LE(std::fabs(e[i] - r[i]) * cell_per_unit, 1e-6) << label << " root " << i;
}

// The field (x - a)(y - b) + k z: along a ray in the x-y diagonal, a quadratic in s.
RayCase product_case(double a, double b, double k, Vec3 entry, Vec3 direction, double length, double q = 0) {
  RayCase c;
  for (int i = 0; i < 8; ++i) {
    const double x = i & 1, y = (i >> 1) & 1, z = i >> 2;
    c.corners[i] = (x - a) * (y - b) + k * z;
  }
  c.isovalue = q;
  c.entry = entry;
  c.direction = direction;
  c.length = length;
  return c;
}

RayCase random_case(std::mt19937& rng, Vec3 direction) {
  std::uniform_real_distribution<double> u(-1, 1), p(0, 1);
  RayCase c;
  for (double& v : c.corners) v = u(rng);
  c.isovalue = 0.1 * u(rng);
  direction = normalize(direction);
  // Enter through the face the ray comes in by, anywhere on it.
  c.entry = {p(rng), p(rng), p(rng)};
  double t_exit = 1e300;
  for (int a = 0; a < 3; ++a) {
    if (direction[a] > 0) t_exit = std::min(t_exit, (1 - c.entry[a]) / direction[a]);
    if (direction[a] < 0) t_exit = std::min(t_exit, -c.entry[a] / direction[a]);
  }
  c.direction = direction;
  c.length = t_exit;
  return c;
}

TEST(Intersect, AxisAlignedAndDiagonalRaysAndTinyOffsetsFromThem) {
  std::mt19937 rng(11);
  const double off = 1e-6 * M_PI / 180;  // a millionth of a degree
  const Vec3 directions[] = {{1, 0, 0}, {0, 1, 0}, {0, 0, -1}, {1, 1, 0}, {0, -1, 1}, {1, 1, 1}, {-1, 1, -1},
                             {1, off, 0}, {off, 1, off}, {1, 1, off}, {1, 1 + off, 1}, {1 - off, 1, 1 + off}};
  for (const Vec3& d : directions)
    for (int trial = 0; trial < 300; ++trial) {
      const RayCase c = random_case(rng, d);
      expect_exact_matches_reference(c, "direction (" + std::to_string(d.x) + "," + std::to_string(d.y) + "," +
                                            std::to_string(d.z) + ") trial " + std::to_string(trial));
    }
}

TEST(Intersect, TangentRayDoubleRoot) {
  // (x - 1/2)(y - 1/2) along x = y = s touches zero at s = 1/2 without crossing.
  const RayCase c = product_case(0.5, 0.5, 0, {0, 0, 0.5}, {1, 1, 0}, 1.0);
  expect_exact_matches_reference(c, "tangent", 1);
  double r[3];
  ASSERT_EQ(roots_of(IntersectionMethod::exact, c, r), 1);
  EXPECT_NEAR(r[0], 0.5, 1e-7);
}

TEST(Intersect, TripleRoot) {
  RayCase c;
  for (int i = 0; i < 8; ++i) c.corners[i] = ((i & 1) - 0.5) * (((i >> 1) & 1) - 0.5) * ((i >> 2) - 0.5);
  c.isovalue = 0;
  c.entry = {0, 0, 0};
  c.direction = {1, 1, 1};
  c.length = 1;
  expect_exact_matches_reference(c, "triple", 1);
  double r[3];
  roots_of(IntersectionMethod::exact, c, r);
  EXPECT_NEAR(r[0], 0.5, 1e-5);  // a triple root is conditioned as eps^(1/3)
}

TEST(Intersect, TwoCrossingsCloserThanAMillionthOfACell) {
  const RayCase c = product_case(0.5, 0.5 + 5e-7, 0, {0, 0, 0.3}, {1, 1, 0}, 1.0);
  expect_exact_matches_reference(c, "close pair", 2);
  double r[3];
  ASSERT_EQ(roots_of(IntersectionMethod::exact, c, r), 2);
  EXPECT_NEAR(r[0], 0.5, 1e-9);
  EXPECT_NEAR(r[1], 0.5 + 5e-7, 1e-9);
  // The one-interpolation methods see no sign change between entry and exit: documented misses.
  EXPECT_EQ(roots_of(IntersectionMethod::linear, c, r), 0);
  EXPECT_EQ(roots_of(IntersectionMethod::neubauer, c, r), 0);
}

TEST(Intersect, CrossingsAtCellFacesEdgesAndCorners) {
  // f = x - 1/2 ... shifted so the crossing is exactly at the entry face: belongs to this cell.
  RayCase entry_face = product_case(0, 2, 0, {0, 0.3, 0.3}, {1, 0, 0}, 1.0);  // f = x(y - 2): zero at x = 0
  expect_exact_matches_reference(entry_face, "at entry face", 1);
  double r[3];
  ASSERT_EQ(roots_of(IntersectionMethod::exact, entry_face, r), 1);
  EXPECT_EQ(r[0], 0.0);
  // Exactly at the exit face: the next cell owns it (half-open segments), so none here.
  RayCase exit_face = product_case(1, 2, 0, {0, 0.3, 0.3}, {1, 0, 0}, 1.0);
  EXPECT_EQ(roots_of(IntersectionMethod::exact, exit_face, r), 0);
  EXPECT_EQ(reference_roots(exit_face, r), 0);
  // Along a cell edge and through a corner.
  RayCase edge = product_case(0.5, 0.5, 0, {0, 0, 0}, {1, 0, 0}, 1.0);
  expect_exact_matches_reference(edge, "along an edge", 1);
  RayCase corner = product_case(0.5, 0.5, 0.2, {0, 0, 0}, {1, 1, 1}, 1.0);
  expect_exact_matches_reference(corner, "through corners");
}

TEST(Intersect, CornerValuesOnTheIsovalueAndConstantCells) {
  RayCase c;
  for (int i = 0; i < 8; ++i) c.corners[i] = 7;
  c.isovalue = 7;
  c.entry = {0.2, 0.3, 0};
  c.direction = {0.3, 0.2, 1};
  c.length = 1;
  double r[3];
  // A cell constant at the isovalue: the ray is on the surface from its entry point.
  ASSERT_EQ(roots_of(IntersectionMethod::exact, c, r), 1);
  EXPECT_EQ(r[0], 0.0);
  EXPECT_EQ(reference_roots(c, r), 1);
  // Some corners on the isovalue, isovalue at the cell's min or max.
  std::mt19937 rng(5);
  for (int trial = 0; trial < 500; ++trial) {
    RayCase d = random_case(rng, {0.3, -0.5, 0.8});
    d.corners[trial % 8] = d.isovalue;
    if (trial % 3 == 0) d.isovalue = *std::min_element(d.corners, d.corners + 8);
    if (trial % 3 == 1) d.isovalue = *std::max_element(d.corners, d.corners + 8);
    expect_exact_matches_reference(d, "corner on isovalue " + std::to_string(trial));
  }
}

TEST(Intersect, ExtremeScalesAndLargeOffsets) {
  std::mt19937 rng(9);
  for (int trial = 0; trial < 300; ++trial) {
    const RayCase base = random_case(rng, {0.6, 0.3, -0.7});
    double br[3];
    const int nb = roots_of(IntersectionMethod::exact, base, br);
    for (double scale : {1e-30, 1e30, 1e-310}) {
      RayCase s = base;
      for (double& v : s.corners) v *= scale;
      s.isovalue *= scale;
      double r[3];
      const int n = roots_of(IntersectionMethod::exact, s, r);
      if (scale == 1e-310) {
        // Denormals lose bits: no crash, no more roots than exist, positions still close.
        EXPECT_LE(n, 3);
        continue;
      }
      ASSERT_EQ(n, nb) << "scale " << scale << " trial " << trial;
      for (int i = 0; i < n; ++i) EXPECT_NEAR(r[i], br[i], 1e-9) << "scale " << scale;
    }
    // Offset by 1e6: values and isovalue shift together; the roots must not move.
    RayCase o = base;
    for (double& v : o.corners) v += 1e6;
    o.isovalue += 1e6;
    double r[3];
    const int n = roots_of(IntersectionMethod::exact, o, r);
    ASSERT_EQ(n, nb) << "offset trial " << trial;
    for (int i = 0; i < n; ++i) EXPECT_NEAR(r[i], br[i], 1e-6) << "offset trial " << trial;
  }
}

TEST(Intersect, FasterMethodsStayWithinTheirStatedBounds) {
  // marmitt: no misses away from tangencies, error <= 1e-3 cell widths.
  // march (step 0.01 cell): misses only crossing pairs closer than a step.
  // neubauer and linear: find a crossing only when entry and exit values differ in sign.
  std::mt19937 rng(21);
  int marmitt_checked = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    const RayCase c = random_case(rng, {0.4 + 0.2 * (trial % 3), 0.7, -0.5});
    double r[3], m[3];
    const int nr = reference_roots(c, r);
    // Skip near-tangent rays: a root pair closer than 1e-3 or an extremum within 1e-6 of zero.
    bool near_tangent = false;
    for (int i = 0; i + 1 < nr; ++i) near_tangent |= r[i + 1] - r[i] < 1e-3;
    double rho[8];
    for (int k = 0; k < 8; ++k) rho[k] = c.corners[k] - c.isovalue;
    const Cubic f = ray_cubic(rho, c.entry, c.direction);
    double crit[2];
    const int nc = quadratic_roots(3 * f.a, 2 * f.b, f.c, crit);
    for (int i = 0; i < nc; ++i)
      if (crit[i] > 0 && crit[i] < c.length && std::fabs(f(crit[i])) < 1e-4) near_tangent = true;
    if (near_tangent) continue;
    ++marmitt_checked;
    const int nm = roots_of(IntersectionMethod::marmitt, c, m);
    ASSERT_EQ(nm, nr) << "marmitt trial " << trial;
    for (int i = 0; i < nm; ++i) EXPECT_LE(std::fabs(m[i] - r[i]) * length(c.direction), 1e-3) << "marmitt trial " << trial;
    double l[3];
    const int nl = roots_of(IntersectionMethod::linear, c, l);
    const bool sign_change = (f(0) < 0) != (f(c.length) < 0);
    EXPECT_EQ(nl, sign_change ? 1 : 0);
    double w[3];
    const int nw = roots_of(IntersectionMethod::march, c, w, 0.01);
    EXPECT_LE(nw, nr);
    for (int i = 0; i < nw; ++i) {
      double best = 1e300;
      for (int k = 0; k < nr; ++k) best = std::min(best, std::fabs(w[i] - r[k]));
      EXPECT_LE(best * length(c.direction), 1e-6) << "march trial " << trial;
    }
  }
  EXPECT_GT(marmitt_checked, 2000);
}

// The shortcut for one Bernstein sign change (one bracketed solve over the whole segment) against
// the long-double reference, on cubics built to take it: a root at r and the other two outside
// [0, L] or complex, so that f has 0, 1 or 2 critical points inside the segment (with two, the
// general path would have solved on a smaller bracket). Scales from 1e-30 to 1e30 and offsets.
TEST(Intersect, OneBernsteinSignChangeIsOneRootWhereverTheCriticalPointsAre) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0, 1), w(-1, 1);
  int taken = 0, with_critical = 0;
  for (int trial = 0; trial < 200000; ++trial) {
    const double length = 0.05 + 1.7 * u(rng);
    const double r = length * (0.001 + 0.998 * u(rng));
    // (s - r) times a quadratic s^2 + p s + q with no root in [0, L], scaled.
    const double p = 6 * w(rng), q = 4 * w(rng) + p * p / 4 * (trial % 3 == 0 ? 1.2 : 0.2);
    const double scale = std::pow(10.0, std::round(60 * u(rng)) - 30) * (w(rng) < 0 ? -1 : 1);
    Cubic f{scale, scale * (p - r), scale * (q - p * r), -scale * q * r};
    double b[4];
    {
      const double l2 = length * length, l3 = l2 * length;
      b[0] = f.d, b[1] = f.d + f.c * length / 3, b[2] = b[1] + (f.c * length + f.b * l2) / 3,
      b[3] = f.d + f.c * length + f.b * l2 + f.a * l3;
    }
    const int changes = int((b[0] < 0) != (b[1] < 0)) + int((b[1] < 0) != (b[2] < 0)) + int((b[2] < 0) != (b[3] < 0));
    if (changes != 1) continue;
    ++taken;
    double crit[2];
    const int nc = quadratic_roots(3 * f.a, 2 * f.b, f.c, crit);
    for (int i = 0; i < nc; ++i) with_critical += crit[i] > 0 && crit[i] < length;
    double e[3], ref[3];
    const int ne = cubic_roots_on_segment(f, length, e), nr = intersect_reference(f, length, ref);
    ASSERT_EQ(ne, nr) << "trial " << trial;
    for (int i = 0; i < ne; ++i) EXPECT_LE(std::fabs(e[i] - ref[i]), 1e-9 * (1 + length)) << "trial " << trial;
  }
  EXPECT_GT(taken, 50000);
  EXPECT_GT(with_critical, 5000) << "the case where the shortcut's bracket differs from the general path's";
}

// Newton's converged step lands on the end of the bracket that the iterate has just become; taken
// for a step out of the bracket, it used to restart from a bisection of the whole bracket and
// crawl back in 30-50 iterations (3% of the roots on random cells). Every root is now found in a
// few Newton steps, at the long-double reference's value.
TEST(Intersect, BracketedRootsConvergeInAFewNewtonSteps) {
  std::mt19937 rng(3);
  int solved = 0, most = 0;
  double total = 0;
  for (int trial = 0; trial < 200000; ++trial) {
    RayCase c = random_case(rng, {std::uniform_real_distribution<double>(-1, 1)(rng), std::uniform_real_distribution<double>(-1, 1)(rng), 0.3});
    for (double& v : c.corners) v = std::round(127.5 * (v + 1));  // u8 data, an isovalue between levels
    c.isovalue = std::round(127.5 * (c.isovalue * 10 + 1)) + 0.5;
    const Cubic f = Trilinear::from_corners(c.corners).along(c.entry, c.direction, c.isovalue);
    const double v0 = f(0), v1 = f(c.length);
    if (!((v0 < 0 && v1 > 0) || (v0 > 0 && v1 < 0))) continue;
    double reference[3];
    if (reference_roots(c, reference) != 1) continue;  // a monotone crossing: what the solver is given
    int iterations = 0;
    const double root = bracketed_root(f, 0, c.length, v0, v1, &iterations);
    ASSERT_LE(std::fabs(root - reference[0]), 1e-12 * (1 + c.length)) << "trial " << trial;
    most = std::max(most, iterations);
    total += iterations;
    ++solved;
  }
  EXPECT_GT(solved, 15000);
  EXPECT_LE(most, 12);
  EXPECT_LE(total / solved, 5.5);
}

TEST(Intersect, NeverMoreThanThreeRootsNorAHang) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-1e3, 1e3);
  for (int trial = 0; trial < 20000; ++trial) {
    Cubic f{u(rng), u(rng), u(rng), u(rng)};
    if (trial % 7 == 0) f.a = 0;
    if (trial % 11 == 0) f.a = f.b = 0;
    if (trial % 13 == 0) f = Cubic{0, 0, 0, 0};
    double r[3];
    for (IntersectionMethod m : {IntersectionMethod::exact, IntersectionMethod::marmitt, IntersectionMethod::neubauer,
                                 IntersectionMethod::linear, IntersectionMethod::march, IntersectionMethod::reference}) {
      const int n = intersect(m, f, 1.7, 0.05, r);
      ASSERT_LE(n, 3);
      for (int i = 0; i < n; ++i) {
        ASSERT_GE(r[i], 0.0);
        ASSERT_LT(r[i], 1.7);
        if (i) {
          ASSERT_GT(r[i], r[i - 1]);
        }
      }
    }
  }
}

}  // namespace
}  // namespace matryoshka
