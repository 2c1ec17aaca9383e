"""Compiled C kernels of the n_inputs - n_hidden (tanh) - 1 (linear) network for LM training.

An LM epoch on the paper's data (N ~ 6800 samples, P = 50 parameters) is one J^T J (a BLAS syrk,
~1.3 ms on one core here) plus elementwise work: the activations of every trial step and the
Jacobian's N x P entries. Written as torch operations that work is ~40 small passes over memory
(~2 ms); here it is two fused C loops (~0.4 ms). J^T J itself stays in BLAS (NumPy's, which runs ``A @ A.T`` as a syrk).

Kernels (theta the flat parameter vector of `bipedsym.networks.MLP`: W1 (H, I) row-major, b1 (H),
w2 (H), b2; X stored transposed as xt (I, N) so every loop runs along samples):

``mlp_residual(I, H, N, theta, xt, y, r, e, bound) -> sum(e**2)``
    e = w2 . tanh(W1 x + b1) + b2 - y (N,), keeping r = 1 / (exp(2 z) + 1) (H, N) of the hidden
    pre-activations z (tanh z = 1 - 2 r, see `MLPNormalEquations._hidden`). Stops after the block
    of samples where the running sum exceeds `bound` and returns that partial sum (> bound; e and
    r then incomplete): an LM trial step that is bound to be rejected costs a fraction of a pass.
``mlp_jacobian_rows(I, H, N, theta, xt, r, e, jt, sums)``
    from r the rows jt (P, N) = [J' e]^T, J' the Jacobian without its b2 column (all ones):
    d out/dW1[h, i] = w2[h] (1 - a_h^2) x_i, d out/db1[h] = w2[h] (1 - a_h^2), d out/dw2[h] = a_h;
    and the sum of every row, which is what the ones column adds. One syrk of jt and these sums
    give J^T J and J^T e (`normal_equations`).

Built with -ffp-contract=off and no -ffast-math (each rounding as written, the same operations as the
torch path, except that the row sums are OpenMP SIMD reductions, summed in a vectorised order that is
fixed for a given build) and exp vectorised through glibc's libmvec where it exists (x86-64 glibc);
elsewhere the scalar exp.
"""

from __future__ import annotations

import ctypes
import math
import platform
import warnings
from functools import cache
from pathlib import Path

import numpy as np

from bipedsym.cbuild import shared_library

_MLP_C = r"""
#include <math.h>
#if defined(__x86_64__) && defined(__GLIBC__) && !defined(BIPEDSYM_SCALAR_EXP)
/* glibc ships vector variants of exp (libmvec) but declares them only under -ffast-math, which
   would also let the compiler reorder sums; declared here, only exp gets vectorised. */
double exp(double) __attribute__((__simd__("notinbranch")));
#endif

#define BLOCK 512 /* samples per block: the block's pre-activations stay in L1 */

double mlp_residual(int I, int H, long N, const double* th, const double* xt, const double* y,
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
      #pragma omp simd
      for (long n = 0; n < nb; ++n) {
        /* exp overflow (z > 709) gives r = 0, tanh = 1: saturates cleanly */
        const double v = 1.0 / (exp(z[n]) + 1.0);
        z[n] = v;
        eb[n] += m * v;
      }
    }
    for (long n = 0; n < nb; ++n) sse += eb[n] * eb[n];
    if (sse > bound) break; /* terms are >= 0: the full sum is larger still */
  }
  return sse;
}

/* jt (P, N): the Jacobian's rows but b2's (all ones), then e; sums (P,) the sum of each row
   (b2's entries of J^T J and J^T e, without a syrk row of ones: 51 rows cost ~10 % more than 50). */
void mlp_jacobian_rows(int I, int H, long N, const double* th, const double* xt, const double* r,
                       const double* e, double* jt, double* sums) {
  const double* w2 = th + (long)H * I + H;
  const long P = (long)H * I + 2 * H + 1;
  for (int j = 0; j < H; ++j) {
    const double* rj = r + (long)j * N;
    double* d = jt + ((long)H * I + j) * N;
    double* a = jt + ((long)H * I + H + j) * N;
    const double wj = w2[j];
    double sd = 0.0, sa = 0.0;
    #pragma omp simd reduction(+:sd, sa)
    for (long n = 0; n < N; ++n) {
      const double an = 1.0 - 2.0 * rj[n];
      const double dn = (1.0 - an * an) * wj;
      a[n] = an;
      d[n] = dn;
      sa += an;
      sd += dn;
    }
    sums[H * I + j] = sd;
    sums[H * I + H + j] = sa;
    for (int i = 0; i < I; ++i) {
      double* row = jt + ((long)j * I + i) * N;
      const double* xi = xt + (long)i * N;
      double sr = 0.0;
      #pragma omp simd reduction(+:sr)
      for (long n = 0; n < N; ++n) {
        const double v = d[n] * xi[n];
        row[n] = v;
        sr += v;
      }
      sums[j * I + i] = sr;
    }
  }
  double* er = jt + (P - 1) * N;
  double se = 0.0;
  #pragma omp simd reduction(+:se)
  for (long n = 0; n < N; ++n) {
    er[n] = e[n];
    se += e[n];
  }
  sums[P - 1] = se;
}
"""

_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd")
if platform.machine() in ("x86_64", "AMD64"):
    # gcc's znver1 tuning splits vectors to 128 bits; 4-wide exp is ~1.4x faster there (measured).
    _FLAGS += ("-mprefer-vector-width=256",)


def build(vector_exp: bool = True) -> Path:
    """Compile the kernels (cached, `bipedsym.cbuild`); returns the shared library's path.
    `vector_exp` False, or no libmvec to link: the same code with the scalar exp."""

    def write_sources(tmp: Path) -> list[Path]:
        src = tmp / "mlp_kernel.c"
        src.write_text(_MLP_C)
        return [src]

    if vector_exp:
        try:
            return shared_library("mlp_kernel", [_MLP_C], write_sources, _FLAGS, ("-lm", "-lmvec"))
        except RuntimeError:
            pass  # not glibc x86-64, or a toolchain without libmvec
    return shared_library("mlp_kernel_scalar", [_MLP_C], write_sources, (*_FLAGS, "-DBIPEDSYM_SCALAR_EXP"))


@cache
def library(vector_exp: bool = True) -> ctypes.CDLL:
    """The loaded kernels (built on first use). Raises RuntimeError when no C compiler works."""
    lib = ctypes.CDLL(str(build(vector_exp)))
    lib.mlp_residual.restype = ctypes.c_double
    lib.mlp_residual.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long] + [ctypes.c_void_p] * 5 + [ctypes.c_double]
    lib.mlp_jacobian_rows.restype = None
    lib.mlp_jacobian_rows.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long] + [ctypes.c_void_p] * 6
    return lib


@cache
def available() -> bool:
    """Whether the kernels compile and load on this machine."""
    try:
        library()
    except (RuntimeError, OSError) as exc:
        warnings.warn(f"the compiled LM kernels are unavailable, training uses the torch path (~1.35x slower): {exc}",
                      RuntimeWarning, stacklevel=2)
        return False
    return True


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
        Use the libmvec build where it exists (default); False: the scalar-exp build.

    Attributes
    ----------
    r : array (H, N)
        1 / (exp(2 z) + 1) of the last `residual` call.
    e : array (N,)
        Residual of the last `residual` call.
    """

    def __init__(self, xt: np.ndarray, y: np.ndarray, n_hidden: int, vector_exp: bool = True):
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
        self._lib = library(vector_exp)
        self.n_params = (self.n_inputs + 2) * self.n_hidden + 1
        self.r = np.empty((self.n_hidden, self.n))
        self.e = np.empty(self.n)
        self._jt: np.ndarray | None = None  # (P, N), on the first normal_equations call
        self._sums = np.empty(self.n_params)
        self._jtj = np.empty((self.n_params, self.n_params))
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
        b2 = self.n_params - 1
        g = self._jt @ self._jt.T  # a syrk: [[J'^T J', J'^T e], [e^T J', e^T e]]
        jtj, jte, sums = self._jtj, self._jte, self._sums
        jtj[:b2, :b2] = g[:b2, :b2]
        jtj[:b2, b2] = jtj[b2, :b2] = sums[:b2]
        jtj[b2, b2] = self.n
        jte[:b2] = g[:b2, b2]
        jte[b2] = sums[b2]
        return jtj, jte
