"""Compiled C kernels of the n_inputs - n_hidden (tanh) - 1 (linear) network for LM training.

An LM epoch on the paper's data (N ~ 6800 samples, P = 50 parameters) is one J^T J (N P^2 / 2
multiply-adds) plus elementwise work: the activations of every trial step and the Jacobian's N x P
entries. Written as torch operations that work is ~40 small passes over memory; here it is two fused
C loops, and J^T J is ``gram`` (portable build) or NumPy's BLAS syrk (native build).

Kernels (theta the flat parameter vector of `bipedsym.learn.networks.MLP`, laid out as
`bipedsym.learn.mlp_layout.MLPLayout` names it: W1 (H, I) row-major, b1 (H), w2 (H), b2; the C code
below reads it in that order. X stored transposed as xt (I, N) so every loop runs along samples):

``mlp_residual(I, H, N, theta, xt, y, r, e, bound) -> sum(e**2)``
    e = w2 . tanh(W1 x + b1) + b2 - y (N,), keeping r = 1 / (exp(2 z) + 1) (H, N) of the hidden
    pre-activations z (tanh z = 1 - 2 r, see `MLPNormalEquations._hidden`). Stops after the block
    of samples where the running sum exceeds `bound` and returns that partial sum (> bound; e and
    r then incomplete): an LM trial step that is bound to be rejected costs a fraction of a pass.
``mlp_jacobian_rows(I, H, N, theta, xt, r, e, jt, sums)``
    from r the rows jt (P, N) = [J' e]^T, J' the Jacobian without its b2 column (all ones):
    d out/dW1[h, i] = w2[h] (1 - a_h^2) x_i, d out/db1[h] = w2[h] (1 - a_h^2), d out/dw2[h] = a_h;
    and the sum of every row, which is what the ones column adds. One Gram matrix of jt and these
    sums give J^T J and J^T e (`normal_equations`).
``gram(R, N, A, G)``, ``chol_solve(P, A, mu, b, L, x, lmin, dmax)``
    G = A A^T in a fixed order; (A + mu I) x = -b by Cholesky (the portable build's LM).

Two builds (`bipedsym.cbuild.build_mode`), both with -ffp-contract=off and no -ffast-math (each
rounding as written, the same operations as the torch path; sums in LANES interleaved partial sums
added in a fixed order, so the vector width the compiler picks changes no bit):

portable (default)
    own exp (fixed operations, four at a time in GCC vector types), and ``gram`` (J^T J in a fixed
    order) and ``chol_solve`` (sequential Cholesky) in place of OpenBLAS's syrk and LAPACK's dposv,
    which pick their kernels, and so their rounding, by CPU; no libm call at all. Compiled for
    generic x86-64, for AVX2 and (``gram`` alone) for AVX-512, the copy picked at load time; all give
    the same bits. The kernels' arithmetic is then the same on every x86-64 CPU (what else LM needs
    is in `bipedsym.learn.lm`).
native
    -march=native, exp vectorised through glibc's libmvec where it exists (x86-64 glibc; elsewhere
    the scalar exp), J^T J by NumPy's BLAS and the solve by LAPACK: ~1.5x faster training here, with
    results that may move in their last bits, and through LM's chaotic path in their third digit,
    between CPUs.
"""

from __future__ import annotations

import ctypes
import math
import platform
from functools import cache
from pathlib import Path

import numpy as np

from bipedsym.cbuild import arch_flags, build_mode, load_library, loads_or_warns
from bipedsym.learn.mlp_layout import MLPLayout

_MLP_C = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

#ifndef KNAME
#define KNAME(f) f /* the portable build compiles this file twice, as f_base and f_avx2 (see build) */
#endif

/* Helpers on vector types are always inlined: each kernel clone must compile them for its own
   instruction set (a call between clones would pass the vectors by two different ABIs). */
#define VINLINE static inline __attribute__((always_inline))
typedef double v4d __attribute__((vector_size(32)));
typedef long long v4i __attribute__((vector_size(32)));
VINLINE v4d load4(const double* p) { v4d v; memcpy(&v, p, sizeof v); return v; }
VINLINE void store4(double* p, v4d v) { memcpy(p, &v, sizeof v); }
VINLINE v4d splat4(double x) { return (v4d){x, x, x, x}; }
VINLINE v4d select4(v4i mask, v4d a, v4d b) { return (v4d)(((v4i)a & mask) | ((v4i)b & ~mask)); }

#if defined(BIPEDSYM_PORTABLE)
/* exp by fixed operations (no libm: glibc picks an FMA or a plain variant by CPU, and libmvec's
   variants differ too), so the same bits on every IEEE-754 machine; four at a time in GCC vector
   types (the selections as bit masks, so every instruction set vectorises it the same way).
   x = k ln2 + r (Cody-Waite, ln2_hi with 21 trailing zero bits: k ln2_hi exact), |r| <= 0.347;
   exp(r) by its Taylor series to degree 13 (truncation < 5e-18), evaluated by Estrin's scheme;
   2^k from the exponent bits. Within ~2 ulp of exp on [-708, 709]; +inf above 709 (exp > 8e307),
   0 below -708; NaN stays NaN. The kernels only need 1 / (exp(z) + 1), which saturates to 0 and 1
   at those ends. */
VINLINE v4d kexp4(v4d x) {
  const v4d shift = splat4(6755399441055744.0); /* 1.5 * 2^52: x + shift rounds x to an integer */
  const v4i hi = x > 709.0, lo = x < -708.0;
  const v4d xc = select4(hi, splat4(709.0), select4(lo, splat4(-708.0), x));
  const v4d t = xc * 1.4426950408889634 + shift;
  const v4d k = t - shift;
  const v4d r = (xc - k * 6.93147180369123816490e-01) - k * 1.90821492927058770002e-10;
  const v4d r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
  const v4d q0 = 1.0 + r, q1 = 0.5 + r * (1.0 / 6.0), q2 = 1.0 / 24.0 + r * (1.0 / 120.0);
  const v4d q3 = 1.0 / 720.0 + r * (1.0 / 5040.0), q4 = 1.0 / 40320.0 + r * (1.0 / 362880.0);
  const v4d q5 = 1.0 / 3628800.0 + r * (1.0 / 39916800.0), q6 = 1.0 / 479001600.0 + r * (1.0 / 6227020800.0);
  const v4d s0 = q0 + r2 * q1, s1 = q2 + r2 * q3, s2 = q4 + r2 * q5;
  const v4d p = (s0 + r4 * s1) + r8 * (s2 + r4 * q6);
  const v4i bits = ((v4i)t - (v4i)shift + 1023) << 52; /* k + 1023 in [1, 2046]: a normal 2^k */
  return select4(hi, splat4(INFINITY), select4(lo, splat4(0.0), p * (v4d)bits));
}
/* 1 / (exp(z) + 1) in place over z[0..n), four at a time; the tail through the same code. */
VINLINE void logistic_neg(double* z, long n) {
  long k = 0;
  for (; k + 4 <= n; k += 4) store4(z + k, 1.0 / (kexp4(load4(z + k)) + 1.0));
  for (; k < n; ++k) z[k] = (1.0 / (kexp4(splat4(z[k])) + 1.0))[0];
}
#else
#if defined(__x86_64__) && defined(__GLIBC__) && !defined(BIPEDSYM_SCALAR_EXP)
/* glibc ships vector variants of exp (libmvec) but declares them only under -ffast-math, which
   would also let the compiler reorder sums; declared here, only exp gets vectorised. */
double exp(double) __attribute__((__simd__("notinbranch")));
#endif
#endif

/* Sums in LANES interleaved partial sums (sample n into lane n % LANES), added in a fixed order at
   the end: the same bits whatever vector width the compiler chose (an omp simd reduction's order
   depends on it, so on -march). */
#define LANES 8
/* BODY once per sample n, with l its lane: whole groups of LANES (vectorised), then the tail. */
#define LANE_LOOP(N, ...)                                                        \
  do {                                                                           \
    const long nn_ = (N) - (N) % LANES;                                          \
    for (long n0_ = 0; n0_ < nn_; n0_ += LANES)                                  \
      for (int l = 0; l < LANES; ++l) { const long n = n0_ + l; __VA_ARGS__ }    \
    for (int l = 0; nn_ + l < (N); ++l) { const long n = nn_ + l; __VA_ARGS__ }  \
  } while (0)
VINLINE double lanes_total(const double* s) {
  return ((s[0] + s[4]) + (s[2] + s[6])) + ((s[1] + s[5]) + (s[3] + s[7]));
}

#define BLOCK 512 /* samples per block: the block's pre-activations stay in L1 */

double KNAME(mlp_residual)(int I, int H, long N, const double* th, const double* xt, const double* y,
                    double* r, double* e, double bound) {
  const double* W1 = th;
  const double* b1 = th + (long)H * I;
  const double* w2 = b1 + H;
  /* out = w2 . (1 - 2 r) + b2 = (sum(w2) + b2) - 2 w2 . r */
  double c = w2[H];
  for (int j = 0; j < H; ++j) c += w2[j];
  double sse = 0.0;
  for (long n0 = 0; n0 < N; n0 += BLOCK) {
    const long nb = N - n0 < BLOCK ? N - n0 : BLOCK;
    double* eb = e + n0;
    for (long n = 0; n < nb; ++n) eb[n] = c - y[n0 + n];
    for (int j = 0; j < H; ++j) {
      double* z = r + (long)j * N + n0;
      const double bj = 2.0 * b1[j];
      for (long n = 0; n < nb; ++n) z[n] = bj;
      for (int i = 0; i < I; ++i) {
        const double wji = 2.0 * W1[(long)j * I + i];
        const double* xi = xt + (long)i * N + n0;
        for (long n = 0; n < nb; ++n) z[n] += wji * xi[n];
      }
      const double m = -2.0 * w2[j];
#if defined(BIPEDSYM_PORTABLE)
      logistic_neg(z, nb);
      for (long n = 0; n < nb; ++n) eb[n] += m * z[n];
#else
      #pragma omp simd
      for (long n = 0; n < nb; ++n) {
        /* exp overflow (z > 709) gives r = 0, tanh = 1: saturates cleanly */
        const double v = 1.0 / (exp(z[n]) + 1.0);
        z[n] = v;
        eb[n] += m * v;
      }
#endif
    }
    for (long n = 0; n < nb; ++n) sse += eb[n] * eb[n];
    if (sse > bound) break; /* terms are >= 0: the full sum is larger still */
  }
  return sse;
}

/* jt (P, N): the Jacobian's rows but b2's (all ones), then e; sums (P,) the sum of each row
   (b2's entries of J^T J and J^T e, without a syrk row of ones: 51 rows cost ~10 % more than 50). */
void KNAME(mlp_jacobian_rows)(int I, int H, long N, const double* th, const double* xt, const double* r,
                       const double* e, double* jt, double* sums) {
  const double* w2 = th + (long)H * I + H;
  const long P = (long)H * I + 2 * H + 1;
  for (int j = 0; j < H; ++j) {
    const double* rj = r + (long)j * N;
    double* d = jt + ((long)H * I + j) * N;
    double* a = jt + ((long)H * I + H + j) * N;
    const double wj = w2[j];
    double sd[LANES] = {0.0}, sa[LANES] = {0.0};
    LANE_LOOP(N,
      const double an = 1.0 - 2.0 * rj[n];
      const double dn = (1.0 - an * an) * wj;
      a[n] = an;
      d[n] = dn;
      sa[l] += an;
      sd[l] += dn;
    );
    sums[H * I + j] = lanes_total(sd);
    sums[H * I + H + j] = lanes_total(sa);
    for (int i = 0; i < I; ++i) {
      double* row = jt + ((long)j * I + i) * N;
      const double* xi = xt + (long)i * N;
      double sr[LANES] = {0.0};
      LANE_LOOP(N,
        const double v = d[n] * xi[n];
        row[n] = v;
        sr[l] += v;
      );
      sums[j * I + i] = lanes_total(sr);
    }
  }
  double* er = jt + (P - 1) * N;
  double se[LANES] = {0.0};
  LANE_LOOP(N,
    er[n] = e[n];
    se[l] += e[n];
  );
  sums[P - 1] = lanes_total(se);
}

/* G (R, R) = A A^T for A (R, N) row-major, every entry in 4 partial sums (sample n into lane n % 4,
   the lanes added as (s0 + s2) + (s1 + s3)) of a product and a sum each (no fma: with contraction
   off they are rounded as written, so the same bits on every CPU at full speed, where an explicit
   fma would run in software on CPUs without FMA units); unlike a BLAS syrk, whose kernel, and so
   its rounding, OpenBLAS picks by CPU. Blocks of GRAM_U x GRAM_V rows, accumulators in registers:
   the block size only decides which entries share a pass over the samples, never an entry's
   operations, so every copy gives the same bits. With 4 x 2 blocks J^T J was ~90 % of an LM epoch of
   the state models' networks (P ~ 360-500); the loop is bound by the arithmetic units, hence a block
   as large as the registers hold: 4 x 2 in SSE2's 16 registers of 2 lanes, 6 x 2 with AVX2, and
   with AVX-512 8 x 4, two entries' four lanes in one 8-lane register (docs/performance.md has the
   measured speeds). */
VINLINE v4d muladd4(v4d a, v4d b, v4d c) { return a * b + c; }
VINLINE double total4(v4d s) { return (s[0] + s[2]) + (s[1] + s[3]); }
#if defined(__AVX512F__) || defined(BIPEDSYM_GRAM_8X4)
#define GRAM_U 8
#define GRAM_V 4
typedef double v8d __attribute__((vector_size(64)));
/* [p[0..3] | q[0..3]]: the four lanes of two entries side by side; [p[0..3] | p[0..3]]; the halves.
   With AVX-512 by its intrinsics (any GCC or clang); BIPEDSYM_GRAM_8X4 (tests) builds the same
   block from plain vector types on any CPU, so the 8 x 4 arithmetic is checked where AVX-512 is not. */
#if defined(__AVX512F__)
#include <immintrin.h>
VINLINE v8d load44(const double* p, const double* q) {
  return (v8d)_mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_loadu_pd(p)), _mm256_loadu_pd(q), 1);
}
VINLINE v8d dup4(const double* p) { return (v8d)_mm512_broadcast_f64x4(_mm256_loadu_pd(p)); }
VINLINE v4d half8(v8d s, int hi) {
  return hi ? (v4d)_mm512_extractf64x4_pd((__m512d)s, 1) : (v4d)_mm512_castpd512_pd256((__m512d)s);
}
#else
VINLINE v8d load44(const double* p, const double* q) {
  v8d v;
  memcpy(&v, p, 32);
  memcpy((double*)&v + 4, q, 32);
  return v;
}
VINLINE v8d dup4(const double* p) { return load44(p, p); }
VINLINE v4d half8(v8d s, int hi) { v4d h; memcpy(&h, (double*)&s + 4 * hi, 32); return h; }
#endif
#define GRAM_BLOCK(s, a, b, N4)                                                            \
  do {                                                                                     \
    v8d s8[GRAM_U][GRAM_V / 2] = {{{0}}};                                                  \
    for (long n = 0; n < (N4); n += 4) {                                                   \
      v8d bb[GRAM_V / 2];                                                                  \
      for (int w = 0; w < GRAM_V / 2; ++w) bb[w] = load44((b)[2 * w] + n, (b)[2 * w + 1] + n); \
      for (int u = 0; u < GRAM_U; ++u) {                                                   \
        const v8d au = dup4((a)[u] + n);                                                   \
        for (int w = 0; w < GRAM_V / 2; ++w) s8[u][w] = au * bb[w] + s8[u][w];             \
      }                                                                                    \
    }                                                                                      \
    for (int u = 0; u < GRAM_U; ++u)                                                       \
      for (int w = 0; w < GRAM_V / 2; ++w) {                                               \
        (s)[u][2 * w] = half8(s8[u][w], 0);                                                \
        (s)[u][2 * w + 1] = half8(s8[u][w], 1);                                            \
      }                                                                                    \
  } while (0)
#else
#if defined(__AVX2__)
#define GRAM_U 6
#else
#define GRAM_U 4
#endif
#define GRAM_V 2
#define GRAM_BLOCK(s, a, b, N4)                                                            \
  do {                                                                                     \
    for (int u = 0; u < GRAM_U; ++u)                                                       \
      for (int v = 0; v < GRAM_V; ++v) (s)[u][v] = splat4(0.0);                            \
    for (long n = 0; n < (N4); n += 4) {                                                   \
      v4d bb[GRAM_V];                                                                      \
      for (int v = 0; v < GRAM_V; ++v) bb[v] = load4((b)[v] + n);                          \
      for (int u = 0; u < GRAM_U; ++u) {                                                   \
        const v4d au = load4((a)[u] + n);                                                  \
        for (int v = 0; v < GRAM_V; ++v) (s)[u][v] = muladd4(au, bb[v], (s)[u][v]);        \
      }                                                                                    \
    }                                                                                      \
  } while (0)
#endif
void KNAME(gram)(int R, long N, const double* A, double* G) {
  const long N4 = N - N % 4;
  for (int i0 = 0; i0 < R; i0 += GRAM_U) {
    const double* a[GRAM_U];
    for (int u = 0; u < GRAM_U; ++u) a[u] = A + (long)(i0 + u < R ? i0 + u : R - 1) * N;
    /* blocks from the one holding the diagonal entry (i0, i0) on; entries below it are skipped */
    for (int j0 = i0 - i0 % GRAM_V; j0 < R; j0 += GRAM_V) {
      const double* b[GRAM_V];
      for (int v = 0; v < GRAM_V; ++v) b[v] = A + (long)(j0 + v < R ? j0 + v : R - 1) * N;
      v4d s[GRAM_U][GRAM_V];
      GRAM_BLOCK(s, a, b, N4);
      for (long n = N4; n < N; ++n) /* the tail, sample n in lane n % 4 */
        for (int u = 0; u < GRAM_U; ++u)
          for (int v = 0; v < GRAM_V; ++v) s[u][v][n - N4] += a[u][n] * b[v][n];
      for (int u = 0; u < GRAM_U && i0 + u < R; ++u)
        for (int v = 0; v < GRAM_V && j0 + v < R; ++v)
          if (j0 + v >= i0 + u) G[(long)(i0 + u) * R + j0 + v] = G[(long)(j0 + v) * R + i0 + u] = total4(s[u][v]);
    }
  }
}
#undef GRAM_U
#undef GRAM_V
#undef GRAM_BLOCK

/* Solve (A + mu I) x = -b, A (P, P) symmetric, by Cholesky with sequential sums (the same bits on
   every CPU, unlike LAPACK's blocked, CPU-dispatched potrf). L (P, P) is workspace: the factor by
   columns, L[k P + i] = L_ik, so that the update of column j by each earlier column k runs along
   contiguous rows i, vectorised across i; every entry still takes its products in the order
   k = 0, 1, ..., j - 1, as a row-by-row loop would (1.8x faster for P ~ 500, where, with the faster
   J^T J, the solve had become a quarter of an LM epoch). Returns 0, or j + 1 when pivot j is not
   positive; *lmin the smallest diagonal of L, *dmax the largest diagonal of A + mu I (the caller's
   test for a pivot at rounding level). */
int KNAME(chol_solve)(int P, const double* A, double mu, const double* b, double* L, double* x,
               double* lmin, double* dmax) {
  double dm = -INFINITY, lm = INFINITY;
  for (int j = 0; j < P; ++j) dm = fmax(dm, A[(long)j * P + j] + mu);
  *dmax = dm;
  for (int j = 0; j < P; ++j) {
    double* restrict col = L + (long)j * P;
    double s = A[(long)j * P + j] + mu;
    for (int k = 0; k < j; ++k) s -= L[(long)k * P + j] * L[(long)k * P + j];
    if (!(s > 0.0)) { *lmin = 0.0; return j + 1; }
    const double ljj = sqrt(s);
    lm = ljj < lm ? ljj : lm;
    col[j] = ljj;
    for (int i = j + 1; i < P; ++i) col[i] = A[(long)i * P + j];
    for (int k = 0; k < j; ++k) {
      const double* restrict ck = L + (long)k * P;
      const double ljk = ck[j];
      for (int i = j + 1; i < P; ++i) col[i] -= ck[i] * ljk;
    }
    for (int i = j + 1; i < P; ++i) col[i] /= ljj;
  }
  *lmin = lm;
  for (int i = 0; i < P; ++i) { /* L y = -b */
    double t = -b[i];
    for (int k = 0; k < i; ++k) t -= L[(long)k * P + i] * x[k];
    x[i] = t / L[(long)i * P + i];
  }
  for (int i = P - 1; i >= 0; --i) { /* L^T x = y */
    double t = x[i];
    for (int k = i + 1; k < P; ++k) t -= L[(long)i * P + k] * x[k];
    x[i] = t / L[(long)i * P + i];
  }
  return 0;
}
"""

_DISPATCH_C = r"""
/* The portable build's entry points: the AVX2 copy where the CPU has AVX2, else the generic x86-64
   one, and for gram the AVX-512 copy where the CPU (and the OS) has AVX-512F; all compute the same
   bits (no contraction, fixed-order sums), the vector ones four at a time. */
double mlp_residual_base(int, int, long, const double*, const double*, const double*, double*, double*, double);
double mlp_residual_avx2(int, int, long, const double*, const double*, const double*, double*, double*, double);
void mlp_jacobian_rows_base(int, int, long, const double*, const double*, const double*, const double*, double*,
                            double*);
void mlp_jacobian_rows_avx2(int, int, long, const double*, const double*, const double*, const double*, double*,
                           double*);
void gram_base(int, long, const double*, double*);
void gram_avx2(int, long, const double*, double*);
void gram_avx512(int, long, const double*, double*);
int chol_solve_base(int, const double*, double, const double*, double*, double*, double*, double*);
int chol_solve_avx2(int, const double*, double, const double*, double*, double*, double*, double*);

int bipedsym_hardware_avx2(void) {
  static int has = -1;
  if (has < 0) {
    __builtin_cpu_init();
    has = __builtin_cpu_supports("avx2");
  }
  return has;
}
int bipedsym_hardware_avx512(void) {
  static int has = -1;
  if (has < 0) {
    __builtin_cpu_init();
    has = __builtin_cpu_supports("avx512f"); /* libgcc also checks that the OS saves the zmm state */
  }
  return has;
}
double mlp_residual(int I, int H, long N, const double* th, const double* xt, const double* y, double* r,
                    double* e, double bound) {
  return (bipedsym_hardware_avx2() ? mlp_residual_avx2 : mlp_residual_base)(I, H, N, th, xt, y, r, e, bound);
}
void mlp_jacobian_rows(int I, int H, long N, const double* th, const double* xt, const double* r, const double* e,
                       double* jt, double* sums) {
  (bipedsym_hardware_avx2() ? mlp_jacobian_rows_avx2 : mlp_jacobian_rows_base)(I, H, N, th, xt, r, e, jt, sums);
}
void gram(int R, long N, const double* A, double* G) {
  (bipedsym_hardware_avx512() ? gram_avx512 : bipedsym_hardware_avx2() ? gram_avx2 : gram_base)(R, N, A, G);
}
int chol_solve(int P, const double* A, double mu, const double* b, double* L, double* x, double* lmin,
               double* dmax) {
  return (bipedsym_hardware_avx2() ? chol_solve_avx2 : chol_solve_base)(P, A, mu, b, L, x, lmin, dmax);
}
"""

_BASE_C = '#define KNAME(f) f##_base\n#include "mlp_kernel.h"\n'
_AVX2_C = '#pragma GCC target("avx2")\n#define KNAME(f) f##_avx2\n#include "mlp_kernel.h"\n'
# only its gram is called (`_DISPATCH_C`): the other kernels' time is in exp and memory, not in vector width
_AVX512_C = '#pragma GCC target("avx512f")\n#define KNAME(f) f##_avx512\n#include "mlp_kernel.h"\n'

_FLAGS: tuple[str, ...] = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd")
if platform.machine() in ("x86_64", "AMD64"):
    # gcc's znver1 tuning splits vectors to 128 bits; 4-wide exp is ~1.4x faster there (measured).
    _FLAGS += ("-mprefer-vector-width=256",)
_HINT = "; training falls back to its torch path (~1.35x slower)"


def portable() -> bool:
    """Whether the kernels are the portable build (`bipedsym.cbuild.build_mode`): own exp, fixed-order
    sums, `gram` and `chol_solve` in place of BLAS/LAPACK, so LM's path is the same on every CPU."""
    return build_mode() == "portable"


def build(vector_exp: bool = True, extra_flags: tuple[str, ...] = ()) -> ctypes.CDLL:
    """Compile the kernels (cached, `bipedsym.cbuild`) for the current build; returns them loaded.
    Native build: `vector_exp` False, or no libmvec to link, gives the same code with the scalar
    exp. The portable build has its own exp and ignores `vector_exp`. `extra_flags` (tests): added
    to the compiler's flags, e.g. to build the portable kernels for one instruction set only."""

    def write_sources(tmp: Path) -> list[Path]:
        src = tmp / "mlp_kernel.c"
        src.write_text(_MLP_C)
        return [src]

    def write_dispatched(tmp: Path) -> list[Path]:
        (tmp / "mlp_kernel.h").write_text(_MLP_C)
        (tmp / "base.c").write_text(_BASE_C)
        (tmp / "avx2.c").write_text(_AVX2_C)
        (tmp / "avx512.c").write_text(_AVX512_C)
        (tmp / "dispatch.c").write_text(_DISPATCH_C)
        return [tmp / "base.c", tmp / "avx2.c", tmp / "avx512.c", tmp / "dispatch.c"]

    flags = (*_FLAGS, *arch_flags(), *extra_flags)
    if portable():
        # Generic x86-64 code plus an AVX2 copy (and an AVX-512 gram), picked at load time by the
        # CPU; all give the same bits (no contraction, fixed-order sums). -DBIPEDSYM_NO_CLONES
        # (tests) builds the one copy the flags ask for.
        single = platform.machine() not in ("x86_64", "AMD64") or "-DBIPEDSYM_NO_CLONES" in extra_flags
        sources = write_sources if single else write_dispatched
        return load_library("mlp_kernel_portable", [_MLP_C, _DISPATCH_C, _BASE_C, _AVX2_C, _AVX512_C], sources,
                            (*flags, "-DBIPEDSYM_PORTABLE"), hint=_HINT)
    if vector_exp:
        try:
            return load_library("mlp_kernel", [_MLP_C], write_sources, flags, ("-lm", "-lmvec"), hint=_HINT)
        except RuntimeError as exc:
            if "cannot run the C compiler" in str(exc):
                raise
            # not glibc x86-64, or a toolchain without libmvec: the scalar exp below
    return load_library("mlp_kernel_scalar", [_MLP_C], write_sources, (*flags, "-DBIPEDSYM_SCALAR_EXP"), hint=_HINT)


@cache
def _library(mode: str, vector_exp: bool, extra_flags: tuple[str, ...]) -> ctypes.CDLL:
    lib = build(vector_exp, extra_flags)
    lib.mlp_residual.restype = ctypes.c_double
    lib.mlp_residual.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long] + [ctypes.c_void_p] * 5 + [ctypes.c_double]
    lib.mlp_jacobian_rows.restype = None
    lib.mlp_jacobian_rows.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long] + [ctypes.c_void_p] * 6
    lib.gram.restype = None
    lib.gram.argtypes = [ctypes.c_int, ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p]
    lib.chol_solve.restype = ctypes.c_int
    lib.chol_solve.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_double, *[ctypes.c_void_p] * 5]
    return lib


def library(vector_exp: bool = True, extra_flags: tuple[str, ...] = ()) -> ctypes.CDLL:
    """The loaded kernels of the current build (built on first use; `build` for the arguments).
    Raises RuntimeError when no C compiler works."""
    return _library(build_mode(), bool(vector_exp) or portable(), tuple(extra_flags))


@cache
def _available(mode: str) -> bool:
    return loads_or_warns(library, "the compiled LM kernels are unavailable, training uses the torch path (~1.35x "
                          "slower)", stacklevel=3)


def available() -> bool:
    """Whether the kernels compile and load on this machine (for the current build)."""
    return _available(build_mode())


def chol_solve(a: np.ndarray, mu: float, b: np.ndarray, lib: ctypes.CDLL | None = None
               ) -> tuple[np.ndarray, int, float, float]:
    """The portable damped solve: x of (a + mu I) x = -b by the kernels' sequential Cholesky.

    Parameters
    ----------
    a : array (P, P), float64, symmetric
    mu : float
    b : array (P,), float64
    lib : the loaded kernels to use (default `library()`; tests pass a build of their own)

    Returns
    -------
    x : array (P,)
    info : int
        0, or j + 1 when pivot j was not positive (x then undefined).
    l_min, d_max : float
        Smallest diagonal of the Cholesky factor; largest diagonal of a + mu I.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    n = a.shape[0]
    if a.shape != (n, n) or b.shape != (n,):
        raise ValueError(f"chol_solve needs a (P, P) and b (P,), got {a.shape} and {b.shape}")
    work, x = np.empty((n, n)), np.empty(n)
    l_min, d_max = ctypes.c_double(), ctypes.c_double()
    info = (lib or library()).chol_solve(n, a.ctypes.data, float(mu), b.ctypes.data, work.ctypes.data, x.ctypes.data,
                                ctypes.byref(l_min), ctypes.byref(d_max))
    return x, int(info), l_min.value, d_max.value


class MLPKernel:
    """The kernels bound to one data set, with their buffers.

    Parameters
    ----------
    xt : array (I, N), float64, C-contiguous
        Inputs, one row per feature.
    y : array (N,), float64
        Targets.
    n_hidden : int
    vector_exp : bool
        Native build: use the libmvec build where it exists (default); False: the scalar-exp build.
    extra_flags : tuple of str
        Added compiler flags (`build`; tests).

    Attributes
    ----------
    r : array (H, N)
        1 / (exp(2 z) + 1) of the last `residual` call.
    e : array (N,)
        Residual of the last `residual` call.
    """

    def __init__(self, xt: np.ndarray, y: np.ndarray, n_hidden: int, vector_exp: bool = True,
                 extra_flags: tuple[str, ...] = ()):
        self.xt = np.ascontiguousarray(xt, dtype=np.float64)
        self.y = np.ascontiguousarray(y, dtype=np.float64)
        if self.xt.ndim != 2 or self.xt.shape[1] < 1:
            raise ValueError(f"xt must be (n_inputs, N) with N >= 1, got shape {self.xt.shape}")
        self.n_inputs, self.n = self.xt.shape
        if self.y.shape != (self.n,):
            raise ValueError(f"y must have shape ({self.n},) to match xt {self.xt.shape}, got {self.y.shape}")
        if int(n_hidden) != n_hidden or n_hidden < 1:
            raise ValueError(f"n_hidden == {n_hidden!r}, must be an integer >= 1")
        self.n_hidden = int(n_hidden)
        self._lib = library(vector_exp, extra_flags)
        self._portable = portable()
        self.layout = MLPLayout(self.n_inputs, self.n_hidden)
        self.n_params = self.layout.size
        self.r = np.empty((self.n_hidden, self.n))
        self.e = np.empty(self.n)
        self._jt: np.ndarray | None = None  # (P, N), on the first normal_equations call
        self._sums = np.empty(self.n_params)
        self._jtj = np.empty((self.n_params, self.n_params))
        self._gram = np.empty((self.n_params, self.n_params))
        self._jte = np.empty(self.n_params)
        self._fixed = (self.n_inputs, self.n_hidden, self.n)
        self._data = tuple(a.ctypes.data for a in (self.xt, self.y, self.r, self.e))  # kept alive by self

    def _theta_ptr(self, theta: np.ndarray) -> int:
        if theta.dtype != np.float64 or theta.shape != (self.n_params,) or not theta.flags.c_contiguous:
            raise ValueError(f"theta must be a contiguous float64 vector of shape ({self.n_params},), "
                             f"got {theta.dtype} {theta.shape}")
        return theta.ctypes.data

    def residual(self, theta: np.ndarray, bound: float = math.inf) -> float:
        """Fill `e` and `r` at theta (P,); returns sum(e**2). With a finite `bound` it may stop as soon
        as the sum exceeds it and return that partial sum (> bound, `e` and `r` incomplete)."""
        return self._lib.mlp_residual(*self._fixed, self._theta_ptr(theta), *self._data, bound)

    def normal_equations(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J^T J (P, P) and J^T e (P,) at theta, from the last `residual` call (which must be at this
        theta and complete); reused buffers, overwritten by the next call."""
        ptr = self._theta_ptr(theta)
        if self._jt is None:
            self._jt = np.empty((self.n_params, self.n))
        self._lib.mlp_jacobian_rows(*self._fixed, ptr, self._data[0], *self._data[2:], self._jt.ctypes.data,
                                    self._sums.ctypes.data)
        b2 = self.layout.b2  # the last parameter: its all-ones column is left out of jt
        if self._portable:  # [[J'^T J', J'^T e], [e^T J', e^T e]]
            g = self._gram
            self._lib.gram(self.n_params, self.n, self._jt.ctypes.data, g.ctypes.data)
        else:
            g = self._jt @ self._jt.T  # a syrk
        jtj, jte, sums = self._jtj, self._jte, self._sums
        jtj[:b2, :b2] = g[:b2, :b2]
        jtj[:b2, b2] = jtj[b2, :b2] = sums[:b2]
        jtj[b2, b2] = self.n
        jte[:b2] = g[:b2, b2]
        jte[b2] = sums[b2]
        return jtj, jte
