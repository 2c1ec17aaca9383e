/* The rollout kernel of the learned models (bipedsym.learn.rollout_kernel, whose docstring gives its
   contract): whole rollouts of a fused network, its inputs gathered and its state updated in C.
   The portable x86-64 build compiles this file once per instruction set (rollout_base.c,
   rollout_avx2.c, rollout_avx512.c, named by KNAME; rollout_dispatch.c picks the copy); other
   builds compile it once (rollout_single.c). Products and sums contract to FMA where the copy's
   instruction set has it. */
#include <math.h>

#include "rollout_limits.h"
#include "terrain.h"

#ifndef KNAME
#define KNAME(f) f /* the portable x86-64 build compiles this file three times: f_base, f_avx2, f_avx512 */
#endif
#include "rollout_api.h" /* the kernel's prototypes, under KNAME's names */

#ifndef VW /* doubles per vector: 8 where AVX-512 is on, else 4 (two SSE2 registers on generic x86-64) */
#if defined(__AVX512F__)
#define VW 8
#else
#define VW 4
#endif
#endif
#include "simd.h"

/* tanh(z) = 1 - 2 / (exp(2 z) + 1), VW at a time, exp by vexp.h, its argument 2z clamped to
   [-40, 40]: there tanh is +-1 in double precision. NaN stays NaN (the comparisons are false for
   it, so the clamp keeps it). */
#include "vexp.h"
VINLINE vd ktanh(vd z) {
  const vd x2 = z + z;
  const vi hi = x2 > 40.0, lo = x2 < -40.0;
  const vd x = selectv(hi, splatv(40.0), selectv(lo, splatv(-40.0), x2));
  return 1.0 - 2.0 / (exp_in_range(x) + 1.0);
}

void KNAME(tanh_array)(long n, const double* z, double* out) {
  long k = 0;
  for (; k + VW <= n; k += VW) storev(out + k, ktanh(loadv(z + k)));
  for (; k < n; ++k) out[k] = ktanh(splatv(z[k]))[0];
}

/* Eight interleaved partial sums (term h into lane h % 8) whatever VW, added in a fixed order. */
#if VW == 8
typedef struct { vd a; } sum8;
VINLINE sum8 sum_zero(void) { sum8 s = {splatv(0.0)}; return s; }
VINLINE sum8 sum_add(sum8 s, const double* w, const double* a) { s.a = s.a + loadv(w) * loadv(a); return s; }
VINLINE double sum_total(sum8 s) {
  const vd v = s.a;
  return ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]));
}
#define GROUP 7 /* outputs per pass over the hidden units: 7 independent sums in flight */
#else
typedef struct { vd a, b; } sum8;
VINLINE sum8 sum_zero(void) { sum8 s = {splatv(0.0), splatv(0.0)}; return s; }
VINLINE sum8 sum_add(sum8 s, const double* w, const double* a) {
  s.a = s.a + loadv(w) * loadv(a);
  s.b = s.b + loadv(w + 4) * loadv(a + 4);
  return s;
}
VINLINE double sum_total(sum8 s) {
  return ((s.a[0] + s.b[0]) + (s.a[2] + s.b[2])) + ((s.a[1] + s.b[1]) + (s.a[3] + s.b[3]));
}
#define GROUP 4
#endif

/* d (O) = W2 tanh(W1 x + b1) + b2; H a multiple of 8, W1T (I, H) row-major (the first layer's
   columns), W2 (O, H) row-major. z[h] = b1[h] + x[0] W1[h, 0] + x[1] W1[h, 1] + ... in input
   order, VW hidden units at a time; d[o] = b2[o] + W2[o] . a in eight partial sums (`sum8`). */
VINLINE void fused(int I, int H, int O, const double* w1t, const double* b1, const double* w2, const double* b2,
                   const double* x, double* d) {
  double z[ROLLOUT_MAX_HIDDEN] __attribute__((aligned(64)));
  /* NB vectors of hidden units in registers, one pass over the inputs: NB independent sums in flight */
#define W1_BLOCK(NB)                                                        \
  do {                                                                      \
    vd acc[NB];                                                             \
    for (int u = 0; u < NB; ++u) acc[u] = loadv(b1 + h + u * VW);           \
    for (int i = 0; i < I; ++i) {                                           \
      const vd xi = splatv(x[i]);                                           \
      const double* wi = w1t + (long)i * H + h;                             \
      for (int u = 0; u < NB; ++u) acc[u] = acc[u] + loadv(wi + u * VW) * xi; \
    }                                                                       \
    for (int u = 0; u < NB; ++u) storev(z + h + u * VW, acc[u]);            \
    h += NB * VW;                                                           \
  } while (0)
  int h = 0;
#if VW == 8 /* 32 vector registers: up to 16 vectors (128 units) at once */
  while (H - h >= 16 * VW) W1_BLOCK(16);
  switch ((H - h) / VW) {
    case 15: W1_BLOCK(15); break;
    case 14: W1_BLOCK(14); break;
    case 13: W1_BLOCK(13); break;
    case 12: W1_BLOCK(12); break;
    case 11: W1_BLOCK(11); break;
    case 10: W1_BLOCK(10); break;
    case 9: W1_BLOCK(9); break;
    case 8: W1_BLOCK(8); break;
#else /* 16: up to 8 (32 or 64 units) */
  while (H - h >= 8 * VW) W1_BLOCK(8);
  switch ((H - h) / VW) {
#endif
    case 7: W1_BLOCK(7); break;
    case 6: W1_BLOCK(6); break;
    case 5: W1_BLOCK(5); break;
    case 4: W1_BLOCK(4); break;
    case 3: W1_BLOCK(3); break;
    case 2: W1_BLOCK(2); break;
    case 1: W1_BLOCK(1); break;
    default: break;
  }
  for (int h = 0; h < H; h += VW) storev(z + h, ktanh(loadv(z + h)));
  int o = 0;
  for (; o + GROUP <= O; o += GROUP) {
    sum8 s[GROUP];
    for (int g = 0; g < GROUP; ++g) s[g] = sum_zero();
    for (int h = 0; h < H; h += 8)
      for (int g = 0; g < GROUP; ++g) s[g] = sum_add(s[g], w2 + (long)(o + g) * H + h, z + h);
    for (int g = 0; g < GROUP; ++g) d[o + g] = b2[o + g] + sum_total(s[g]);
  }
  for (; o < O; ++o) {
    sum8 s = sum_zero();
    for (int h = 0; h < H; h += 8) s = sum_add(s, w2 + (long)o * H + h, z + h);
    d[o] = b2[o] + sum_total(s);
  }
}

typedef long long int casadi_int;
int foot_jacobian(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int foot_kinematics(const double** arg, double** res, casadi_int* iw, double* w, int mem);

struct rollout_model {
  int n_in, n_hidden, n_out, n_state, mode, width;
  int n_plain, n_jtf, f_col, n_tip;
  double dt;
  const double *w1, *b1, *w2, *b2, *robot;
  const int *plain_pos, *plain_col, *plain_lag, *jtf_pos, *jtf_coord, *jtf_lag, *tip_pos, *tip_which;
};

/* J (ROLLOUT_N_TIP, ROLLOUT_N_Q) column-major: the tips [x_L, y_L, x_R, y_R] by q; the JtF sum and
   the tips' four signals below are written out for these two tips in the plane. */
_Static_assert(ROLLOUT_N_TIP == 4, "two tips in the plane: [x_L, y_L, x_R, y_R]");

/* For each of n_starts starts: steps rows of the state (n_state each) into out, row i the
   prediction of sample start + 1 + i. S (n_rows, width) the recorded rows; state columns
   0 .. n_state-1 of rows after the start come from out; ground (n_ground, 2) the terrain's points
   (for the tip inputs). Returns 0; 1 if a start leaves too few rows back for the lags or forward
   for the steps, or the model exceeds the kernel's capacity (ROLLOUT_MAX_*, which the Python
   binding checks first); 2 if foot_jacobian or foot_kinematics failed. */
int KNAME(rollout)(const rollout_model* m, const double* S, long n_rows, long n_starts, const long* starts,
                   long steps, const double* ground, long n_ground, double* out) {
  const int I = m->n_in, H = m->n_hidden, ns = m->n_state, W = m->width;
  int max_lag = 1;
  for (int j = 0; j < m->n_plain; ++j) max_lag = m->plain_lag[j] > max_lag ? m->plain_lag[j] : max_lag;
  for (int j = 0; j < m->n_jtf; ++j) max_lag = m->jtf_lag[j] > max_lag ? m->jtf_lag[j] : max_lag;
  double x[ROLLOUT_MAX_IN], d[ROLLOUT_MAX_OUT], J[ROLLOUT_N_TIP * ROLLOUT_N_Q], wj[ROLLOUT_MAX_W];
  if (I > ROLLOUT_MAX_IN || ns > ROLLOUT_MAX_OUT || H > ROLLOUT_MAX_HIDDEN || m->n_out > ROLLOUT_MAX_OUT) return 1;
  for (long s = 0; s < n_starts; ++s) {
    const long start = starts[s];
    if (start + 1 - max_lag < 0 || start + steps >= n_rows) return 1;
    double* o = out + s * steps * ns;
    for (long i = 0; i < steps; ++i) {
      const long k = start + 1 + i;
      /* the state at k-1: predicted (row i-1 of o) or recorded */
      const double* prev = i > 0 ? o + (i - 1) * ns : S + (k - 1) * W;
      for (int j = 0; j < m->n_plain; ++j) {
        const long r = k - m->plain_lag[j];
        const int c = m->plain_col[j];
        x[m->plain_pos[j]] = c < ns && r > start ? o[(r - start - 1) * ns + c] : S[r * W + c];
      }
      double P[ROLLOUT_N_TIP];
      if (m->n_tip) { /* J and the tips' positions in one call (their sines and cosines shared) */
        const double* arg[2] = {prev, m->robot};
        double* res[2] = {J, P};
        if (foot_kinematics(arg, res, 0, wj, 0)) return 2;
      } else if (m->n_jtf) {
        const double* arg[2] = {prev, m->robot};
        double* res[1] = {J};
        if (foot_jacobian(arg, res, 0, wj, 0)) return 2;
      }
      if (m->n_tip) { /* the tips' heights above the ground and vertical velocities (J q') at k-1 */
        double tip[4]; /* h_L, h_R, yd_L, yd_R */
        const double* qd = prev + ns / 2;
        tip[0] = P[1] - terrain_height(ground, n_ground, P[0]);
        tip[1] = P[3] - terrain_height(ground, n_ground, P[2]);
        for (int side = 0; side < 2; ++side) {
          double v = 0.0;
          for (int c = 0; c < ROLLOUT_N_Q; ++c) v += J[ROLLOUT_N_TIP * c + 2 * side + 1] * qd[c];
          tip[2 + side] = v;
        }
        for (int j = 0; j < m->n_tip; ++j) x[m->tip_pos[j]] = tip[m->tip_which[j]];
      }
      if (m->n_jtf) {
        for (int j = 0; j < m->n_jtf; ++j) {
          const double* F = S + (k - m->jtf_lag[j]) * W + m->f_col;
          const double* Jc = J + ROLLOUT_N_TIP * m->jtf_coord[j]; /* column c: d tips / d q_c */
          x[m->jtf_pos[j]] = ((Jc[0] * F[0] + Jc[1] * F[1]) + Jc[2] * F[2]) + Jc[3] * F[3];
        }
      }
      fused(I, H, m->n_out, m->w1, m->b1, m->w2, m->b2, x, d);
      double* now = o + i * ns;
      if (m->mode == 0) {
        const int nq = ns / 2;
        for (int j = 0; j < nq; ++j) {
          now[j] = (prev[j] + m->dt * prev[nq + j]) + d[j];
          now[nq + j] = prev[nq + j] + d[nq + j];
        }
      } else {
        for (int j = 0; j < ns; ++j) now[j] = d[j];
      }
    }
  }
  return 0;
}
