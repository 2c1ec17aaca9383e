/* The LM kernels of the n_inputs - n_hidden (tanh) - 1 (linear) network (bipedsym.learn.mlp_kernel,
   whose docstring gives each kernel's contract): mlp_residual, mlp_jacobian_rows, gram, chol_solve.
   The portable build compiles this file once per instruction set (mlp_base.c, mlp_avx2.c,
   mlp_avx512.c, named by KNAME; mlp_dispatch.c picks the copy); other builds compile it once
   (mlp_single.c). -ffp-contract=off and no -ffast-math: every rounding as written. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#ifndef KNAME
#define KNAME(f) f /* the portable build compiles this file three times: f_base, f_avx2, f_avx512 */
#endif
#include "mlp_api.h" /* the kernels' prototypes, under KNAME's names */

#define VW 4 /* doubles per vector (simd.h) in every copy: the fixed-order sums' four lanes */
#include "simd.h"

#if defined(BIPEDSYM_PORTABLE)
/* exp by fixed operations (vexp.h), four at a time: +inf above 709 (exp > 8e307), 0 below -708. The
   kernels only need 1 / (exp(z) + 1), which saturates to 0 and 1 at those ends. */
#include "vexp.h"
VINLINE vd kexp4(vd x) {
  const vi hi = x > 709.0, lo = x < -708.0;
  const vd xc = selectv(hi, splatv(709.0), selectv(lo, splatv(-708.0), x));
  return selectv(hi, splatv(INFINITY), selectv(lo, splatv(0.0), exp_in_range(xc)));
}
/* 1 / (exp(z) + 1) in place over z[0..n), four at a time; the tail through the same code. */
VINLINE void logistic_neg(double* z, long n) {
  long k = 0;
  for (; k + 4 <= n; k += 4) storev(z + k, 1.0 / (kexp4(loadv(z + k)) + 1.0));
  for (; k < n; ++k) z[k] = (1.0 / (kexp4(splatv(z[k])) + 1.0))[0];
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
VINLINE vd muladd4(vd a, vd b, vd c) { return a * b + c; }
VINLINE double total4(vd s) { return (s[0] + s[2]) + (s[1] + s[3]); }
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
VINLINE vd half8(v8d s, int hi) {
  return hi ? (vd)_mm512_extractf64x4_pd((__m512d)s, 1) : (vd)_mm512_castpd512_pd256((__m512d)s);
}
#else
VINLINE v8d load44(const double* p, const double* q) {
  v8d v;
  memcpy(&v, p, 32);
  memcpy((double*)&v + 4, q, 32);
  return v;
}
VINLINE v8d dup4(const double* p) { return load44(p, p); }
VINLINE vd half8(v8d s, int hi) { vd h; memcpy(&h, (double*)&s + 4 * hi, 32); return h; }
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
      for (int v = 0; v < GRAM_V; ++v) (s)[u][v] = splatv(0.0);                            \
    for (long n = 0; n < (N4); n += 4) {                                                   \
      vd bb[GRAM_V];                                                                       \
      for (int v = 0; v < GRAM_V; ++v) bb[v] = loadv((b)[v] + n);                          \
      for (int u = 0; u < GRAM_U; ++u) {                                                   \
        const vd au = loadv((a)[u] + n);                                                   \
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
      vd s[GRAM_U][GRAM_V];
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
