"""`simulate`: the biped on the paper's ground, a controller consulted once per sample.

Timing convention. The controller is called at the start of every sample, t_k = k * sample_dt, with
the state there; its command applies over [t_k, t_k + sample_dt), integrated in substeps of step_dt.
Sample k of the trajectory is the state at the *end* of that interval, t[k] = (k + 1) * sample_dt,
and M[k], F[k] are the moments and tip forces actually applied during it, averaged with the
integrator's quadrature weights (so sample_dt * F[k] is the exact impulse of the sample, even when
contact forces ring faster than a sample). q[k] is thus the consequence of q[k - 1] and M[k], the
form y[k] = f(M[k], y[k - 1]) of the paper's networks. The initial state is `traj.q0`, `traj.qd0`.

A controller returns either four moments (held over the sample) or a `JointCommand`: a PD law
evaluated at every integration step (inside the compiled path). With the paper's point-mass links
some joint directions have a tiny inertia (about 1.4e-3 kg m^2), so a PD law held for 5 ms is
unstable at the gains needed to carry the body; evaluated every 0.5 ms it stands the robot up.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from bipedsym import backends
from bipedsym._validate import choice, finite_array
from bipedsym.dynamics import N_COMMAND, contact_update, vector_field
from bipedsym.ground import WINDOW, ContactParams, Terrain
from bipedsym.integrate import INTEGRATORS
from bipedsym.ops import NumpyOps
from bipedsym.params import Params

BACKENDS = ("compiled", "numpy")


_FIELDS = ("target", "kp", "kd", "feedforward", "limit")


@dataclass(frozen=True)
class JointCommand:
    """PD law M = clip(feedforward + kp (target - q_joint) - kd q'_joint, -limit, limit), per joint.

    Each field is a scalar or a length-4 sequence in joint order beta_L, beta_R, gamma_L, gamma_R.
    Units: target rad, kp N m/rad, kd N m s/rad, feedforward and limit N m. Validated when built.
    """

    target: Sequence[float] | float
    kp: Sequence[float] | float
    kd: Sequence[float] | float
    feedforward: Sequence[float] | float = 0.0
    limit: Sequence[float] | float = math.inf

    def __post_init__(self) -> None:
        # Called once per sample by every controller: one array build and three reductions on the
        # common path; the slow path below only runs to say what is wrong.
        parts = []
        for name in _FIELDS:
            value = getattr(self, name)
            if isinstance(value, list | tuple) and len(value) == 4:
                parts.extend(value)
            elif isinstance(value, int | float) and not isinstance(value, bool):
                parts.extend((value,) * 4)
            else:
                parts.extend(self._four(name, value))
        try:
            ok = all(map(math.isfinite, parts[:16])) and min(parts[4:12]) >= 0 and min(parts[16:]) > 0
            v = np.array(parts, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"JointCommand fields must be numbers, got {self!r}") from None
        if not ok:
            self._explain(v)
        np.minimum(v[16:], 1e300, out=v[16:])  # compiled code needs a finite bound
        v.setflags(write=False)
        object.__setattr__(self, "_vector", v)

    @staticmethod
    def _four(name, value):
        a = np.asarray(value, dtype=float) if not isinstance(value, str) else None
        if a is None or a.shape not in ((), (4,)):
            raise ValueError(f"JointCommand.{name} must be a number or 4 numbers, got {value!r}")
        return np.broadcast_to(a, (4,)).tolist()

    def _explain(self, v):
        for k, name in enumerate(_FIELDS[:4]):
            if not np.isfinite(v[4 * k : 4 * k + 4]).all():
                raise ValueError(f"JointCommand.{name} == {getattr(self, name)!r}, must be finite")
        if (v[4:12] < 0).any():
            raise ValueError(f"JointCommand gains must be >= 0, got kp == {self.kp!r}, kd == {self.kd!r}")
        raise ValueError(f"JointCommand.limit == {self.limit!r}, must be > 0 (N m)")

    def as_vector(self) -> np.ndarray:
        """(20,) [target, kp, kd, feedforward, limit]."""
        return self._vector


def command_vector(out, t: float) -> np.ndarray:
    """Normalise a controller's return value to the (20,) command layout, or say what is wrong."""
    if isinstance(out, JointCommand):
        return out._vector
    try:
        M = np.asarray(out, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"controller returned {out!r} at t = {t:.4f} s; expected 4 moments or a bipedsym.JointCommand"
        ) from None
    if M.shape != (4,):
        raise ValueError(f"controller returned moments of shape {M.shape} at t = {t:.4f} s; expected (4,)")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"controller returned non-finite moments {M.tolist()} at t = {t:.4f} s")
    cmd = np.zeros(N_COMMAND)
    cmd[12:16] = M
    cmd[16:20] = 1e300
    return cmd


class Outcome(str):
    """How a run ended: "ok", "fell" or "diverged" (compares equal to the string), with a message."""

    def __new__(cls, status: str, message: str = ""):
        obj = super().__new__(cls, status)
        obj.message = message
        return obj

    @property
    def status(self) -> str:
        return str(self)

    def __repr__(self) -> str:
        return f"Outcome({str(self)!r}, {self.message!r})"


@dataclass(frozen=True, kw_only=True)
class FallLimits:
    """When a run stops: the torso centre below `min_height` (fraction of l1 + l2 + r0) above the
    ground under it, |alpha| above `max_tilt` rad, or a tip deeper than `max_penetration` m."""

    min_height: float = 0.5
    max_tilt: float = 1.2
    max_penetration: float = 0.05


@dataclass
class Trajectory:
    """A simulated run, one row per sample (see the module docstring for the timing convention).

    t (N,) s; q, qd (N, 7); M (N, 4) N m and F (N, 4) N applied during each sample (means);
    contact (N, 2) bool, tips [L, R] touching at the sample's end; sliding (N, 2) bool; anchor
    (N, 2, 2) stored touch-down points (x, y) (zero when not touching); penetration (N, 2) deepest
    penetration during the sample, m.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    M: np.ndarray
    F: np.ndarray
    contact: np.ndarray
    sliding: np.ndarray
    anchor: np.ndarray
    penetration: np.ndarray
    outcome: Outcome
    q0: np.ndarray
    qd0: np.ndarray
    settings: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def initial_contact(p: Params, terrain: Terrain, q0: np.ndarray, qd0: np.ndarray, cp: ContactParams) -> np.ndarray:
    """Contact state (6,) of a robot placed at (q0, qd0): penetrating tips anchored where they are."""
    windows = _windows(terrain, backends.numpy_function("foot_positions")(q0, p.as_array()))
    state, _ = contact_update(NumpyOps, _NumpyModel, np.concatenate([q0, qd0]), np.zeros(6), windows,
                              p.as_array(), list(cp.as_array()))
    return state


def _windows(terrain: Terrain, tips: np.ndarray) -> np.ndarray:
    return np.concatenate([terrain.window(tips[0]).ravel(), terrain.window(tips[2]).ravel()])


class _NumpyModel:
    mass_matrix = staticmethod(backends.numpy_function("mass_matrix"))
    rhs = staticmethod(backends.numpy_function("rhs"))
    foot_positions = staticmethod(backends.numpy_function("foot_positions"))
    foot_velocities = staticmethod(backends.numpy_function("foot_velocities"))


def _numpy_sample(n_sub, integrator, dt):
    """The reference path: the same formulas, stepped in Python with the generated NumPy model."""
    integ = INTEGRATORS[integrator]

    def run(x, contact, command, windows, p, cp):
        acc = np.zeros(8)
        worst = np.zeros(4)
        cpl = list(cp)
        for _ in range(n_sub):
            f = vector_field(NumpyOps, _NumpyModel, command, contact, windows, p, cpl)
            x, aux = integ.step(NumpyOps, f, x, dt)
            contact, info = contact_update(NumpyOps, _NumpyModel, x, contact, windows, p, cpl)
            acc += aux
            worst = np.maximum(worst, info)
        tips = _NumpyModel.foot_positions(x[:7], p)
        return x, contact, acc[:4] / n_sub, acc[4:] / n_sub, np.concatenate([worst, [tips[0], tips[2]]])

    return run


def _check_settings(duration, sample_dt, step_dt, integrator, backend):
    choice(integrator, "integrator", INTEGRATORS)
    choice(backend, "backend", BACKENDS)
    for name, v in (("duration", duration), ("sample_dt", sample_dt), ("step_dt", step_dt)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} == {v!r}, must be a finite number > 0 (s)")
    n_sub = round(sample_dt / step_dt)
    if n_sub < 1 or abs(n_sub * step_dt - sample_dt) > 1e-9 * sample_dt:
        raise ValueError(f"sample_dt == {sample_dt} must be a whole multiple of step_dt == {step_dt}")
    return n_sub, max(1, round(duration / sample_dt))


def simulate(
    p: Params,
    terrain: Terrain,
    controller: Callable,
    q0,
    qd0,
    duration: float,
    *,
    sample_dt: float = 0.005,
    step_dt: float = 0.0005,
    integrator: str = "rk4",
    backend: str = "compiled",
    contact: ContactParams | None = None,
    limits: FallLimits | None = None,
    contact0=None,
    progress: bool = False,
) -> Trajectory:
    """Simulate one robot for `duration` s; see the module docstring for what each sample holds.

    Arguments: `p` body parameters; `terrain` the ground; `controller(t, q, qd)` returns 4 moments
    (N m) or a `JointCommand`; `q0`, `qd0` (7,) initial state; `integrator` "rk4" or "euler";
    `backend` "compiled" (C, the fast path) or "numpy" (the readable reference); `contact` the ground
    constants (default `ContactParams()`); `limits` when to stop as fallen or diverged; `contact0`
    the initial contact state (6,) [touching_L, anchor_xL, anchor_yL, touching_R, ...] to continue
    a run (default: penetrating tips anchored where they are).
    """
    return simulate_batch(
        [p], [terrain], [controller], np.asarray(q0, dtype=float)[None], np.asarray(qd0, dtype=float)[None],
        duration, sample_dt=sample_dt, step_dt=step_dt, integrator=integrator, backend=backend,
        contact=contact, limits=limits, contact0=None if contact0 is None else [contact0], progress=progress,
    )[0]


def simulate_batch(
    p: Params | Sequence[Params],
    terrain: Terrain | Sequence[Terrain],
    controller: Callable | Sequence[Callable],
    q0,
    qd0,
    duration: float,
    *,
    sample_dt: float = 0.005,
    step_dt: float = 0.0005,
    integrator: str = "rk4",
    backend: str = "compiled",
    contact: ContactParams | None = None,
    limits: FallLimits | None = None,
    contact0=None,
    progress: bool = False,
) -> list[Trajectory]:
    """Simulate B robots side by side, one compiled call per sample for all of them (OpenMP threads).

    `p`, `terrain`, `controller` are one value for all robots or a sequence of B; `q0`, `qd0` have
    shape (B, 7) or (7,). A robot that falls or diverges stops being recorded while the others go on.
    Returns B trajectories, as `simulate` would for each.
    """
    n_sub, n = _check_settings(duration, sample_dt, step_dt, integrator, backend)
    q0 = finite_array(q0, "q0", 7)
    qd0 = finite_array(qd0, "qd0", 7)
    if q0.ndim > 2 or qd0.ndim > 2:
        raise ValueError(f"q0 and qd0 must have shape (7,) or (B, 7), got {q0.shape} and {qd0.shape}")
    sizes = {len(v) for v in (p, terrain, controller) if isinstance(v, Sequence)}
    sizes |= {a.shape[0] for a in (q0, qd0) if a.ndim == 2}
    if len(sizes) > 1:
        raise ValueError(f"batch arguments disagree on the number of robots: {sorted(sizes)}")
    B = sizes.pop() if sizes else 1

    def each(v):
        return list(v) if isinstance(v, Sequence) else [v] * B

    cp = contact or ContactParams()
    limits = limits or FallLimits()
    q0s, qd0s = np.broadcast_to(q0, (B, 7)), np.broadcast_to(qd0, (B, 7))
    c0s = each(None) if contact0 is None else list(contact0)
    runs = [
        _Run(pi, ti, ci, q0s[i].copy(), qd0s[i].copy(), c0s[i], cp, limits, n)
        for i, (pi, ti, ci) in enumerate(zip(each(p), each(terrain), each(controller), strict=True))
    ]
    T = (np.arange(n) + 1) * sample_dt
    bar = _progress(n * B, progress)
    if backend == "compiled":
        _run_compiled(runs, n, n_sub, integrator, step_dt, sample_dt, bar)
    else:
        _run_numpy(runs, n, n_sub, integrator, step_dt, sample_dt, bar)
    if bar is not None:
        bar.close()
    base = dict(sample_dt=sample_dt, step_dt=step_dt, integrator=integrator, backend=backend, contact=cp.as_dict())
    return [r.trajectory(T, base) for r in runs]


class _Run:
    """One robot's run: its state between samples, its recorded samples, its stop check."""

    def __init__(self, p, terrain, controller, q0, qd0, contact0, cp, limits, n):
        if not isinstance(p, Params):
            raise TypeError(f"p must be a bipedsym.Params, got {type(p).__name__}")
        if not isinstance(terrain, Terrain):
            raise TypeError(f"terrain must be a bipedsym.Terrain, got {type(terrain).__name__}")
        if not callable(controller):
            raise TypeError(f"controller must be callable as controller(t, q, qd), got {controller!r}")
        self.p, self.terrain, self.controller, self.q0, self.qd0 = p, terrain, controller, q0, qd0
        self.cp = cp.as_array()
        self.flat = terrain.points.ravel()
        self.x = np.concatenate([q0, qd0])
        if contact0 is None:
            self.c = initial_contact(p, terrain, q0, qd0, cp)
        else:
            self.c = finite_array(contact0, "contact0", 6)
            if self.c.shape != (6,) or not set(self.c[[0, 3]]) <= {0.0, 1.0}:
                raise ValueError(f"contact0 must be (6,) [touching_L, ax_L, ay_L, touching_R, ax_R, ay_R] "
                                 f"with touching 0 or 1, got {self.c.tolist()}")
        tips = backends.numpy_function("foot_positions")(q0, p.as_array())
        self.iL, self.iR = terrain.window_start(tips[0]), terrain.window_start(tips[2])
        self.stop = _Stopper(terrain, p, limits)
        self.X, self.C = np.empty((n, 14)), np.empty((n, 6))
        self.M, self.F, self.info = np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 4))
        self.m = n
        self.active = True
        self.outcome = Outcome("ok", f"simulated {n} samples")

    def command(self, t: float) -> np.ndarray:
        x = self.x
        return command_vector(self.controller(t, x[:7].copy(), x[7:].copy()), t)

    def windows_into(self, out: np.ndarray) -> None:
        W = 2 * WINDOW
        out[:W] = self.flat[2 * self.iL : 2 * self.iL + W]
        out[W:] = self.flat[2 * self.iR : 2 * self.iR + W]

    def record(self, k, t_end, x_new, c_new, F, M, info) -> None:
        bad = self.stop(x_new, info, self.iL, self.iR, t_end)
        if bad is None or bad == "fell":
            self.X[k], self.C[k], self.F[k], self.M[k], self.info[k] = x_new, c_new, F, M, info[:4]
            self.x, self.c = self.X[k], self.C[k]
            self.iL, self.iR = self.terrain.window_start(info[4]), self.terrain.window_start(info[5])
        if bad is not None:
            self.outcome, self.active = bad, False
            self.m = k if bad == "diverged" else k + 1  # a diverged sample is not recorded

    def trajectory(self, T, base: dict) -> Trajectory:
        m = self.m
        if self.outcome == "ok":
            self.outcome = Outcome("ok", f"simulated {T[m - 1]:g} s")
        C = self.C[:m]
        settings = dict(base, params=self.p.as_dict(), terrain=self.terrain.meta)
        return Trajectory(
            t=T[:m].copy(), q=self.X[:m, :7].copy(), qd=self.X[:m, 7:].copy(), M=self.M[:m].copy(),
            F=self.F[:m].copy(), contact=C[:, [0, 3]] > 0.5, sliding=self.info[:m, [1, 3]] > 0.5,
            anchor=C.reshape(m, 2, 3)[:, :, 1:].copy(), penetration=self.info[:m, [0, 2]].copy(),
            outcome=self.outcome, q0=self.q0, qd0=self.qd0, settings=settings,
        )


def _run_compiled(runs, n, n_sub, integrator, step_dt, sample_dt, bar):
    from bipedsym.compiled import compiled_sample

    B = len(runs)
    cs = compiled_sample(n_sub, integrator, step_dt, B)
    inp = {k: v.reshape(B, -1) for k, v in cs.inputs.items()}  # views: (B, size) for B = 1 too
    out = [cs.outputs[k].reshape(B, -1) for k in ("x_next", "contact_next", "F_mean", "M_mean", "info")]
    x_in, c_in, cmd_in, win_in = inp["x"], inp["contact"], inp["command"], inp["windows"]
    for i, r in enumerate(runs):
        inp["p"][i] = r.p.as_array()
        inp["cp"][i] = r.cp
    for k in range(n):
        t = k * sample_dt
        live = [(i, r) for i, r in enumerate(runs) if r.active]
        if not live:
            break
        for i, r in live:
            x_in[i], c_in[i], cmd_in[i] = r.x, r.c, r.command(t)
            r.windows_into(win_in[i])
        cs.run()
        x1, c1, F, M, info = out
        for i, r in live:
            r.record(k, t + sample_dt, x1[i], c1[i], F[i], M[i], info[i])
        if bar is not None:
            bar.update(len(live))


def _run_numpy(runs, n, n_sub, integrator, step_dt, sample_dt, bar):
    step = _numpy_sample(n_sub, integrator, step_dt)
    win = np.empty(4 * WINDOW)
    for r in runs:
        pa, cpa = r.p.as_array(), r.cp
        for k in range(n):
            if not r.active:
                break
            t = k * sample_dt
            cmd = r.command(t)
            r.windows_into(win)
            r.record(k, t + sample_dt, *step(r.x, r.c, cmd, win, pa, cpa))
            if bar is not None:
                bar.update(1)


class _Stopper:
    """Per-sample checks that end a run: non-finite state, deep penetration, a fall."""

    def __init__(self, terrain: Terrain, p: Params, limits: FallLimits):
        self.terrain, self.limits = terrain, limits
        self.min_height = limits.min_height * (p.l1 + p.l2 + p.r0)
        self.last = len(terrain.points) - WINDOW
        self.xs = terrain._xs

    def __call__(self, x, info, iL, iR, t) -> Outcome | None:
        if not math.isfinite(x.sum()):
            return Outcome("diverged", f"non-finite state at t = {t:.3f} s")
        pen = max(info[0], info[2])
        if pen > self.limits.max_penetration:
            return Outcome(
                "diverged",
                f"tip penetration {pen * 1e3:.1f} mm at t = {t:.3f} s exceeds "
                f"{self.limits.max_penetration * 1e3:g} mm: ground too soft for this robot, or the step too large",
            )
        xs = self.xs
        for side, i in ((0, iL), (1, iR)):
            tip = info[4 + side]
            inner = 0 < i < self.last  # at the ends the window's end segments extend, as the terrain's do
            if inner and not (xs[i] <= tip <= xs[i + WINDOW - 1]):
                return Outcome("diverged", f"{'LR'[side]} tip left its terrain window at t = {t:.3f} s: "
                               "terrain segments too short for the tip's speed over one sample")
        height = x[1] - self.terrain.height_at(x[0])
        if height < self.min_height:
            return Outcome("fell", f"torso centre {height:.2f} m above the ground at t = {t:.3f} s "
                           f"(limit {self.min_height:.2f} m)")
        if abs(x[2]) > self.limits.max_tilt:
            return Outcome("fell", f"torso tilted {x[2]:.2f} rad at t = {t:.3f} s (limit {self.limits.max_tilt} rad)")
        return None


def _progress(n, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=n, unit="sample", desc="simulate")


__all__ = ["FallLimits", "JointCommand", "Outcome", "Trajectory", "simulate", "simulate_batch"]
