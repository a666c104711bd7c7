// The trilinear field along a ray through one cell is a cubic in the ray parameter. This header
// builds it and finds its roots on a segment, in double precision.
#pragma once
#include <cmath>
#include <utility>

#include "render/vec3.h"

namespace matryoshka {

struct Cubic {
  double a = 0, b = 0, c = 0, d = 0;  // a s^3 + b s^2 + c s + d
  double operator()(double s) const { return ((a * s + b) * s + c) * s + d; }
  double derivative(double s) const { return (3 * a * s + 2 * b) * s + c; }
};

// f(entry + s * direction) - isovalue, with `rho` the corner values minus the isovalue (subtracted
// first, so a large common offset cancels before any product is formed). Corner k is at
// (k & 1, (k >> 1) & 1, k >> 2) in the cell's local [0,1]^3 coordinates.
inline Cubic ray_cubic(const double rho[8], Vec3 entry, Vec3 direction) {
  // Each corner weight is a product of three linear factors u_i(s) = p_i + s q_i.
  const double px[2] = {1 - entry.x, entry.x}, qx[2] = {-direction.x, direction.x};
  const double py[2] = {1 - entry.y, entry.y}, qy[2] = {-direction.y, direction.y};
  const double pz[2] = {1 - entry.z, entry.z}, qz[2] = {-direction.z, direction.z};
  Cubic f;
  for (int k = 0; k < 8; ++k) {
    const int i = k & 1, j = (k >> 1) & 1, l = k >> 2;
    const double r = rho[k];
    if (r == 0) continue;
    const double a0 = px[i], a1 = qx[i], b0 = py[j], b1 = qy[j], c0 = pz[l], c1 = qz[l];
    f.a += r * a1 * b1 * c1;
    f.b += r * (a0 * b1 * c1 + a1 * b0 * c1 + a1 * b1 * c0);
    f.c += r * (a1 * b0 * c0 + a0 * b1 * c0 + a0 * b0 * c1);
    f.d += r * a0 * b0 * c0;
  }
  return f;
}

// The trilinear interpolant of a cell as a polynomial in local coordinates:
// f = c0 + c1 x + c2 y + c3 z + c4 xy + c5 yz + c6 xz + c7 xyz. Every coefficient but c0 is a
// difference of corner values, so a common offset in the data cancels exactly.
struct Trilinear {
  double c[8];
  static Trilinear from_corners(const double f[8]) {
    Trilinear t;
    t.c[0] = f[0];
    t.c[1] = f[1] - f[0];
    t.c[2] = f[2] - f[0];
    t.c[3] = f[4] - f[0];
    t.c[4] = f[3] - f[1] - f[2] + f[0];
    t.c[5] = f[6] - f[2] - f[4] + f[0];
    t.c[6] = f[5] - f[1] - f[4] + f[0];
    t.c[7] = f[7] - f[3] - f[5] - f[6] + f[1] + f[2] + f[4] - f[0];
    return t;
  }
  // f(entry + s * d) - q as a cubic in s.
  Cubic along(Vec3 e, Vec3 d, double q) const {
    Cubic f;
    cubic_along(c, e.x, e.y, e.z, d.x, d.y, d.z, q, f.a, f.b, f.c, f.d);
    return f;
  }
  // The same on plain numbers, so a loop over many rays (pixel_batch.cpp) vectorises it with the
  // very same operations.
  static inline void cubic_along(const double* c, double ex, double ey, double ez, double dx, double dy, double dz,
                                 double q, double& a, double& b, double& cc, double& d) {
    a = c[7] * dx * dy * dz;
    b = c[4] * dx * dy + c[5] * dy * dz + c[6] * dx * dz + c[7] * (dx * dy * ez + dx * ey * dz + ex * dy * dz);
    cc = c[1] * dx + c[2] * dy + c[3] * dz + c[4] * (ex * dy + ey * dx) + c[5] * (ey * dz + ez * dy) +
         c[6] * (ex * dz + ez * dx) + c[7] * (dx * ey * ez + ex * dy * ez + ex * ey * dz);
    d = (c[0] - q) + c[1] * ex + c[2] * ey + c[3] * ez + c[4] * ex * ey + c[5] * ey * ez + c[6] * ex * ez +
        c[7] * ex * ey * ez;
  }
};

// Real roots of a x^2 + b x + c in ascending order (the stable formula); returns how many.
inline int quadratic_roots(double a, double b, double c, double out[2]) {
  if (a == 0) {
    if (b == 0) return 0;
    out[0] = -c / b;
    return 1;
  }
  const double disc = b * b - 4 * a * c;
  if (disc < 0) return 0;
  const double s = std::sqrt(disc);
  const double q = -0.5 * (b + (b >= 0 ? s : -s));
  double r0 = q / a, r1 = q != 0 ? c / q : -b / a - r0;
  if (r0 > r1) std::swap(r0, r1);
  out[0] = r0;
  out[1] = r1;
  return disc == 0 ? 1 : 2;
}

// f's Bernstein coefficients on [0, length], shared by the no-root proof and the one-root
// shortcut of cubic_roots_on_segment, so both read the same bits.
struct BernsteinOnSegment {
  double b0, b1, b2, b3;
  double margin;  // what "clearly of one sign" means for them
};
inline BernsteinOnSegment bernstein_on_segment(const Cubic& f, double length) {
  const double l2 = length * length, l3 = l2 * length;
  BernsteinOnSegment r;
  r.b0 = f.d, r.b1 = f.d + f.c * length * (1.0 / 3), r.b2 = r.b1 + (f.c * length + f.b * l2) * (1.0 / 3),
  r.b3 = f.d + f.c * length + f.b * l2 + f.a * l3;
  r.margin = 1e-9 * (std::fabs(f.a) * l3 + std::fabs(f.b) * l2 + std::fabs(f.c) * length + std::fabs(f.d) +
                     std::fabs(f.a) + std::fabs(f.b) + std::fabs(f.c));
  return r;
}

// True when f has no root on [0, length], proved by the Bernstein form on that segment: f lies
// in the convex hull of its four Bernstein coefficients, so when all of them are clearly of one
// sign, f keeps that sign. "Clearly" is a margin far above the rounding of the coefficients
// (a few ulps of |a| L^3 + |b| L^2 + |c| L + |d|) and above the touching-root tolerance of
// cubic_roots_on_segment, so no method can report a root this test rules out. Most rays that
// enter an active cell miss its surface; this is what makes the miss cheap.
inline bool cubic_has_no_root(const Cubic& f, double length) {
  const BernsteinOnSegment b = bernstein_on_segment(f, length);
  const double margin = b.margin;
  if (b.b0 > margin) return b.b1 > margin && b.b2 > margin && b.b3 > margin;
  if (b.b0 < -margin) return b.b1 < -margin && b.b2 < -margin && b.b3 < -margin;
  return false;
}

// One root of a monotone cubic on [lo, hi] with f(lo), f(hi) of opposite signs: Newton steps kept
// inside a shrinking bracket, bisection when Newton leaves it. `iterations`, when given, counts
// the evaluations of f (tests hold it down).
inline double bracketed_root(const Cubic& f, double lo, double hi, double f_lo, double f_hi, int* iterations = nullptr) {
  // Start from the secant point: on a monotone piece it is already close.
  double x = lo + (hi - lo) * f_lo / (f_lo - f_hi);
  if (!(x > lo && x < hi)) x = 0.5 * (lo + hi);
  for (int iteration = 0; iteration < 100; ++iteration) {
    if (iterations) *iterations = iteration + 1;
    const double fx = f(x);
    if (fx == 0) return x;
    if ((fx < 0) == (f_lo < 0)) {
      lo = x;
      f_lo = fx;
    } else {
      hi = x;
    }
    const double slope = f.derivative(x);
    double next = slope != 0 ? x - fx / slope : 0.5 * (lo + hi);
    // Converged: checked before the bracket, because x has just become one end of it and a
    // converged step lands on that end (or an ulp past it), which the bracket test below would
    // take for a step out and answer with a bisection of the whole bracket, 30-50 iterations
    // that crawl back to this same point.
    const double tolerance = 1e-15 * (1 + std::fabs(x)), step = std::fabs(next - x);
    if (slope != 0 && step <= tolerance) return next > lo && next < hi ? next : x;
    // In Newton's quadratic regime the step's own error is about |f''(x) / (2 f'(x))| step^2: once
    // that is below the tolerance, `next` is the root to within it, without one more evaluation
    // to see the step vanish (a fifth of the evaluations). Near a double root f' is small and the
    // test does not pass, so those still converge the long way.
    if (slope != 0 && next > lo && next < hi && std::fabs(3 * f.a * x + f.b) * step * step <= tolerance * std::fabs(slope))
      return next;
    if (!(next > lo && next < hi)) next = 0.5 * (lo + hi);
    if (std::fabs(next - x) <= tolerance || hi - lo <= 1e-15 * (1 + std::fabs(lo))) return next;
    x = next;
  }
  return x;
}

// The common case of cubic_roots_on_segment: when the four Bernstein coefficients on the segment
// are each clearly non-zero (the margin of cubic_has_no_root) with exactly one change of sign, f
// has exactly one root inside, a simple crossing (the Bernstein form diminishes variation: roots
// <= sign changes, of the same parity), and no entry value near zero: one bracketed solve on the
// whole segment, without the critical points. True then, with f(0) and f(length) for the solve.
// (Where f has none inside, that is the general path's own bracket.)
inline bool simple_crossing(const Cubic& f, double length, double& v0, double& v1) {
  const auto [b0, b1, b2, b3, margin] = bernstein_on_segment(f, length);
  if (!(std::fabs(b0) > margin && std::fabs(b1) > margin && std::fabs(b2) > margin && std::fabs(b3) > margin &&
        int((b0 < 0) != (b1 < 0)) + int((b1 < 0) != (b2 < 0)) + int((b2 < 0) != (b3 < 0)) == 1))
    return false;
  v0 = f(0), v1 = f(length);
  return (v0 < 0 && v1 > 0) || (v0 > 0 && v1 < 0);
}

// cubic_roots_on_segment without its common case: the segment split at f's critical points.
inline int cubic_roots_general(const Cubic& f, double length, double out[3]) {
  double split[4];
  int n = 0;
  split[n++] = 0;
  double critical[2];
  const int nc = quadratic_roots(3 * f.a, 2 * f.b, f.c, critical);
  for (int i = 0; i < nc; ++i)
    if (critical[i] > 0 && critical[i] < length) split[n++] = critical[i];
  split[n++] = length;
  double value[4];
  for (int k = 0; k < n; ++k) value[k] = f(split[k]);
  const double scale = std::fabs(f.a) + std::fabs(f.b) + std::fabs(f.c) + std::fabs(f.d);
  const double touch = 1e-12 * scale;
  int roots = 0;
  auto push = [&](double r) {
    if (r < length && roots < 3 && (roots == 0 || r > out[roots - 1])) out[roots++] = r;
  };
  for (int k = 0; k + 1 < n; ++k) {
    const double v = value[k];
    // At the entry, a value within rounding of zero is a root too: on a plateau of the data at
    // the isovalue (a stored value of quantized data) the surface is a cell face, and the entry
    // point, computed a rounding error inside the cell, evaluates to +-1e-17 instead of 0.
    if (v == 0 || (k == 0 && std::fabs(v) <= touch)) {
      push(split[k]);
    } else if (k > 0 && std::fabs(v) <= touch && (value[k - 1] < 0) == (v < 0) && (value[k + 1] < 0) == (v < 0)) {
      push(split[k]);  // the ray touches the surface at this extremum
    }
    const double w = value[k + 1];
    if ((v < 0 && w > 0) || (v > 0 && w < 0)) push(bracketed_root(f, split[k], split[k + 1], v, w));
  }
  return roots;
}

// All roots of f in [0, length): crossings and touching (double) roots, ascending. At most 3.
// A touching root is an interior extremum within rounding of zero whose neighbours lie on its own
// side (otherwise the two crossings around it are found instead).
inline int cubic_roots_on_segment(const Cubic& f, double length, double out[3]) {
  double v0, v1;
  if (simple_crossing(f, length, v0, v1)) {
    out[0] = bracketed_root(f, 0, length, v0, v1);
    return out[0] < length ? 1 : 0;
  }
  return cubic_roots_general(f, length, out);
}

}  // namespace matryoshka
