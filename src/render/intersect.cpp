#include "render/intersect.h"

#include <algorithm>

namespace matryoshka {

bool parse_intersection_method(const std::string& name, IntersectionMethod& out) {
  if (name == "exact") out = IntersectionMethod::exact;
  else if (name == "marmitt") out = IntersectionMethod::marmitt;
  else if (name == "neubauer") out = IntersectionMethod::neubauer;
  else if (name == "linear") out = IntersectionMethod::linear;
  else if (name == "march") out = IntersectionMethod::march;
  else if (name == "reference") out = IntersectionMethod::reference;
  else return false;
  return true;
}

const char* intersection_method_name(IntersectionMethod method) {
  switch (method) {
    case IntersectionMethod::exact: return "exact";
    case IntersectionMethod::marmitt: return "marmitt";
    case IntersectionMethod::neubauer: return "neubauer";
    case IntersectionMethod::linear: return "linear";
    case IntersectionMethod::march: return "march";
    case IntersectionMethod::reference: return "reference";
  }
  return "?";
}

namespace {

struct CubicF {
  float a, b, c, d;
  float operator()(float s) const { return ((a * s + b) * s + c) * s + d; }
};

// Repeated linear interpolation with the Illinois safeguard (halve the stale end's value), so the
// bracket shrinks from both sides.
float secant(const CubicF& f, float lo, float hi, float f_lo, float f_hi, int iterations) {
  int stale = 0;
  for (int i = 0; i < iterations; ++i) {
    const float t = lo + (hi - lo) * f_lo / (f_lo - f_hi);
    const float ft = f(t);
    if (ft == 0 || hi - lo <= 1e-6f * (1 + std::fabs(lo))) return t;
    if ((ft < 0) == (f_lo < 0)) {
      lo = t;
      f_lo = ft;
      if (stale == -1) f_hi *= 0.5f;
      stale = -1;
    } else {
      hi = t;
      f_hi = ft;
      if (stale == 1) f_lo *= 0.5f;
      stale = 1;
    }
  }
  return lo + (hi - lo) * f_lo / (f_lo - f_hi);
}

}  // namespace

int intersect_marmitt(const Cubic& f64, double length, double out[3]) {
  const CubicF f{float(f64.a), float(f64.b), float(f64.c), float(f64.d)};
  float split[4];
  int n = 0;
  split[n++] = 0;
  double critical[2];
  const int nc = quadratic_roots(3 * f64.a, 2 * f64.b, f64.c, critical);
  for (int i = 0; i < nc; ++i)
    if (critical[i] > 0 && critical[i] < length) split[n++] = float(critical[i]);
  split[n++] = float(length);
  int roots = 0;
  for (int i = 0; i + 1 < n && roots < 3; ++i) {
    const float lo = split[i], hi = split[i + 1], f_lo = f(lo), f_hi = f(hi);
    if (f_lo == 0) {
      out[roots++] = lo;
      continue;
    }
    if ((f_lo < 0) != (f_hi < 0) && f_hi != 0) {
      const float r = secant(f, lo, hi, f_lo, f_hi, 8);
      if (r < float(length)) out[roots++] = r;
    }
  }
  return roots;
}

int intersect_neubauer(const Cubic& f64, double length, double out[3]) {
  const CubicF f{float(f64.a), float(f64.b), float(f64.c), float(f64.d)};
  const float f0 = f(0), f1 = f(float(length));
  if (f0 == 0) {
    out[0] = 0;
    return 1;
  }
  if ((f0 < 0) == (f1 < 0) || f1 == 0) return 0;
  out[0] = secant(f, 0, float(length), f0, f1, 3);
  return out[0] < length ? 1 : 0;
}

int intersect_linear(const Cubic& f, double length, double out[3]) {
  const double f0 = f(0), f1 = f(length);
  if (f0 == 0) {
    out[0] = 0;
    return 1;
  }
  if ((f0 < 0) == (f1 < 0) || f1 == 0) return 0;
  out[0] = length * f0 / (f0 - f1);
  return out[0] < length ? 1 : 0;
}

int intersect_march(const Cubic& f, double length, double step, double out[3]) {
  if (!(step > 0)) step = 0.25;
  int roots = 0;
  double s0 = 0, f0 = f(0);
  if (f0 == 0) out[roots++] = 0;
  while (s0 < length && roots < 3) {
    const double s1 = std::min(length, s0 + step), f1 = f(s1);
    if ((f0 < 0 && f1 > 0) || (f0 > 0 && f1 < 0)) {
      double lo = s0, hi = s1, flo = f0;
      for (int i = 0; i < 20; ++i) {  // bisection to step / 2^20
        const double mid = 0.5 * (lo + hi), fm = f(mid);
        if ((fm < 0) == (flo < 0)) lo = mid, flo = fm;
        else hi = mid;
      }
      const double r = 0.5 * (lo + hi);
      if (r < length) out[roots++] = r;
    }
    s0 = s1;
    f0 = f1;
  }
  return roots;
}

int intersect_reference(const Cubic& f64, double length, double out[3]) {
  using L = long double;
  const L a = f64.a, b = f64.b, c = f64.c, d = f64.d;
  auto f = [&](L s) { return ((a * s + b) * s + c) * s + d; };
  L split[4];
  int n = 0;
  split[n++] = 0;
  // Derivative roots in long double, by the stable quadratic formula.
  const L qa = 3 * a, qb = 2 * b, qc = c;
  L crit[2];
  int nc = 0;
  if (qa == 0) {
    if (qb != 0) crit[nc++] = -qc / qb;
  } else {
    const L disc = qb * qb - 4 * qa * qc;
    if (disc >= 0) {
      const L sq = std::sqrt(disc);
      const L q = -0.5L * (qb + (qb >= 0 ? sq : -sq));
      crit[nc++] = q / qa;
      if (q != 0) crit[nc++] = qc / q;
      if (nc == 2 && crit[0] > crit[1]) std::swap(crit[0], crit[1]);
    }
  }
  for (int i = 0; i < nc; ++i)
    if (crit[i] > 0 && crit[i] < L(length)) split[n++] = crit[i];
  split[n++] = L(length);
  const L scale = std::fabs(a) + std::fabs(b) + std::fabs(c) + std::fabs(d);
  int roots = 0;
  const L f_start = f(0);
  if (f_start == 0) out[roots++] = 0;
  for (int i = 0; i + 1 < n && roots < 3; ++i) {
    L lo = split[i], hi = split[i + 1];
    L flo = i == 0 ? f_start : f(lo);
    const L fhi = f(hi);
    if (i > 0 && std::fabs(flo) <= 1e-15L * scale && (roots == 0 || out[roots - 1] < double(lo))) {
      out[roots++] = double(lo);
      continue;
    }
    if ((flo < 0 && fhi > 0) || (flo > 0 && fhi < 0)) {
      for (int k = 0; k < 200 && hi - lo > 1e-18L * (1 + std::fabs(lo)); ++k) {
        const L mid = 0.5L * (lo + hi), fm = f(mid);
        if (fm == 0) {
          lo = hi = mid;
          break;
        }
        if ((fm < 0) == (flo < 0)) lo = mid, flo = fm;
        else hi = mid;
      }
      const double r = double(0.5L * (lo + hi));
      if (r < length && (roots == 0 || r > out[roots - 1])) out[roots++] = r;
    }
  }
  return roots;
}

}  // namespace matryoshka
