"""Compiled C kernels of the n_inputs - n_hidden (tanh) - 1 (linear) network for LM training.

An LM epoch on the paper's data (N ~ 6800 samples, P = 50 parameters) is one J^T J (N P^2 / 2
multiply-adds) plus elementwise work: the activations of every trial step and the Jacobian's N x P
entries. Written as torch operations that work is ~40 small passes over memory; here it is two fused
C loops, and J^T J is ``gram`` (portable build) or NumPy's BLAS syrk (native build).

Kernels (theta the flat parameter vector of `bipedsym.learn.networks.MLP`, laid out as
`bipedsym.learn.mlp_layout.MLPLayout` names it: W1 (H, I) row-major, b1 (H), w2 (H), b2; the C code,
``bipedsym/csrc/mlp_*``, reads it in that order. X stored transposed as xt (I, N) so every loop runs
along samples):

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

from bipedsym.cbuild import WARNINGS, arch_flags, build_mode, load_library, loads_or_warns, source_key, write_c_sources
from bipedsym.learn.mlp_layout import MLPLayout

_FLAGS: tuple[str, ...] = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd", *WARNINGS, "-Wno-psabi")
if platform.machine() in ("x86_64", "AMD64"):
    # gcc's znver1 tuning splits vectors to 128 bits; 4-wide exp is ~1.4x faster there (measured).
    _FLAGS += ("-mprefer-vector-width=256",)
_HINT = "; training falls back to its torch path (~1.35x slower)"
_SYMBOLS = ("mlp_residual", "mlp_jacobian_rows", "gram", "chol_solve")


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
        write_c_sources(tmp)
        return [tmp / "mlp_single.c"]

    def write_dispatched(tmp: Path) -> list[Path]:
        write_c_sources(tmp)
        return [tmp / name for name in ("mlp_base.c", "mlp_avx2.c", "mlp_avx512.c", "mlp_dispatch.c")]

    flags = (*_FLAGS, *arch_flags(), *extra_flags)
    if portable():
        # Generic x86-64 code plus an AVX2 copy (and an AVX-512 gram), picked at load time by the
        # CPU; all give the same bits (no contraction, fixed-order sums). -DBIPEDSYM_NO_CLONES
        # (tests) builds the one copy the flags ask for.
        single = platform.machine() not in ("x86_64", "AMD64") or "-DBIPEDSYM_NO_CLONES" in extra_flags
        sources = write_sources if single else write_dispatched
        return load_library("mlp_kernel_portable", source_key(), sources, (*flags, "-DBIPEDSYM_PORTABLE"), hint=_HINT,
                            symbols=_SYMBOLS)
    if vector_exp:
        try:
            return load_library("mlp_kernel", source_key(), write_sources, flags, ("-lm", "-lmvec"), hint=_HINT,
                                symbols=_SYMBOLS)
        except RuntimeError as exc:
            if "cannot run the C compiler" in str(exc):
                raise
            # not glibc x86-64, or a toolchain without libmvec: the scalar exp below
    return load_library("mlp_kernel_scalar", source_key(), write_sources, (*flags, "-DBIPEDSYM_SCALAR_EXP"),
                        hint=_HINT, symbols=_SYMBOLS)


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
