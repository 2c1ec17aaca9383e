/* exp by fixed operations, on GCC vector types: the same bits on every IEEE-754 machine (no libm,
   whose exp glibc picks by CPU; the selections as bit masks, so every instruction set vectorises
   it the same way). Shared by the LM kernels (mlp_kernel.h: 1 / (exp(z) + 1)) and the rollout
   kernel (rollout_kernel.h: tanh).

   On simd.h's vector types (`vd`, `vi`: VW doubles and long longs) and its VINLINE (always
   inlined: each instruction-set copy compiles it for its own registers).

   x = k ln2 + r (Cody-Waite, ln2_hi with 21 trailing zero bits: k ln2_hi exact), |r| <= 0.347;
   exp(r) by its Taylor series to degree 13 (truncation < 5e-18), evaluated by Estrin's scheme;
   2^k from the exponent bits. Within ~2 ulp of exp for x in [-708, 709], where 2^k is normal; the
   caller clamps x into that range (and decides what the ends give). NaN stays NaN. */
#ifndef BIPEDSYM_VEXP_H
#define BIPEDSYM_VEXP_H

#include "simd.h"

VINLINE vd exp_in_range(vd x) {
  const vd zero = {0};
  const vd shift = zero + 6755399441055744.0; /* 1.5 * 2^52: x + shift rounds x to an integer */
  const vd t = x * 1.4426950408889634 + shift;
  const vd k = t - shift;
  const vd r = (x - k * 6.93147180369123816490e-01) - k * 1.90821492927058770002e-10;
  const vd r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
  const vd q0 = 1.0 + r, q1 = 0.5 + r * (1.0 / 6.0), q2 = 1.0 / 24.0 + r * (1.0 / 120.0);
  const vd q3 = 1.0 / 720.0 + r * (1.0 / 5040.0), q4 = 1.0 / 40320.0 + r * (1.0 / 362880.0);
  const vd q5 = 1.0 / 3628800.0 + r * (1.0 / 39916800.0), q6 = 1.0 / 479001600.0 + r * (1.0 / 6227020800.0);
  const vd s0 = q0 + r2 * q1, s1 = q2 + r2 * q3, s2 = q4 + r2 * q5;
  const vd p = (s0 + r4 * s1) + r8 * (s2 + r4 * q6);
  const vi bits = ((vi)t - (vi)shift + 1023) << 52; /* k + 1023 in [1, 2046]: a normal 2^k */
  return p * (vd)bits;
}

#endif
