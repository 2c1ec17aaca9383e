"""Compiled rollouts of the learned models: a whole rollout of a fused network in one C call.

A rollout feeds a one-step model its own predictions (`bipedsym.learn.state_model.StepModel.rollout_state`,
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
   (`bipedsym.learn.state_model.FusedNetwork`): W1 stored input-major (I, H), the hidden units' sums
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
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import cache
from pathlib import Path

import numpy as np

from bipedsym.cbuild import WARNINGS, arch_flags, build_mode, load_library, loads_or_warns, source_key, write_c_sources

#: Vector lanes of the kernel (hidden units are padded to a multiple).
LANES = 8
#: The kernel's capacity, its fixed-size arrays (``rollout_limits.h``, `limits_header`): the most inputs,
#: hidden units (padded), outputs and state columns, and real work entries of a generated function.
MAX_IN, MAX_HIDDEN, OUT_MAX, MAX_WORK = 512, 1024, 16, 64
#: State-update modes, by name (the C code's numbers).
MODES = {"increment": 0, "direct": 1}

# No -ffp-contract=off: products and sums contract to FMA where the code's instruction set has it
# (the AVX2 and AVX-512 copies, a native build; not generic x86-64); ~1.3x faster (measured).
_FLAGS: tuple[str, ...] = ("-O3", "-fno-math-errno", *WARNINGS, "-Wno-psabi")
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


def _foot_jacobian():
    from bipedsym.model import backends

    return backends.casadi_function("foot_jacobian")


def limits_header() -> str:
    """The C header ``rollout_limits.h``: the kernel's capacity (`MAX_IN`, `MAX_HIDDEN`, `OUT_MAX`,
    `MAX_WORK` as ROLLOUT_MAX_IN, _HIDDEN, _OUT, _W) and the shape of ``foot_jacobian``'s J
    (ROLLOUT_N_TIP, ROLLOUT_N_Q: the tips' coordinates by q's)."""
    n_tip, n_q = _foot_jacobian().size_out(0)
    defines = {"ROLLOUT_MAX_IN": MAX_IN, "ROLLOUT_MAX_HIDDEN": MAX_HIDDEN, "ROLLOUT_MAX_OUT": OUT_MAX,
               "ROLLOUT_MAX_W": MAX_WORK, "ROLLOUT_N_TIP": n_tip, "ROLLOUT_N_Q": n_q}
    return "\n".join(["/* Generated by bipedsym.learn.rollout_kernel.limits_header -- DO NOT EDIT. */",
                      "#ifndef BIPEDSYM_ROLLOUT_LIMITS_H", "#define BIPEDSYM_ROLLOUT_LIMITS_H",
                      *(f"#define {k} {v}" for k, v in defines.items()), "#endif", ""])


def headers() -> dict[str, str]:
    """The generated headers of the kernel's sources, name -> text."""
    return {"rollout_limits.h": limits_header()}


def build() -> ctypes.CDLL:
    """Compile the rollout kernel and the generated ``foot_jacobian`` and ``foot_positions`` (cached,
    `bipedsym.cbuild`) for the current build; returns them loaded. Raises RuntimeError when no C compiler works."""
    import casadi as ca

    from bipedsym.model import backends

    jac, pos = _foot_jacobian(), backends.casadi_function("foot_positions")
    q, p = ca.SX.sym("q", jac.size1_in(0)), ca.SX.sym("p", jac.size1_in(1))
    # J and the tips' positions as one function, common subexpressions (the links' sines and
    # cosines) computed once: a rollout step with tip inputs needs both
    both = ca.Function("foot_kinematics", [q, p], ca.cse([jac(q, p), pos(q, p)]), ["q", "p"], ["J", "tips"])
    funs = [jac, both]
    for f in funs:
        if f.sz_w() > MAX_WORK or f.sz_iw() > 0 or f.sz_arg() > 2 or f.sz_res() > 2:
            raise RuntimeError(f"the generated {f.name()} needs more work space ({f.sz_w()} reals, {f.sz_iw()} "
                               f"integers) than the rollout kernel provides")
    dispatched = build_mode() == "portable" and _x86()
    generated = headers()

    def write_sources(tmp: Path) -> list[Path]:
        cg = ca.CodeGenerator("tips.c", {"with_header": False, "casadi_real": "double"})
        for f in funs:
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        write_c_sources(tmp, generated)
        names = ("rollout_base.c", "rollout_avx2.c", "rollout_avx512.c", "rollout_dispatch.c") if dispatched \
            else ("rollout_single.c",)
        return [tmp / "tips.c", *(tmp / name for name in names)]

    manifest = backends.casadi_path("foot_jacobian").parent.parent / "manifest.json"
    version = ca.__version__  # type: ignore[attr-defined]  # set at run time; casadi's stubs omit it
    key = [*source_key(generated), manifest.read_bytes(), version, str(dispatched), both.serialize()]
    return load_library("rollout_kernel", key, write_sources, (*_FLAGS, *arch_flags()), hint=_HINT,
                        symbols=("rollout", "tanh_array", "rollout_isa", "rollout_set_isa"))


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
def forced_isa(name: str) -> Iterator[None]:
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
        The network, normalisation folded in (`bipedsym.learn.state_model.FusedNetwork`); O <= 16.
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
        ``x[positions[j]]`` = the leg tips' ``[h_L, h_R, yd_L, yd_R][which[j]]`` at k-1 (`SIGNALS["tip"]` of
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
        if n_in > MAX_IN or H > MAX_HIDDEN:
            raise ValueError(f"a {n_in}-{H} network; the kernel takes at most {MAX_IN} inputs and {MAX_HIDDEN} "
                             f"hidden units")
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
