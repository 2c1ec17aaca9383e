"""Compiled rollouts of the learned models: a whole rollout of a fused network in one C call.

A rollout feeds a one-step model its own predictions (`bipedsym.learn.state_model._StepModel.rollout_state`,
`bipedsym.learn.surrogate.Surrogate.free_run`). In NumPy each step is a few array operations on a
few hundred numbers, each costing more in the interpreter than in arithmetic (~100 us per step of
the state models' Python loop); here the loop, the inputs, the network and the state update are C.
Per step k = start+1 .. start+steps, for every start:

1. the inputs x (I,) gathered from the stacked rows S (N, width) of the recorded data, the state
   columns of rows after `start` taken from the rollout's own predictions; the tip forces as
   generalised forces J(q[k-1])^T F[k-lag] (JtF inputs), J the leg tips' Jacobian at the predicted
   q[k-1], by the generated CasADi function ``foot_jacobian`` code-generated to C
   (`bipedsym.model.backends`; the robot's parameters are its input, so one library serves every robot);
   the tips' heights above the ground and vertical velocities at k-1 (tip inputs) from the generated
   ``foot_positions`` and J at the predicted state (one C function of both, their common
   subexpressions once), the ground's height by a binary search of the
   terrain's points handed to the call;
2. the fused network d = W2 tanh(W1 x + b1) + b2, the normalisation folded into the weights
   (`bipedsym.learn.state_model._Fused`): W1 stored input-major (I, H), the hidden units' sums
   (up to 128 at once) kept in vector registers through one pass over the inputs, each sum in input
   order; W2 (O, H) row-major, each output's dot product in eight interleaved partial sums added in
   a fixed order;
3. the state update: ``"increment"`` (the state models: q[k] = (q[k-1] + dt q'[k-1]) + d[:7],
   q'[k] = q'[k-1] + d[7:], NumPy's order) or ``"direct"`` (the paper's networks: q[k] = d).

tanh is 1 - 2 / (exp(2 z) + 1) with an own exp (`bipedsym.learn.mlp_kernel`'s: Cody-Waite reduction,
a degree-13 Taylor polynomial, within ~2 ulp of exp), 2z clamped to [-40, 40] (where tanh is +-1 to
the last bit), NaN kept: its absolute error against NumPy's tanh is at most 3.9e-16 (measured on
2e6 points of [-1, 1] and of [-20, 20], `tanh_error`; under 2 ulp of 1, what the second layer
sees; the relative error is larger only where tanh itself is near 0, where the absolute one counts).

The portable build on x86-64 (`bipedsym.cbuild.build_mode`) holds three copies, picked at load time
by the CPU (`isa`): AVX-512, AVX2 + FMA, and generic x86-64. The first two contract products and
sums to FMA and give the same bits (measured on the committed models); the generic one (no FMA)
differs from them in the last bits, and is ~4x slower. libm's sin and cos in ``foot_jacobian``
may also differ in their last bit between CPUs and glibc versions, as in the simulator, so a rollout
is reproducible to rounding across machines, not to the bit. Cost on this project's 2-core machine
(AVX-512; `make bench`, results/bench.md): ~0.43-0.61 us per step of the state models (34 or 43
inputs, 104-116 hidden units, 14 outputs), ~0.13 us of the paper's seven 5-7-1 networks; the AVX2
copy 1.2-1.3x that, the generic copy ~4-5x.

Against the NumPy reference (`backend="numpy"`: np.tanh, BLAS's order of the sums) each step
differs by rounding, ~1e-15 of a coordinate's range, which a rollout then carries: the joint
rollout model and the paper's networks agree over 60 steps (0.3 s) to 1e-12 of each coordinate's
range; the one-step state models, whose own rollouts leave the data within those 0.3 s, amplify
any rounding difference (the causal one ~4x per step), and are held to what the same model makes
of a 1e-15 change of its start state (tests/test_rollout_kernel.py).

Without a working C compiler `available()` is False (with one warning) and the models fall back to
their NumPy loops.
"""

from __future__ import annotations

import ctypes
import os
import platform
from collections.abc import Sequence
from contextlib import contextmanager
from functools import cache
from pathlib import Path

import numpy as np

from bipedsym.cbuild import arch_flags, build_mode, load_library, loads_or_warns

#: Vector lanes of the kernel (hidden units are padded to a multiple); the most outputs and state columns.
LANES, OUT_MAX = 8, 16
#: State-update modes, by name (the C code's numbers).
MODES = {"increment": 0, "direct": 1}

_KERNEL_C = r"""
#include <math.h>
#include <string.h>

#ifndef KNAME
#define KNAME(f) f /* the portable x86-64 build compiles this file three times: f_base, f_avx2, f_avx512 */
#endif
#ifndef VW /* doubles per vector: 8 where AVX-512 is on, else 4 (two SSE2 registers on generic x86-64) */
#if defined(__AVX512F__)
#define VW 8
#else
#define VW 4
#endif
#endif
#define VINLINE static inline __attribute__((always_inline))
#if VW == 8
typedef double vd __attribute__((vector_size(64)));
typedef long long vi __attribute__((vector_size(64)));
#define SPLAT(x) ((vd){x, x, x, x, x, x, x, x})
#else
typedef double vd __attribute__((vector_size(32)));
typedef long long vi __attribute__((vector_size(32)));
#define SPLAT(x) ((vd){x, x, x, x})
#endif
VINLINE vd loadv(const double* p) { vd v; memcpy(&v, p, sizeof v); return v; }
VINLINE void storev(double* p, vd v) { memcpy(p, &v, sizeof v); }
VINLINE vd splatv(double x) { return SPLAT(x); }
VINLINE vd selectv(vi mask, vd a, vd b) { return (vd)(((vi)a & mask) | ((vi)b & ~mask)); }

/* tanh(z) = 1 - 2 / (exp(2 z) + 1), VW at a time. exp as mlp_kernel's kexp4 (Cody-Waite, degree-13
   Taylor by Estrin, 2^k from the exponent bits), its argument 2z clamped to [-40, 40]: there tanh is
   +-1 in double precision, and the clamp keeps 2^k normal. NaN stays NaN (the comparisons are false
   for it, so the clamp keeps it). */
VINLINE vd ktanh(vd z) {
  const vd shift = splatv(6755399441055744.0); /* 1.5 * 2^52: x + shift rounds x to an integer */
  const vd x2 = z + z;
  const vi hi = x2 > 40.0, lo = x2 < -40.0;
  const vd x = selectv(hi, splatv(40.0), selectv(lo, splatv(-40.0), x2));
  const vd t = x * 1.4426950408889634 + shift;
  const vd k = t - shift;
  const vd r = (x - k * 6.93147180369123816490e-01) - k * 1.90821492927058770002e-10;
  const vd r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
  const vd q0 = 1.0 + r, q1 = 0.5 + r * (1.0 / 6.0), q2 = 1.0 / 24.0 + r * (1.0 / 120.0);
  const vd q3 = 1.0 / 720.0 + r * (1.0 / 5040.0), q4 = 1.0 / 40320.0 + r * (1.0 / 362880.0);
  const vd q5 = 1.0 / 3628800.0 + r * (1.0 / 39916800.0), q6 = 1.0 / 479001600.0 + r * (1.0 / 6227020800.0);
  const vd s0 = q0 + r2 * q1, s1 = q2 + r2 * q3, s2 = q4 + r2 * q5;
  const vd p = (s0 + r4 * s1) + r8 * (s2 + r4 * q6);
  const vi bits = ((vi)t - (vi)shift + 1023) << 52; /* k + 1023 in [965, 1081]: a normal 2^k */
  return 1.0 - 2.0 / (p * (vd)bits + 1.0);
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

#define HMAX 1024
/* d (O) = W2 tanh(W1 x + b1) + b2; H a multiple of 8, W1T (I, H) row-major (the first layer's
   columns), W2 (O, H) row-major. z[h] = b1[h] + x[0] W1[h, 0] + x[1] W1[h, 1] + ... in input
   order, VW hidden units at a time; d[o] = b2[o] + W2[o] . a in eight partial sums (`sum8`). */
VINLINE void fused(int I, int H, int O, const double* w1t, const double* b1, const double* w2, const double* b2,
                   const double* x, double* d) {
  double z[HMAX] __attribute__((aligned(64)));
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

typedef struct {
  int n_in, n_hidden, n_out, n_state, mode, width;
  int n_plain, n_jtf, f_col, n_tip;
  double dt;
  const double *w1, *b1, *w2, *b2, *robot;
  const int *plain_pos, *plain_col, *plain_lag, *jtf_pos, *jtf_coord, *jtf_lag, *tip_pos, *tip_which;
} rollout_model;

/* The ground's height at x: the polyline g (n >= 2 points x0 y0 x1 y1 ..., x increasing) on the
   segment under x, the end segments extended (`bipedsym.sim.ground.Terrain.height`'s operations). */
static double ground_height(const double* g, long n, double x) {
  long lo = 0, hi = n - 1; /* the last i with x_i <= x, in [0, n - 2] */
  while (hi - lo > 1) {
    const long mid = lo + (hi - lo) / 2;
    if (g[2 * mid] <= x) lo = mid; else hi = mid;
  }
  const double x0 = g[2 * lo], y0 = g[2 * lo + 1], x1 = g[2 * lo + 2], y1 = g[2 * lo + 3];
  return y0 + (y1 - y0) * (x - x0) / (x1 - x0);
}

/* For each of n_starts starts: steps rows of the state (n_state each) into out, row i the
   prediction of sample start + 1 + i. S (n_rows, width) the recorded rows; state columns
   0 .. n_state-1 of rows after the start come from out; ground (n_ground, 2) the terrain's points
   (for the tip inputs). Returns 0, 1 if a start leaves too few rows back for the lags or forward
   for the steps, 2 if foot_jacobian or foot_kinematics failed. */
int KNAME(rollout)(const rollout_model* m, const double* S, long n_rows, long n_starts, const long* starts,
                   long steps, const double* ground, long n_ground, double* out) {
  const int I = m->n_in, H = m->n_hidden, ns = m->n_state, W = m->width;
  int max_lag = 1;
  for (int j = 0; j < m->n_plain; ++j) max_lag = m->plain_lag[j] > max_lag ? m->plain_lag[j] : max_lag;
  for (int j = 0; j < m->n_jtf; ++j) max_lag = m->jtf_lag[j] > max_lag ? m->jtf_lag[j] : max_lag;
  double x[512], d[16], J[28], wj[64];
  if (I > 512 || ns > 16 || H > HMAX || m->n_out > 16) return 1;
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
      double P[4];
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
        double tip[4];
        const double* qd = prev + ns / 2;
        tip[0] = P[1] - ground_height(ground, n_ground, P[0]);
        tip[1] = P[3] - ground_height(ground, n_ground, P[2]);
        for (int side = 0; side < 2; ++side) {
          double v = 0.0;
          for (int c = 0; c < 7; ++c) v += J[4 * c + 2 * side + 1] * qd[c];
          tip[2 + side] = v;
        }
        for (int j = 0; j < m->n_tip; ++j) x[m->tip_pos[j]] = tip[m->tip_which[j]];
      }
      if (m->n_jtf) {
        for (int j = 0; j < m->n_jtf; ++j) {
          const double* F = S + (k - m->jtf_lag[j]) * W + m->f_col;
          const double* Jc = J + 4 * m->jtf_coord[j]; /* column-major (4, 7): column c is d tips / d q_c */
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
"""

_DISPATCH_C = r"""
/* The portable x86-64 build's entry points: the AVX-512 copy where the CPU has AVX-512F, else the
   AVX2 + FMA one where it has both, else generic x86-64. The two AVX copies contract products and
   sums to FMA and give the same bits; the generic one (no FMA) differs from them in the last bits. */
struct rollout_model;
int rollout_base(const struct rollout_model*, const double*, long, long, const long*, long, const double*, long,
                 double*);
int rollout_avx2(const struct rollout_model*, const double*, long, long, const long*, long, const double*, long,
                 double*);
int rollout_avx512(const struct rollout_model*, const double*, long, long, const long*, long, const double*, long,
                   double*);
void tanh_array_base(long, const double*, double*);
void tanh_array_avx2(long, const double*, double*);
void tanh_array_avx512(long, const double*, double*);

static int forced = -1;
void rollout_set_isa(int level) { forced = level; } /* tests: run a lower copy than the CPU allows */
static int level(void) {
  static int has = -1;
  if (has < 0) {
    __builtin_cpu_init();
    const int avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    has = avx2 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
                  __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") ? 2
          : avx2 ? 1 : 0;
  }
  return forced >= 0 && forced < has ? forced : has;
}
int rollout_isa(void) { return level(); }
int rollout(const struct rollout_model* m, const double* S, long n_rows, long n_starts, const long* starts,
            long steps, const double* ground, long n_ground, double* out) {
  const int l = level();
  return (l == 2 ? rollout_avx512 : l == 1 ? rollout_avx2 : rollout_base)(m, S, n_rows, n_starts, starts, steps,
                                                                          ground, n_ground, out);
}
void tanh_array(long n, const double* z, double* out) {
  const int l = level();
  (l == 2 ? tanh_array_avx512 : l == 1 ? tanh_array_avx2 : tanh_array_base)(n, z, out);
}
"""

_BASE_C = '#define KNAME(f) f##_base\n#include "rollout_kernel.h"\n'
_AVX2_C = '#pragma GCC target("avx2,fma")\n#define KNAME(f) f##_avx2\n#include "rollout_kernel.h"\n'
_AVX512_C = ('#pragma GCC target("avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")\n#define KNAME(f) f##_avx512\n'
             '#include "rollout_kernel.h"\n')
# the builds with one copy (native, or not x86-64): no dispatch
_ISA_C = "int rollout_isa(void) { return -1; }\nvoid rollout_set_isa(int level) { (void)level; }\n"

# No -ffp-contract=off: products and sums contract to FMA where the code's instruction set has it
# (the AVX2 and AVX-512 copies, a native build; not generic x86-64); ~1.3x faster (measured).
_FLAGS: tuple[str, ...] = ("-O3", "-fno-math-errno", "-Wno-psabi")
_HINT = "; rollouts fall back to their NumPy loops"


class _Model(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int) for name in ("n_in", "n_hidden", "n_out", "n_state", "mode", "width", "n_plain",
                                                 "n_jtf", "f_col", "n_tip")] + \
               [("dt", ctypes.c_double)] + \
               [(name, ctypes.c_void_p) for name in ("w1", "b1", "w2", "b2", "robot", "plain_pos", "plain_col",
                                                    "plain_lag", "jtf_pos", "jtf_coord", "jtf_lag", "tip_pos",
                                                    "tip_which")]


def _x86() -> bool:
    return platform.machine() in ("x86_64", "AMD64")


def build() -> ctypes.CDLL:
    """Compile the rollout kernel and the generated ``foot_jacobian`` and ``foot_positions`` (cached,
    `bipedsym.cbuild`) for the current build; returns them loaded. Raises RuntimeError when no C compiler works."""
    import casadi as ca

    from bipedsym.model import backends

    jac, pos = (backends.casadi_function(name) for name in ("foot_jacobian", "foot_positions"))
    q, p = ca.SX.sym("q", 7), ca.SX.sym("p", 13)
    # J and the tips' positions as one function, common subexpressions (the links' sines and
    # cosines) computed once: a rollout step with tip inputs needs both
    both = ca.Function("foot_kinematics", [q, p], ca.cse([jac(q, p), pos(q, p)]), ["q", "p"], ["J", "tips"])
    funs = [jac, both]
    for f in funs:
        if f.sz_w() > 64 or f.sz_iw() > 0 or f.sz_arg() > 2 or f.sz_res() > 2:
            raise RuntimeError(f"the generated {f.name()} needs more work space ({f.sz_w()} reals, {f.sz_iw()} "
                               f"integers) than the rollout kernel provides")
    dispatched = build_mode() == "portable" and _x86()

    def write_sources(tmp: Path) -> list[Path]:
        cg = ca.CodeGenerator("tips.c", {"with_header": False, "casadi_real": "double"})
        for f in funs:
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        sources = [tmp / "tips.c"]
        if dispatched:
            (tmp / "rollout_kernel.h").write_text(_KERNEL_C)
            for name, text in (("base.c", _BASE_C), ("avx2.c", _AVX2_C), ("avx512.c", _AVX512_C),
                               ("dispatch.c", _DISPATCH_C)):
                (tmp / name).write_text(text)
                sources.append(tmp / name)
        else:
            (tmp / "rollout_kernel.c").write_text(_KERNEL_C + _ISA_C)
            sources.append(tmp / "rollout_kernel.c")
        return sources

    manifest = backends.casadi_path("foot_jacobian").parent.parent / "manifest.json"
    version = ca.__version__  # type: ignore[attr-defined]  # set at run time; casadi's stubs omit it
    key = [_KERNEL_C, _DISPATCH_C, _BASE_C, _AVX2_C, _AVX512_C, _ISA_C, manifest.read_bytes(), version,
           str(dispatched), both.serialize()]
    return load_library("rollout_kernel", key, write_sources, (*_FLAGS, *arch_flags()), hint=_HINT)


@cache
def _library(mode: str) -> ctypes.CDLL:
    lib = build()
    lib.rollout.restype = ctypes.c_int
    lib.rollout.argtypes = [ctypes.POINTER(_Model), ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p,
                            ctypes.c_long, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
    lib.tanh_array.restype = None
    lib.tanh_array.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p]
    lib.rollout_isa.restype = ctypes.c_int
    lib.rollout_isa.argtypes = []
    lib.rollout_set_isa.restype = None
    lib.rollout_set_isa.argtypes = [ctypes.c_int]
    return lib


def _index_triple(triple: Sequence, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An input layout's (positions, columns or coordinates, lags) as three C-int arrays of one
    length, each entry an integer (C indexes rows and columns with them)."""
    if len(triple) != 3:
        raise ValueError(f"{name} must be (positions, columns, lags), got {len(triple)} sequences")
    arrays = []
    for part in triple:
        a = np.asarray(part)
        if a.ndim != 1 or (a.size and a.dtype.kind not in "iu") or (a.size and np.abs(a).max() > 2**30):
            raise ValueError(f"{name}: every entry must be a small integer, got {part!r}")
        arrays.append(np.ascontiguousarray(a, dtype=np.intc))
    if len({len(a) for a in arrays}) > 1:
        raise ValueError(f"{name}: positions, columns and lags differ in length ({[len(a) for a in arrays]})")
    return arrays[0], arrays[1], arrays[2]


def library() -> ctypes.CDLL:
    """The loaded kernel of the current build (`bipedsym.cbuild.build_mode`), built on first use.
    Raises RuntimeError when no C compiler works."""
    return _library(build_mode())


@cache
def _available(mode: str) -> bool:
    return loads_or_warns(library, "the compiled rollout is unavailable, rollouts use their NumPy loops "
                          "(30-170x slower)", stacklevel=4)


def available() -> bool:
    """Whether the kernel compiles and loads here (for the current build); warns once if not."""
    return _available(build_mode())


def use_compiled(backend: str) -> bool:
    """Whether a rollout with `backend` runs compiled: ``"c"`` (RuntimeError without a compiler),
    ``"numpy"`` (never) or ``"auto"`` (when `available`, else the NumPy loop with a warning once)."""
    if backend == "numpy":
        return False
    if backend == "c":
        library()
        return True
    if backend == "auto":
        return available()
    raise ValueError(f"backend == {backend!r}, must be one of ['auto', 'c', 'numpy']")


ISAS = ("x86-64", "avx2", "avx512")


def isa() -> str:
    """The copy the portable x86-64 build runs here (`ISAS`: generic x86-64, AVX2 + FMA, AVX-512),
    or "single" (other builds: one copy for the build's flags)."""
    level = library().rollout_isa()
    return ISAS[level] if 0 <= level < len(ISAS) else "single"


@contextmanager
def forced_isa(name: str):
    """Run the copy `name` (one of `ISAS`, at most what the CPU has) inside the block (tests: every
    copy on one machine). Process-wide, so not for threads rolling out meanwhile."""
    lib = library()
    lib.rollout_set_isa(ISAS.index(name))
    try:
        yield
    finally:
        lib.rollout_set_isa(-1)


def tanh(z) -> np.ndarray:
    """The kernel's tanh of an array (float64), for tests and `tanh_error`."""
    z = np.ascontiguousarray(z, dtype=np.float64)
    out = np.empty_like(z)
    library().tanh_array(z.size, z.ctypes.data, out.ctypes.data)
    return out


def tanh_error(n: int = 2_000_001, bound: float = 20.0) -> float:
    """Largest absolute difference between the kernel's tanh and NumPy's on n points of [-bound, bound]."""
    z = np.linspace(-bound, bound, n)
    return float(np.max(np.abs(tanh(z) - np.tanh(z))))


def _aligned(a: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 copy of `a` starting on a 64-byte boundary (a vector load that crosses
    a cache line costs two)."""
    buf = np.empty(a.size + 8)
    at = (-buf.ctypes.data % 64) // 8
    out = buf[at:at + a.size].reshape(a.shape)
    out[...] = a
    return out


class CompiledRollout:
    """A fused network d = W2 tanh(W1 x + b1) + b2 on raw values, rolled out in C.

    Parameters
    ----------
    W1, b1, W2, b2 : arrays (H, I), (H,), (O, H), (O,)
        The network, normalisation folded in (`bipedsym.learn.state_model._Fused`); O <= 16.
    n_state : int
        Width of the state: the first n_state columns of the stacked rows, fed back.
    mode : {"increment", "direct"}
        The state update (module docstring); "increment" needs O == n_state, even.
    plain : (positions, columns, lags)
        Inputs read from the rows: x[positions[j]] = S[k - lags[j], columns[j]] (a state column of a
        row after the start: the prediction).
    jtf : (positions, coordinates, lags), optional
        x[positions[j]] = J(q[k-1])[:, coordinates[j]] . F[k - lags[j]], F the four columns from
        `f_col`, q the first seven state columns; needs `robot` (13,).
    width : int
        Columns of the stacked rows.
    f_col : int
        First of the four tip-force columns (after the state's), for the JtF inputs.
    tip : (positions, which), optional
        x[positions[j]] = the leg tips' [h_L, h_R, yd_L, yd_R][which[j]] at k-1 (`SIGNALS["tip"]` of
        `bipedsym.learn.evaluation`: heights above the ground, from ``foot_positions`` at q[k-1] and
        the terrain handed to `run`, and vertical velocities J(q[k-1]) q'[k-1]); needs `robot` and a
        state of (q, q') (n_state 14).
    robot : array (13,), optional
        The robot's parameters (`bipedsym.model.params.Params.as_array`), for the JtF and tip inputs.
    dt : float
        Sample interval (the "increment" update), s.
    """

    def __init__(self, W1, b1, W2, b2, *, n_state: int, mode: str, plain: Sequence, width: int,
                 jtf: Sequence | None = None, tip: Sequence | None = None, f_col: int = 0, robot=None,
                 dt: float = 0.0):
        W1, W2 = np.asarray(W1, dtype=float), np.asarray(W2, dtype=float)
        H, n_in = W1.shape
        n_out = W2.shape[0]
        if W2.shape != (n_out, H) or n_out > OUT_MAX or np.shape(b1) != (H,) or np.shape(b2) != (n_out,):
            raise ValueError(f"W1 {W1.shape}, b1 {np.shape(b1)}, W2 {W2.shape}, b2 {np.shape(b2)} are not one "
                             f"network with at most {OUT_MAX} outputs")
        if mode not in MODES or not 1 <= n_state <= OUT_MAX or (mode == "increment" and (n_out != n_state
                                                                                          or n_state % 2)):
            raise ValueError(f"mode {mode!r} with {n_out} outputs and a state of {n_state}")
        if width < n_state:
            raise ValueError(f"width == {width}: the rows must hold the state's {n_state} columns first")
        if n_in > 512 or H > 1024:
            raise ValueError(f"a {n_in}-{H} network; the kernel takes at most 512 inputs and 1024 hidden units")
        hp = -(-H // LANES) * LANES  # hidden units padded with zero weights (tanh 0 = 0, times 0)
        w1t = np.zeros((n_in, hp))
        w1t[:, :H] = W1.T
        b1p = np.zeros(hp)
        b1p[:H] = b1
        w2 = np.zeros((n_out, hp))
        w2[:, :H] = W2
        self._w1, self._b1, self._w2, self._b2 = (_aligned(a) for a in (w1t, b1p, w2, np.asarray(b2, dtype=float)))
        self.n_in, self.n_state, self.width, self.mode = n_in, int(n_state), int(width), mode
        plain_pos, plain_col, plain_lag = _index_triple(plain, "plain")
        jtf_pos, jtf_coord, jtf_lag = _index_triple(jtf or ([], [], []), "jtf")
        if len(jtf_pos) and (robot is None or np.shape(robot) != (13,) or n_state < 7):
            raise ValueError("JtF inputs need the robot (13,) and q among the state columns")
        tip_pos, tip_which, _ = _index_triple((*tip, [1] * len(tip[0])) if tip else ([], [], []), "tip")
        if len(tip_pos) and (robot is None or np.shape(robot) != (13,) or n_state != 14):
            raise ValueError("tip inputs need the robot (13,) and a state of (q, q'), 14 columns")
        if ((tip_which < 0) | (tip_which > 3)).any():
            raise ValueError(f"tip inputs {tip_which.tolist()}: each must be 0-3 (h_L, h_R, yd_L, yd_R)")
        self.n_tip = len(tip_pos)
        used = np.concatenate([plain_pos, jtf_pos, tip_pos])
        if sorted(used.tolist()) != list(range(n_in)):
            raise ValueError(f"the input positions {sorted(used.tolist())} do not cover the {n_in} inputs once each")
        lags = np.concatenate([plain_lag, jtf_lag])
        if (plain_col < 0).any() or (plain_col >= width).any() or (lags < 0).any() or \
                (len(jtf_pos) and not n_state <= f_col <= width - 4) or ((jtf_coord < 0) | (jtf_coord >= 7)).any():
            raise ValueError(f"input columns {plain_col.tolist()}, F at {f_col}, coordinates {jtf_coord.tolist()} or "
                             f"lags {lags.tolist()} outside the rows' {width} columns (F after the state's {n_state})")
        if ((plain_col < n_state) & (plain_lag == 0)).any():  # the step's own prediction, not yet made
            raise ValueError(f"a state column at lag 0 among the inputs (columns {plain_col.tolist()}, lags "
                             f"{plain_lag.tolist()}): the state enters at lags >= 1")
        self.max_lag = max(1, int(lags.max(initial=0)))
        self._robot = np.zeros(13) if robot is None else np.ascontiguousarray(robot, dtype=float)
        self._ints = (plain_pos, plain_col, plain_lag, jtf_pos, jtf_coord, jtf_lag, tip_pos, tip_which)
        self._model = _Model(n_in, hp, n_out, n_state, MODES[mode], width, len(plain_pos), len(jtf_pos), f_col,
                             self.n_tip,
                             float(dt), *(a.ctypes.data for a in (self._w1, self._b1, self._w2, self._b2, self._robot,
                                                                  *self._ints)))
        self._lib = library()

    def run(self, S: np.ndarray, starts, steps: int, ground=None) -> np.ndarray:
        """Rollouts (n_starts, steps, n_state) from each start of `starts`: row i the prediction of
        sample start + 1 + i. S (N, width) float64: the recorded rows (not changed); `ground`
        (n, 2) the terrain's points, x increasing (`bipedsym.sim.ground.Terrain.points`), for the
        tip inputs."""
        S = np.ascontiguousarray(S, dtype=np.float64)
        starts = np.ascontiguousarray(np.atleast_1d(starts), dtype=np.int64)
        if S.ndim != 2 or S.shape[1] != self.width:
            raise ValueError(f"S must be (N, {self.width}), got {S.shape}")
        if not isinstance(steps, int | np.integer) or not 1 <= steps <= len(S):
            raise ValueError(f"steps == {steps!r}, must be an integer in [1, {len(S)}] (the rows of S)")
        out = np.empty((len(starts), steps, self.n_state))
        if ground is not None:
            ground = np.ascontiguousarray(ground, dtype=np.float64)
            if ground.ndim != 2 or ground.shape[1:] != (2,) or not (np.isfinite(ground).all() and
                                                                   (np.diff(ground[:, 0]) > 0).all()):
                raise ValueError("ground must be finite points (n, 2) with strictly increasing x")
        self.run_into(S, starts, steps, out, ground)
        return out

    def run_into(self, S: np.ndarray, starts: np.ndarray, steps: int, out: np.ndarray,
                 ground: np.ndarray | None = None) -> None:
        """`run` into a preallocated out (n_starts, steps, n_state) float64: S (N, width) float64,
        starts (int64) and ground (n, 2) float64, C-contiguous, as `run` makes them (their types,
        layouts and shapes checked, not converted: C reads them raw; the ground's values are `run`'s
        to check, as a binary search of bad points reads no memory outside them)."""
        if self.n_tip or ground is not None:
            if not (isinstance(ground, np.ndarray) and ground.dtype == np.float64 and ground.flags.c_contiguous
                    and ground.ndim == 2 and ground.shape[1] == 2 and len(ground) >= 2):
                raise ValueError("run_into: the tip inputs need ground, the terrain's points as a C-contiguous "
                                 f"float64 array (n, 2) with n >= 2, got {type(ground).__name__} "
                                 f"{getattr(ground, 'shape', '')}")
        for name, a, dtype in (("S", S, np.float64), ("starts", starts, np.int64), ("out", out, np.float64)):
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.flags.c_contiguous):
                raise ValueError(f"run_into: {name} must be a C-contiguous {np.dtype(dtype).name} array")
        if S.ndim != 2 or S.shape[1] != self.width or starts.ndim != 1:
            raise ValueError(f"run_into: S must be (N, {self.width}) and starts 1-D, got {S.shape} and {starts.shape}")
        if not isinstance(steps, int | np.integer) or steps < 1 or (len(starts) and (
                starts.min() + 1 - self.max_lag < 0 or starts.max() >= len(S) - steps)) \
                or out.shape != (len(starts), steps, self.n_state):
            raise ValueError(f"starts {starts.min(initial=0)}..{starts.max(initial=0)} with {steps} steps do not fit "
                             f"{len(S)} rows and lags of {self.max_lag}, or out is not ({len(starts)}, {steps}, "
                             f"{self.n_state})")
        g, n_g = (ground.ctypes.data, len(ground)) if ground is not None else (None, 0)
        err = self._lib.rollout(ctypes.byref(self._model), S.ctypes.data, len(S), len(starts), starts.ctypes.data,
                                steps, g, n_g, out.ctypes.data)
        if err:
            raise RuntimeError(f"the compiled rollout failed (code {err})")
