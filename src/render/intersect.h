// Ray-isosurface intersection methods inside one cell. Each is one function over the same input:
// the cubic f(s) = trilinear(entry + s * d) - q on the segment s in [0, length), returning the
// roots it finds in ascending order (at most 3). They trade accuracy for speed differently; the
// accuracy benchmark (`matryoshka bench accuracy`) measures how.
#pragma once
#include <cmath>
#include <string>

#include "render/cubic.h"

namespace matryoshka {

enum class IntersectionMethod { exact, marmitt, neubauer, linear, march, reference };
bool parse_intersection_method(const std::string& name, IntersectionMethod& out);
const char* intersection_method_name(IntersectionMethod method);

// exact: split at the derivative's roots into monotone pieces, then a safeguarded Newton
// iteration to full double precision in each piece that changes sign; extrema lying on the
// isovalue (tangent rays) count as roots. See cubic.h.
inline int intersect_exact(const Cubic& f, double length, double out[3]) { return cubic_roots_on_segment(f, length, out); }

// marmitt (Marmitt et al. 2004): split at the derivative's roots, then repeated linear
// interpolation (secant) on each bracketing piece, in single precision.
int intersect_marmitt(const Cubic& f, double length, double out[3]);
// neubauer (Neubauer et al. 2002): repeated linear interpolation between entry and exit; sees
// only crossings whose entry and exit values differ in sign.
int intersect_neubauer(const Cubic& f, double length, double out[3]);
// linear: one linear interpolation between the entry and exit values.
int intersect_linear(const Cubic& f, double length, double out[3]);
// march: fixed steps of `step` (in ray-parameter units) with a sign test, then bisection, as
// ray marchers such as Open VKL's isosurface mode do.
int intersect_march(const Cubic& f, double length, double step, double out[3]);
// reference: root isolation in long double (derivative splitting, bisection to 1e-15 of the
// segment), reporting touching roots too; the yardstick for the others.
int intersect_reference(const Cubic& f, double length, double out[3]);

inline int intersect(IntersectionMethod method, const Cubic& f, double length, double march_step, double out[3]) {
  switch (method) {
    case IntersectionMethod::exact: return intersect_exact(f, length, out);
    case IntersectionMethod::marmitt: return intersect_marmitt(f, length, out);
    case IntersectionMethod::neubauer: return intersect_neubauer(f, length, out);
    case IntersectionMethod::linear: return intersect_linear(f, length, out);
    case IntersectionMethod::march: return intersect_march(f, length, march_step, out);
    case IntersectionMethod::reference: return intersect_reference(f, length, out);
  }
  return 0;
}

}  // namespace matryoshka
