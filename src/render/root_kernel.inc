// Included by pixel_batch.cpp once per build (baseline, AVX2, AVX-512), each time inside its own
// namespace with MATRYOSHKA_ROOT_TARGET naming the build's target and MATRYOSHKA_ROOT_BYTES its
// vectors' width: the root batch's kernel.
// GCC lowers vector selections and comparisons lane by lane in a function not built for the
// vector's width, before it is inlined into one that is, so every function here carries the
// target itself.
//
// bracketed_root (cubic.h) for every entry at once, a vector of them at a time: each pass of the
// loop is one of its iterations for every vector, its returns selections that retire a lane,
// until none is left running. The operations are the scalar function's, in its order, so each
// lane ends on the very bits it would (without fused multiply-adds, as this file is built).
// Written with GCC's vector extensions, which clang shares.
typedef double Doubles __attribute__((vector_size(MATRYOSHKA_ROOT_BYTES)));
typedef int64_t Lanes __attribute__((vector_size(MATRYOSHKA_ROOT_BYTES)));  // per lane all ones (true) or zero
constexpr int kRootLanes = MATRYOSHKA_ROOT_BYTES / 8;
static_assert(kRootPadding % kRootLanes == 0);

MATRYOSHKA_ROOT_TARGET __attribute__((always_inline)) inline Doubles load_lanes(const double* p) {
  Doubles v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
MATRYOSHKA_ROOT_TARGET __attribute__((always_inline)) inline Doubles absolute(Doubles v) {
  return (Doubles)((Lanes)v & std::numeric_limits<int64_t>::max());
}
// m ? a : b lane by lane, as bit operations.
MATRYOSHKA_ROOT_TARGET __attribute__((always_inline)) inline Doubles pick(Lanes m, Doubles a, Doubles b) {
  return (Doubles)(((Lanes)a & m) | ((Lanes)b & ~m));
}
MATRYOSHKA_ROOT_TARGET __attribute__((always_inline)) inline bool any_lane(Lanes m) {
  int64_t any = 0;
  for (int l = 0; l < kRootLanes; ++l) any |= m[l];
  return any != 0;
}

MATRYOSHKA_ROOT_TARGET __attribute__((always_inline)) inline void root_kernel(RootBatch& batch) {
  for (int k = batch.count; k % kRootPadding != 0; ++k) {  // padding: a valid crossing, never running
    batch.a[k] = batch.b[k] = batch.c[k] = 0, batch.d[k] = -1;
    batch.length[k] = 1, batch.v0[k] = -1, batch.v1[k] = 1;
  }
  constexpr int kGroups = RootBatch::kCapacity / kRootLanes;
  const int groups = (batch.count + kRootLanes - 1) / kRootLanes;
  // Every group's state, stepped together: the groups' steps are independent, so each one's
  // latency (a division and a Horner chain) hides behind the others'.
  Doubles x[kGroups], lo[kGroups], hi[kGroups], f_lo[kGroups], root[kGroups];
  Lanes running[kGroups];
  const Doubles zero = {};
  for (int g = 0; g < groups; ++g) {
    const int base = g * kRootLanes;
    lo[g] = zero, hi[g] = load_lanes(batch.length + base), f_lo[g] = load_lanes(batch.v0 + base);
    const Doubles f_hi = load_lanes(batch.v1 + base);
    // Start from the secant point, or the middle where it falls outside.
    const Doubles secant = lo[g] + (hi[g] - lo[g]) * f_lo[g] / (f_lo[g] - f_hi), middle = 0.5 * (lo[g] + hi[g]);
    x[g] = pick((secant > lo[g]) & (secant < hi[g]), secant, middle);
    root[g] = x[g];
    for (int l = 0; l < kRootLanes; ++l) running[g][l] = base + l < batch.count ? -1 : 0;
  }
  for (int iteration = 0; iteration < 100; ++iteration) {
    Lanes any = {};
    for (int g = 0; g < groups; ++g) {
      const int base = g * kRootLanes;
      const Doubles A = load_lanes(batch.a + base), B = load_lanes(batch.b + base), C = load_lanes(batch.c + base),
                    D = load_lanes(batch.d + base);
      const Doubles X = x[g];
      const Doubles fx = ((A * X + B) * X + C) * X + D;
      const Lanes same_side = (fx < 0) == (f_lo[g] < 0);
      const Doubles L = pick(same_side, X, lo[g]), FL = pick(same_side, fx, f_lo[g]), H = pick(same_side, hi[g], X);
      const Doubles slope = (3 * A * X + 2 * B) * X + C;
      const Lanes has_slope = slope != 0;
      const Doubles mid = 0.5 * (L + H);
      const Doubles next = pick(has_slope, X - fx / slope, mid);
      const Doubles tolerance = 1e-15 * (1 + absolute(X)), step = absolute(next - X);
      const Lanes inside = (next > L) & (next < H);
      const Lanes converged = has_slope & (step <= tolerance);
      const Lanes quadratic = has_slope & inside & (absolute(3 * A * X + B) * step * step <= tolerance * absolute(slope));
      const Doubles bounded = pick(inside, next, mid);
      const Lanes settled = (absolute(bounded - X) <= tolerance) | (H - L <= 1e-15 * (1 + absolute(L)));
      const Lanes found = fx == 0;
      // The returns in bracketed_root's order.
      Doubles result = pick(quadratic, next, bounded);
      result = pick(converged, pick(inside, next, X), result);
      result = pick(found, X, result);
      const Lanes done = found | converged | quadratic | settled;
      const Lanes run = running[g];
      root[g] = pick(run, pick(done, result, bounded), root[g]);
      lo[g] = pick(run, L, lo[g]);
      hi[g] = pick(run, H, hi[g]);
      f_lo[g] = pick(run, FL, f_lo[g]);
      x[g] = pick(run, bounded, X);
      running[g] = run & ~done;
      any |= running[g];
    }
    if (!any_lane(any)) break;
  }
  for (int g = 0; g < groups; ++g) std::memcpy(batch.root + g * kRootLanes, &root[g], sizeof root[g]);
}

