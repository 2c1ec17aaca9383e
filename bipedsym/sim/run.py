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

One robot runs in the compiled loop (`bipedsym.sim.compiled.SampleLoop`: the samples, stop checks,
terrain windows and recording in C). A controller that has a form compiled to C
(`compiled_controller()`, as `bipedsym.control.walking.WalkingController` has) runs inside it with
no Python between samples; any other controller is called back from C once per sample. A batch
of robots runs in C loops side by side when every controller is compiled, else sample by sample
with the controllers called from Python in robot order; the NumPy backend is the Python reference.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._settings import MAX_WORKERS, Interval, Settings, quantity, real_array
from bipedsym._validate import choice
from bipedsym.model import backends
from bipedsym.model.ops import NumpyOps
from bipedsym.model.params import Params
from bipedsym.sim.command import JointCommand, write_command
from bipedsym.sim.ground import WINDOW, ContactParams, Terrain, check_step, line_height
from bipedsym.sim.integrators import INTEGRATORS
from bipedsym.sim.vector_field import (
    ANCHOR,
    COMMAND,
    COMMAND_FIELDS,
    N_COMMAND,
    N_CONTACT,
    N_FORCES,
    N_INFO,
    N_JOINTS,
    N_Q,
    N_STATE,
    N_STEP_INFO,
    N_WINDOWS,
    PENETRATION,
    QD,
    SLIDING,
    TIP_X,
    TOUCHING,
    WINDOWS,
    Q,
    contact_update,
    vector_field,
)

BACKENDS = ("compiled", "numpy")

#: The sample period, s: the controller is consulted every SAMPLE_DT (the paper's 5 ms); `simulate`'s
#: default, and the period of the data set, of the networks' one-step model and of the walking
#: controller unless told otherwise. STEP_DT, s: the integration step within a sample (10 per sample).
SAMPLE_DT, STEP_DT = 0.005, 0.0005


class Outcome(str):
    """How a run ended: "ok", "fell" or "diverged" (compares equal to the string), with a message."""

    message: str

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
class FallLimits(Settings):
    """When a run stops: the torso centre below `min_height` (fraction of l1 + l2 + r0) above the
    ground under it, |alpha| above `max_tilt` rad, or a tip deeper than `max_penetration` m.

    Allowed: min_height < 1 (at 1 a robot standing with straight legs has fallen), max_tilt > 0,
    max_penetration > 0; -inf, inf respectively switch a check off.
    """

    min_height: float = quantity(0.5, "-", "torso-centre height that is a fall, as a fraction of l1 + l2 + r0",
                                 lt=1, infinite=True)
    max_tilt: float = quantity(1.2, "rad", "torso lean |alpha| that is a fall", gt=0, infinite=True)
    max_penetration: float = quantity(0.05, "m", "tip penetration that ends a run as diverged", gt=0, infinite=True)

    what = "fall limit"


@dataclass
class Trajectory:
    """A simulated run, one row per sample (see the module docstring for the timing convention).

    t (N,) s; q, qd (N, 7); M (N, 4) N m and F (N, 4) N applied during each sample (means);
    command (N, 20) the `JointCommand` each sample ran under, decided by the controller at the
    sample's start (`bipedsym.sim.vector_field.COMMAND` layout: target rad, kp N m/rad, kd
    N m s/rad, feedforward N m, limit N m, each for beta_L, beta_R, gamma_L, gamma_R; a controller
    that returns four moments gives kp = kd = 0, feedforward = the moments); contact (N, 2) bool,
    tips [L, R] touching at the sample's end; sliding (N, 2) bool; anchor (N, 2, 2) stored
    touch-down points (x, y) (zero when not touching); penetration (N, 2) deepest penetration
    during the sample, m; q0, qd0 (7,) the initial state. `simulate` fills every
    field; a run read back from a file that does not store sliding, anchor, penetration, q0 or
    qd0 (`bipedsym.pipeline.dataset.WalkData`) has None there.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    M: np.ndarray
    F: np.ndarray
    contact: np.ndarray
    sliding: np.ndarray | None = None
    anchor: np.ndarray | None = None
    penetration: np.ndarray | None = None
    outcome: Outcome = Outcome("ok")
    q0: np.ndarray | None = None
    qd0: np.ndarray | None = None
    settings: dict = field(default_factory=dict)
    command: np.ndarray | None = None  # last: positional construction keeps its meaning

    def __len__(self) -> int:
        return len(self.t)


def initial_contact(p: Params, terrain: Terrain, q0: np.ndarray, qd0: np.ndarray, cp: ContactParams) -> np.ndarray:
    """Contact state (6,) of a robot placed at (q0, qd0): penetrating tips anchored where they are."""
    windows = _windows(terrain, backends.numpy_function("foot_positions")(q0, p.as_array()))
    state, _ = contact_update(NumpyOps, _NumpyModel, np.concatenate([q0, qd0]), np.zeros(N_CONTACT), windows,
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
        acc = np.zeros(N_FORCES + N_JOINTS)  # the sums of the applied [F, M]
        worst = np.zeros(N_STEP_INFO)  # the running maximum of [penetration, sliding] per tip
        cpl = list(cp)
        for _ in range(n_sub):
            f = vector_field(NumpyOps, _NumpyModel, command, contact, windows, p, cpl)
            x, aux = integ.step(NumpyOps, f, x, dt)
            contact, info = contact_update(NumpyOps, _NumpyModel, x, contact, windows, p, cpl)
            acc += aux
            worst = np.maximum(worst, info)
        tips = _NumpyModel.foot_positions(x[Q], p)
        info = np.concatenate([worst, [tips[0], tips[2]]])  # then TIP_X: x_L, x_R
        return x, contact, acc[:N_FORCES] / n_sub, acc[N_FORCES:] / n_sub, info

    return run


#: Most samples one run records (83 min at 5 ms; its arrays take 272 bytes a sample, 0.3 GB in all),
#: and most integration steps per sample (a step 1000 times shorter than the sample; past that,
#: shorten sample_dt as well).
MAX_SAMPLES, MAX_SUBSTEPS = 1_000_000, 1000

_PERIOD = Interval(gt=0)


def check_run_settings(duration: float, sample_dt: float, step_dt: float, integrator: str,
                       backend: str) -> tuple[int, int, float, float, float]:
    """A run's timing and method checked as `simulate` checks them, before any work: returns (the
    substeps per sample, the samples, duration, sample_dt, step_dt); a ValueError naming a value and
    what is allowed otherwise (also the duration's samples beyond MAX_SAMPLES)."""
    choice(integrator, "integrator", INTEGRATORS)
    choice(backend, "backend", BACKENDS)
    duration, sample_dt, step_dt = (_PERIOD.check(name, v, "s") for name, v in
                                    (("duration", duration), ("sample_dt", sample_dt), ("step_dt", step_dt)))
    n_sub = round(sample_dt / step_dt)
    if n_sub > MAX_SUBSTEPS:
        raise ValueError(f"sample_dt == {sample_dt} is {sample_dt / step_dt:.3g} steps of step_dt == {step_dt}, more "
                         f"than MAX_SUBSTEPS == {MAX_SUBSTEPS}: use a shorter sample_dt or a longer step_dt")
    if n_sub < 1 or abs(n_sub * step_dt - sample_dt) > 1e-9 * sample_dt:
        raise ValueError(f"sample_dt == {sample_dt} must be a whole multiple of step_dt == {step_dt}")
    n = max(1, round(duration / sample_dt))
    if n > MAX_SAMPLES:
        raise ValueError(f"duration == {duration} s is {n:.3g} samples of sample_dt == {sample_dt} s, more than "
                         f"MAX_SAMPLES == {MAX_SAMPLES}: simulate in pieces (contact0= continues a run) or sample "
                         "less often")
    return n_sub, n, duration, sample_dt, step_dt


def _check_start(run: _Run, robot: str) -> None:
    """Refuse a start below the ground: the torso centre or the hip under the surface, or a tip deeper
    (normal to the segment under it, as the run measures penetration) than the penetration that
    would end the run as diverged at once. Shallower tips are anchored where they are, as a
    continued run's are."""
    p, terrain, (x0, y0, alpha) = run.p, run.terrain, run.q0[:3].tolist()
    tips = backends.numpy_function("foot_positions")(run.q0, p.as_array()).tolist()
    fix = "raise y0 (q0[1]); model.standing_state and controller.start_state place a robot above the ground"
    hip = (x0 - p.r0 * math.sin(alpha), y0 - p.r0 * math.cos(alpha))
    for name, (x, y) in (("torso centre", (x0, y0)), ("hip", hip)):
        depth = terrain.height_at(x) - y
        if depth > 0:
            raise ValueError(f"{robot}q0 starts the {name} {depth:.3g} m below the ground (at x == {x:.3g} m): {fix}")
    limit = run.stop.limits.max_penetration
    for side, x, y in (("L", tips[0], tips[1]), ("R", tips[2], tips[3])):
        i = terrain.segment_index(x)
        (xa, ya), (xb, yb) = terrain.points[i].tolist(), terrain.points[i + 1].tolist()
        depth = (terrain.height_at(x) - y) * (xb - xa) / math.hypot(xb - xa, yb - ya)
        if depth > limit:
            raise ValueError(f"{robot}q0 starts the {side} tip {depth:.3g} m below the ground (at x == {x:.3g} m), "
                             f"deeper than FallLimits.max_penetration == {limit:g} m: {fix}")


class LearnedDynamics(Protocol):
    """What ``dynamics=`` takes besides "physics": a learned step the compiled loop runs in place of
    the physics sample, such as `bipedsym.learn.neural_sim.NeuralSimulator`."""

    sample_dt: float  # s, the sample period the model steps

    def compiled_dynamics(self, sample_dt: float) -> Any: ...  # a `bipedsym.sim.compiled.CompiledDynamics`


#: A controller: called at each sample's start as ``controller(t, q, qd)`` (s, (7,), (7,)), returning four
#: joint moments (N m, `M`'s order) or a `JointCommand`.
Controller: TypeAlias = Callable[[float, np.ndarray, np.ndarray], Any]
#: The dynamics a run steps: "physics" (the only string allowed), or a learned model.
Dynamics: TypeAlias = "str | LearnedDynamics"


def simulate(
    p: Params,
    terrain: Terrain,
    controller: Controller,
    q0: ArrayLike,
    qd0: ArrayLike,
    duration: float,
    *,
    sample_dt: float = SAMPLE_DT,
    step_dt: float = STEP_DT,
    integrator: str = "rk4",
    backend: str = "compiled",
    contact: ContactParams | None = None,
    limits: FallLimits | None = None,
    contact0: ArrayLike | None = None,
    progress: bool = False,
    dynamics: Dynamics = "physics",
) -> Trajectory:
    """Simulate one robot for `duration` s; see the module docstring for what each sample holds.

    Arguments: `p` body parameters; `terrain` the ground; `controller(t, q, qd)` returns 4 moments
    (N m) or a `JointCommand`; `q0`, `qd0` (7,) initial state; `integrator` "rk4" or "euler";
    `backend` "compiled" (C, the fast path) or "numpy" (the readable reference); `contact` the ground
    constants (default `ContactParams()`); `limits` when to stop as fallen or diverged; `contact0`
    the initial contact state (6,) [touching_L, anchor_xL, anchor_yL, touching_R, ...] to continue
    a run (default: penetrating tips anchored where they are); `dynamics` what steps a sample:
    "physics" (the equations of motion and the ground law, integrated) or a learned model that
    stands in for them (`bipedsym.load_surrogate("results/neural_sim")`, a
    `bipedsym.learn.neural_sim.NeuralSimulator`: the same controllers, stop checks and
    `Trajectory`; compiled backend only; step_dt and integrator are the physics' and unused then).

    Refused before the run (ValueError naming the cause): a start with the torso centre or hip
    below the ground, or a tip deeper than `limits.max_penetration`; more than MAX_SAMPLES samples
    or MAX_SUBSTEPS steps per sample; ground springs the step cannot integrate
    (`bipedsym.sim.ground.check_step`, which warns of too much damping).
    """
    return simulate_batch(
        [p], [terrain], [controller], real_array(q0, "q0", 7)[None], real_array(qd0, "qd0", 7)[None],
        duration, sample_dt=sample_dt, step_dt=step_dt, integrator=integrator, backend=backend,
        contact=contact, limits=limits, contact0=None if contact0 is None else [contact0], progress=progress,
        dynamics=dynamics,
    )[0]


def simulate_batch(
    p: Params | Sequence[Params],
    terrain: Terrain | Sequence[Terrain],
    controller: Controller | Sequence[Controller],
    q0: ArrayLike,
    qd0: ArrayLike,
    duration: float,
    *,
    sample_dt: float = SAMPLE_DT,
    step_dt: float = STEP_DT,
    integrator: str = "rk4",
    backend: str = "compiled",
    contact: ContactParams | None = None,
    limits: FallLimits | None = None,
    contact0: Sequence[ArrayLike | None] | None = None,
    progress: bool = False,
    threads: int | None = None,
    dynamics: Dynamics = "physics",
) -> list[Trajectory]:
    """Simulate B robots side by side in compiled code, split across `threads` OpenMP threads
    (default: every CPU this process may use; ignored for one robot and for backend "numpy").

    `p`, `terrain`, `controller` are one value for all robots or a sequence of B; `q0`, `qd0` have
    shape (B, 7) or (7,). A robot that falls or diverges stops being recorded while the others go on.
    Returns B trajectories, the same bits `simulate` gives each robot alone. An error in one robot
    (a controller's invalid command, say) is raised once the others are done, naming the robot
    (``exc.robot``).

    When every controller has a compiled form (`WalkingController`), whole walks run in C: each call
    advances every robot by many samples (controller, sample, stop checks, recording; about
    `LOOP_PIECE` per thread and call), with no Python between samples. Otherwise every controller,
    compiled ones included, is called from Python once per sample and robot, and one compiled call
    per sample steps all robots. A controller that keeps state (`WalkingController`) is one object
    per robot: passing the same one for two robots is refused.

    `dynamics` (see `simulate`): a learned model runs compiled, one step per robot; robots with
    Python controllers then run one after another.
    """
    n_sub, n, duration, sample_dt, step_dt = check_run_settings(duration, sample_dt, step_dt, integrator, backend)
    bodies = list(p) if isinstance(p, Sequence) else [p]
    learned = _check_dynamics(dynamics, backend, sample_dt, [b for b in bodies if isinstance(b, Params)],
                              contact if isinstance(contact, ContactParams) else ContactParams())
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int | np.integer)
                                or not 1 <= threads <= MAX_WORKERS):
        raise ValueError(f"threads == {threads!r}, must be an integer from 1 to {MAX_WORKERS} (or None: every CPU)")
    threads = None if threads is None else int(threads)
    q0 = real_array(q0, "q0", 7)
    qd0 = real_array(qd0, "qd0", 7)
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
    for name, value, kind in (("contact", cp, ContactParams), ("limits", limits, FallLimits)):
        if not isinstance(value, kind):
            raise TypeError(f"{name} must be a bipedsym.{kind.__name__}, got {type(value).__name__}")
    q0s, qd0s = np.broadcast_to(q0, (B, 7)), np.broadcast_to(qd0, (B, 7))
    c0s = each(None) if contact0 is None else list(contact0)
    runs = [
        _Run(pi, ti, ci, q0s[i].copy(), qd0s[i].copy(), c0s[i], cp, limits, n)
        for i, (pi, ti, ci) in enumerate(zip(each(p), each(terrain), each(controller), strict=True))
    ]
    for i, r in enumerate(runs):
        _check_start(r, f"robot {i}: " if B > 1 else "")
    seen: dict[int, int] = {}
    for i, r in enumerate(runs):
        if callable(getattr(r.controller, "compiled_controller", None)):
            j = seen.setdefault(id(r.controller), i)
            if j != i:
                raise ValueError(f"robots {j} and {i} share one {type(r.controller).__name__}, which keeps the "
                                 f"gait's state: give each robot its own controller")
    for pi in {r.p for r in runs}:
        check_step(cp, pi, integrator, step_dt, sample_dt)
    T = (np.arange(n) + 1) * sample_dt
    bar = _progress(n * B, progress)
    forms = _compiled_forms(runs) if backend == "compiled" and B > 1 else None
    for r in runs:
        r.dynamics = None if learned is None else learned.compiled_dynamics(sample_dt)
    if backend == "compiled" and (B == 1 or (learned is not None and forms is None)):
        failed = None
        for i, r in enumerate(runs):
            try:
                _run_one_compiled(r, n_sub, integrator, step_dt, sample_dt, bar)
            except (ValueError, TypeError, RuntimeError) as exc:
                if B == 1:
                    raise
                failed = failed or _robot_error(exc, i)
        if failed is not None:
            raise failed
    elif forms is not None:
        _run_batch_looped(runs, forms, n_sub, integrator, step_dt, sample_dt, bar, threads)
    elif backend == "compiled":
        _run_compiled(runs, n, n_sub, integrator, step_dt, sample_dt, bar, threads)
    else:
        _run_numpy(runs, n, n_sub, integrator, step_dt, sample_dt, bar)
    if bar is not None:
        bar.close()
    base = dict(sample_dt=sample_dt, step_dt=step_dt, integrator=integrator, backend=backend, contact=cp.as_dict())
    if learned is not None:  # (a physics run's settings stay as they were: the data set's bytes)
        base["dynamics"] = learned.describe()
    return [r.trajectory(T, base) for r in runs]


def _check_dynamics(dynamics, backend: str, sample_dt: float, bodies=(), cp: ContactParams | None = None):
    """The learned model `dynamics` stands for, or None for the physics; refused: anything else, the
    NumPy backend with a learned model, a sample period the model was not trained for, a body (one
    of `bodies`, Params) or ground (`cp`) other than the one it learned (`trained_on()`: neither is
    an input of the model, so the domain check cannot see them)."""
    if isinstance(dynamics, str) and dynamics == "physics":
        return None
    if not callable(getattr(dynamics, "compiled_dynamics", None)):
        raise ValueError(f"dynamics == {dynamics!r}, must be 'physics' or a learned model with compiled_dynamics() "
                         "(bipedsym.load_surrogate('results/neural_sim'))")
    if backend != "compiled":
        raise ValueError(f"a learned dynamics runs compiled only, got backend == {backend!r}")
    if abs(dynamics.sample_dt - sample_dt) > 1e-12 * sample_dt:
        raise ValueError(f"sample_dt == {sample_dt} s, but the learned dynamics steps {dynamics.sample_dt} s samples")
    trained = dynamics.trained_on() if callable(getattr(dynamics, "trained_on", None)) else {}
    for what, want, given in [*(("params", trained.get("params"), p.as_dict()) for p in bodies),
                              ("contact", trained.get("contact"), None if cp is None else cp.as_dict())]:
        if want is None or given is None:
            continue
        changed = sorted(k for k in set(want) | set(given) if want.get(k) != given.get(k))
        if changed:
            learned = ", ".join(f"{k} {want.get(k)}" for k in changed)
            here = ", ".join(f"{k} {given.get(k)}" for k in changed)
            raise ValueError(f"the learned dynamics was trained on other {what} ({learned}); this run has {here}: "
                             f"train a model for them (`bipedsym neural --config` with the [{what}] section) or use "
                             f"dynamics='physics'")
    return dynamics


class _Run:
    """One robot's run: its recorded samples, its current terrain windows and command, its stop check.

    Row k + 1 of X (n + 1, 14) and C (n + 1, 6) is the state after sample k, row 0 the initial one,
    so the compiled path integrates straight from one row into the next; info (n, 6) is the sample
    function's info. `k` is the number of samples recorded so far, their state X[k], C[k].
    """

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
        self.X, self.C = np.empty((n + 1, N_STATE)), np.empty((n + 1, N_CONTACT))
        self.X[0, Q], self.X[0, QD] = q0, qd0
        if contact0 is None:
            self.C[0] = initial_contact(p, terrain, q0, qd0, cp)
        else:
            c0 = real_array(contact0, "contact0", N_CONTACT)
            if c0.shape != (N_CONTACT,) or not set(c0[list(TOUCHING)]) <= {0.0, 1.0}:
                raise ValueError(f"contact0 must be (6,) [touching_L, ax_L, ay_L, touching_R, ax_R, ay_R] "
                                 f"with touching 0 or 1, got {c0.tolist()}")
            self.C[0] = c0
        self.M, self.F, self.info = np.empty((n, N_JOINTS)), np.empty((n, N_FORCES)), np.empty((n, N_INFO))
        self.U = np.empty((n, N_COMMAND))  # each sample's command (`Trajectory.command`)
        self.cmd = np.zeros(N_COMMAND)
        self.cmd_bytes = memoryview(self.cmd).cast("B")
        self.win = np.empty(N_WINDOWS)
        tips = backends.numpy_function("foot_positions")(q0, p.as_array())
        self.set_windows(terrain.window_start(tips[0]), terrain.window_start(tips[2]))
        self.stop = _Stopper(terrain, p, limits)
        self.k = 0
        self.active = True
        self.outcome = Outcome("ok", f"simulated {n} samples")
        self.dynamics = None  # a learned model's `CompiledDynamics`, or None: the physics

    def command(self, t: float) -> None:
        """Ask the controller at time t (s), with the current state, and write its command into `cmd`."""
        x = self.X[self.k]
        write_command(self.controller(t, x[Q].copy(), x[QD].copy()), t, self.cmd_bytes)

    def set_windows(self, iL: int, iR: int) -> None:
        """Hand the terrain windows starting at points iL, iR to the following samples."""
        self.iL, self.iR = iL, iR
        for side, i in enumerate((iL, iR)):
            self.win[WINDOWS[side]] = self.flat[2 * i : 2 * (i + WINDOW)]

    def record(self, k, t_end, x_new, c_new, F, M, info) -> None:
        """Check and keep sample k (its end at t_end, s), or stop the run."""
        x, row = x_new.tolist(), info.tolist()
        bad = self.stop.check(all(map(math.isfinite, x)), x[0], x[1], x[2], row[PENETRATION[0]], row[PENETRATION[1]],
                              row[TIP_X[0]], row[TIP_X[1]], self.iL, self.iR, t_end)
        if bad is None or bad == "fell":
            self.X[k + 1], self.C[k + 1], self.F[k], self.M[k], self.info[k] = x_new, c_new, F, M, info
            self.U[k] = self.cmd
            self.k = k + 1
            iL, iR = (self.terrain.window_start(row[i]) for i in TIP_X)
            if (iL, iR) != (self.iL, self.iR):
                self.set_windows(iL, iR)
        if bad is not None:
            self.finish(k, bad)

    def finish(self, k, bad: Outcome) -> None:
        """Stop at sample k: a fall is recorded, a diverged sample is not."""
        self.outcome, self.active = bad, False
        self.k = k if bad == "diverged" else k + 1

    def trajectory(self, T, base: dict) -> Trajectory:
        m = self.k
        if self.outcome == "ok":
            self.outcome = Outcome("ok", f"simulated {T[m - 1]:g} s")
        X, C, info = self.X[1 : m + 1], self.C[1 : m + 1], self.info[:m]
        settings = dict(base, params=self.p.as_dict(), terrain=self.terrain.meta)
        return Trajectory(
            t=T[:m].copy(), q=X[:, Q].copy(), qd=X[:, QD].copy(), M=self.M[:m].copy(),
            F=self.F[:m].copy(), command=self.U[:m].copy(), contact=C[:, list(TOUCHING)] > 0.5,
            sliding=info[:, list(SLIDING)] > 0.5,
            anchor=np.stack([C[:, a] for a in ANCHOR], axis=1), penetration=info[:, list(PENETRATION)],
            outcome=self.outcome, q0=self.q0, qd0=self.qd0, settings=settings,
        )


def _run_one_compiled(r: _Run, n_sub, integrator, step_dt, sample_dt, bar):
    """`simulate`'s loop for one robot: the compiled loop (`_run_one_looped`), with the controller's
    compiled form (`compiled_controller()`, as `WalkingController`'s) or, for a controller in Python,
    the controller called back from C once per sample (`_python_form`)."""
    from bipedsym.sim.compiled import compiled_sample

    sampler = compiled_sample(n_sub, integrator, step_dt).rows(
        r.X, r.C, r.cmd, r.win, r.p.as_array(), r.cp, r.F, r.M, r.info, r.U, r.dynamics)
    form = getattr(r.controller, "compiled_controller", None)
    compiled = form() if callable(form) else None
    if compiled is not None:
        _run_one_looped(r, sampler, compiled, sample_dt, bar)
        return
    interrupted: list[bool] = []
    with _deferred_interrupt(interrupted):
        _run_one_looped(r, sampler, _python_form(r, sampler, interrupted), sample_dt, bar)


@contextlib.contextmanager
def _deferred_interrupt(flag: list[bool]) -> Iterator[None]:
    """While C runs a Python controller, Ctrl-C sets `flag` instead of raising: raised on entering a
    ctypes callback, before its `try`, a KeyboardInterrupt is printed and lost by ctypes. The
    controller's callback raises it inside its `try` instead, which ends the loop. Only the main
    thread's default handler is replaced (an ignored SIGINT, or an own handler, is left alone); the
    handler is restored after the block, and an interrupt that came too late for a callback is
    raised then."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    signal.signal(signal.SIGINT, lambda signum, frame: flag.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if flag:
        raise KeyboardInterrupt


def _python_form(r: _Run, sampler, interrupted: list[bool] | None = None):
    """Robot r's Python controller as the compiled loop's controller (a `CompiledController` whose
    function is a ctypes callback): per sample, the controller gets two fresh (7,) copies of the
    state row C is at and its command is packed into the run's command buffer, which the loop reads
    (a `JointCommand` as its 160 bytes). Anything the controller raises (an interrupt too) ends the
    loop before the sample and is raised again by `finish`."""
    from bipedsym.sim.compiled import CONTROL_FN, CompiledController

    X, n_q, n_state = r.X.reshape(-1), N_Q, N_STATE
    controller, cmd_bytes, rows = r.controller, r.cmd_bytes, sampler.rows_state
    raised: list[BaseException] = []

    flag = interrupted if interrupted is not None else []

    def control(_state, t, _q, _qd, _command) -> int:
        try:
            if flag:  # Ctrl-C while C ran (`_deferred_interrupt`)
                flag.clear()
                raise KeyboardInterrupt
            o = n_state * rows.k
            out = controller(t, X[o : o + n_q].copy(), X[o + n_q : o + n_state].copy())
            write_command(out, t, cmd_bytes)
            return 0
        except BaseException as exc:  # noqa: BLE001 - C cannot unwind: carried out, raised by finish
            raised.append(exc)
            return 1

    def finish() -> None:
        if raised:
            flag.clear()  # raised here, not again by `_deferred_interrupt`
            raise raised[0]

    callback = CONTROL_FN(control)
    address = ctypes.cast(callback, ctypes.c_void_p).value
    assert address is not None
    return CompiledController(address, 0, finish, keep=callback)


#: Samples per call of the compiled loop (about 0.15 s of a walk).
LOOP_PIECE = 10_000


def _run_one_looped(r: _Run, sampler, compiled, sample_dt, bar):
    """`simulate`'s loop for a controller compiled to C (`controller.compiled_controller()`, a
    `bipedsym.sim.compiled.CompiledController`): the run in C (`SampleLoop`), LOOP_PIECE samples
    per call (a progress bar: 1 % of the run), so Python sees an interrupt within a fraction of a
    second. C judges the stop conditions as `_Stopper.check` does; when it stops, `_Stopper.check`
    on the same numbers names the outcome."""
    from bipedsym.sim.compiled import LOOP_DONE

    n, stop = len(r.F), r.stop
    loop = sampler.loop(compiled, r.terrain.points, r.iL, r.iR, sample_dt, stop.min_height, stop.max_penetration,
                        stop.max_tilt)
    piece = LOOP_PIECE if bar is None else max(1, n // 100)
    try:
        while True:
            k = sampler.k
            code = loop.run(min(k + piece, n))
            if bar is not None:
                bar.update(sampler.k - k)
            if code == LOOP_DONE and sampler.k < n:
                continue
            break
    finally:
        compiled.finish()
        r.iL, r.iR = loop.window_starts
    _loop_ended(r, loop, code, sample_dt)


def _loop_ended(r: _Run, loop, code: int, sample_dt: float, t0: float = 0.0) -> None:
    """Record how robot r's compiled loop ended (a LOOP_ code of `SampleLoop.run`, after which it
    takes no more samples): done, stopped (`_Stopper.check` names the outcome), or an error raised."""
    from bipedsym.sim.compiled import LOOP_DONE, LOOP_NO_COMMAND, LOOP_OUT_OF_DOMAIN, LOOP_STOPPED

    stop, k = r.stop, loop.sampler.k
    if code == LOOP_DONE:
        r.k = k
    elif code == LOOP_STOPPED:
        k -= 1
        x, row = r.X[k + 1].tolist(), r.info[k].tolist()
        iL, iR = loop.window_starts
        bad = stop.check(all(map(math.isfinite, x)), x[0], x[1], x[2], row[PENETRATION[0]], row[PENETRATION[1]],
                         row[TIP_X[0]], row[TIP_X[1]], iL, iR, t0 + k * sample_dt + sample_dt)
        if bad is None:
            raise RuntimeError(f"the compiled loop stopped after sample {k}, where _Stopper.check finds nothing wrong")
        r.finish(k, bad)
    elif code == LOOP_OUT_OF_DOMAIN:
        r.finish(k, Outcome("diverged", f"{r.dynamics.refusal()} at t = {t0 + k * sample_dt:.3f} s"))
    elif code == LOOP_NO_COMMAND:
        cmd = r.cmd
        JointCommand(*(cmd[COMMAND[name]].tolist() for name in COMMAND_FIELDS))  # raises, naming the bad field
        raise RuntimeError(f"the compiled controller gave no command at sample {k}: {cmd.tolist()}")
    else:
        # a learned dynamics says why its step failed (`refusal`); one written in Python keeps the
        # exception C could not unwind as its `keep.error` (bipedsym.learn.state_model_loop)
        why = r.dynamics.refusal() if r.dynamics is not None else ""
        cause = getattr(r.dynamics.keep, "error", None) if r.dynamics is not None else None
        raise RuntimeError(f"compiled sample function reported an error at sample {k}" + (f": {why}" if why else "")
                           ) from (cause if isinstance(cause, BaseException) else None)


def _run_batch_looped(runs: list[_Run], forms: list, n_sub, integrator, step_dt, sample_dt, bar, threads) -> None:
    """`simulate_batch`'s loop when every robot's controller is compiled to C (`forms`, their
    `CompiledController`s): each robot's `SampleLoop` over its own rows, all of them advanced by one
    C call (`LoopBatch`, OpenMP threads) per LOOP_PIECE samples; a robot that stops leaves the
    batch, the others go on. Each robot gives the bits `simulate` gives it alone."""
    from bipedsym.sim.compiled import LOOP_DONE, LoopBatch, compiled_sample

    cs = compiled_sample(n_sub, integrator, step_dt)
    n = len(runs[0].F)
    loops = []
    for r, compiled in zip(runs, forms, strict=True):
        sampler = cs.rows(r.X, r.C, r.cmd, r.win, r.p.as_array(), r.cp, r.F, r.M, r.info, r.U, r.dynamics)
        stop = r.stop
        loops.append(sampler.loop(compiled, r.terrain.points, r.iL, r.iR, sample_dt, stop.min_height,
                                  stop.max_penetration, stop.max_tilt))
    batch = LoopBatch(loops, threads)
    piece = LOOP_PIECE if bar is None else max(1, n // 100)
    live, ended = list(range(len(runs))), {}
    try:
        k_end = 0
        while live:
            # about LOOP_PIECE samples per thread and call, so Python sees an interrupt as soon as alone
            k_end = min(k_end + max(1, piece * min(batch.threads, len(live)) // len(live)), n)
            before = sum(loops[i].sampler.k for i in live)
            codes = batch.run(k_end, live)
            if bar is not None:
                bar.update(sum(loops[i].sampler.k for i in live) - before)
            for i, code in zip(live, codes, strict=True):
                if code != LOOP_DONE or loops[i].sampler.k >= n:
                    ended[i] = code
            live = [i for i in live if i not in ended]
    finally:
        for r, loop, compiled in zip(runs, loops, forms, strict=True):
            compiled.finish()
            r.iL, r.iR = loop.window_starts
    failed = None
    for i, r in enumerate(runs):
        try:
            _loop_ended(r, loops[i], ended[i], sample_dt)
        except (ValueError, RuntimeError) as exc:  # the others' outcomes are recorded first
            failed = failed or _robot_error(exc, i)
    if failed is not None:
        raise failed


def _robot_error(exc: Exception, i: int) -> Exception:
    """`exc` (a ValueError, TypeError or RuntimeError of robot i in a batch) again, its message
    prefixed with the robot and its index in ``.robot``."""
    new = type(exc)(f"robot {i}: {exc}")
    new.robot = i  # type: ignore[attr-defined]
    new.__cause__ = exc
    return new


def _compiled_forms(runs: list[_Run]) -> list | None:
    """Every robot's controller compiled to C (`compiled_controller()`), or None when one has no
    compiled form (the batch then calls the controllers from Python)."""
    makers = [getattr(r.controller, "compiled_controller", None) for r in runs]
    if not all(callable(m) for m in makers):
        return None
    forms = [m() for m in makers]  # type: ignore[misc]
    return forms if all(f is not None for f in forms) else None


def _run_compiled(runs, n, n_sub, integrator, step_dt, sample_dt, bar, threads=None):
    """B robots, one batched compiled call per sample (its own buffers: a controller may simulate)."""
    from bipedsym.sim.compiled import CompiledSample

    B = len(runs)
    cs = CompiledSample(n_sub, integrator, step_dt, B, threads)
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
            try:
                r.command(t)
            except (ValueError, TypeError, RuntimeError) as exc:
                raise _robot_error(exc, i) from exc
        for i, r in live:
            x_in[i], c_in[i], cmd_in[i], win_in[i] = r.X[k], r.C[k], r.cmd, r.win
        cs.run()
        x1, c1, F, M, info = out
        for i, r in live:
            r.record(k, t + sample_dt, x1[i], c1[i], F[i], M[i], info[i])
        if bar is not None:
            bar.update(len(live))


def _run_numpy(runs, n, n_sub, integrator, step_dt, sample_dt, bar):
    step = _numpy_sample(n_sub, integrator, step_dt)
    for r in runs:
        pa, cpa = r.p.as_array(), r.cp
        for k in range(n):
            if not r.active:
                break
            t = k * sample_dt
            r.command(t)
            r.record(k, t + sample_dt, *step(r.X[k], r.C[k], r.cmd, r.win, pa, cpa))
            if bar is not None:
                bar.update(1)


class _Stopper:
    """The conditions that end a run, stated once (`check`) for every loop: a non-finite state, deep
    penetration, a tip outside its terrain window, a fall (torso too low or tilted too far)."""

    def __init__(self, terrain: Terrain, p: Params, limits: FallLimits):
        self.terrain, self.limits = terrain, limits
        self.min_height = limits.min_height * (p.l1 + p.l2 + p.r0)
        self.max_penetration, self.max_tilt = limits.max_penetration, limits.max_tilt
        self.last = len(terrain.points) - WINDOW
        self.xs = terrain.xs
        self._ground = (math.inf, -math.inf, 0.0, 0.0, 1.0, 0.0)  # an empty span: looked up on first use

    def ground(self, x: float) -> tuple[float, float, float, float, float, float]:
        """(lo, hi, x0, y0, x1, y1): the terrain segment (x0, y0) -> (x1, y1) under every abscissa in
        [lo, hi), m (`Terrain.segment_index`, `Terrain.segment_span`, `Terrain.segment_ends`)."""
        i = self.terrain.segment_index(x)
        return (*self.terrain.segment_span(i), *self.terrain.segment_ends(i))

    def window_at(self, x: float) -> tuple[int, float, float]:
        """(i, lo, hi): Terrain.window_start(x), and the abscissae [lo, hi) m for which it is the same."""
        xs, last = self.xs, self.last
        i = self.terrain.window_start(x)
        return i, xs[i + 1] if i > 0 else -math.inf, xs[i + 2] if i < last else math.inf

    @staticmethod
    def _left_window(side: str, t: float) -> Outcome:
        return Outcome("diverged", f"{side} tip left its terrain window at t = {t:.3f} s: terrain segments too "
                       "short for the tip's speed over one sample")

    def check(self, finite: bool, x0: float, y0: float, alpha: float, pen_L: float, pen_R: float, tip_L: float,
              tip_R: float, iL: int, iR: int, t: float) -> Outcome | None:
        """How the run ends after a sample, or None while it goes on.

        Arguments: whether the new state is finite; its x0, y0 m and alpha rad; the sample's deepest
        penetration of each tip, m, and the tips' x at its end, m; the starts iL, iR of the terrain
        windows the sample used (`Terrain.window_start`); t the sample's end, s. A diverged sample is
        not recorded, a fall is.
        """
        if not finite:
            return Outcome("diverged", f"non-finite state at t = {t:.3f} s")
        limit = self.max_penetration
        if pen_L > limit or pen_R > limit:
            return Outcome(
                "diverged",
                f"tip penetration {max(pen_L, pen_R) * 1e3:.1f} mm at t = {t:.3f} s exceeds {limit * 1e3:g} mm: "
                "ground too soft for this robot, or the step too large",
            )
        # Each tip within the window its sample used (at the terrain's ends the window's end segments
        # extend, as the terrain's do); the two tips written out, a loop costs more than the rest here.
        xs, last = self.xs, self.last
        if 0 < iL < last and not (xs[iL] <= tip_L <= xs[iL + WINDOW - 1]):
            return self._left_window("L", t)
        if 0 < iR < last and not (xs[iR] <= tip_R <= xs[iR + WINDOW - 1]):
            return self._left_window("R", t)
        lo, hi, gx0, gy0, gx1, gy1 = self._ground
        if not (lo <= x0 < hi):  # the torso stays over one segment for many samples
            lo, hi, gx0, gy0, gx1, gy1 = self._ground = self.ground(x0)
        height = y0 - line_height(x0, gx0, gy0, gx1, gy1)
        if height < self.min_height:
            return Outcome("fell", f"torso centre {height:.2f} m above the ground at t = {t:.3f} s "
                           f"(limit {self.min_height:.2f} m)")
        if abs(alpha) > self.max_tilt:
            return Outcome("fell", f"torso tilted {alpha:.2f} rad at t = {t:.3f} s (limit {self.max_tilt} rad)")
        return None


def _progress(n, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=n, unit="sample", desc="simulate")


__all__ = ["FallLimits", "JointCommand", "Outcome", "Trajectory", "simulate", "simulate_batch"]


# -- stepping a sample at a time ------------------------------------------------------------------

#: Rows of recorded state a `Simulator` holds before it starts again at row 0 (its own bookkeeping;
#: any number of samples can be stepped): about 100 kB a robot.
CAPACITY = 512


def _no_controller(t, q, qd):  # pragma: no cover - the loop's hold_control commands every sample
    raise RuntimeError("a Simulator is stepped with commands (Simulator.step), it has no controller")


class Simulator:
    """One robot on its terrain, advanced by `step` with a command held over each sample: the
    stepping form of `simulate`, for control loops that live outside it (reinforcement learning,
    model-predictive control, an interactive session)::

        sim = Simulator(p, terrain, q0, qd0)
        while not sim.done and sim.t < 10.0:
            sim.step(moments)          # (4,) N m, or a JointCommand, held over the sample
            q, qd = sim.q, sim.qd

    Each `step(command, n)` is one call into simulate's compiled loop (``csrc/sample_loop.c``):
    the same sample function, stop checks and terrain windows, with a controller that holds the
    command (``hold_control``), so a run stepped sample by sample is the same bits as `simulate`
    with a controller returning the same commands. The state stays in the loop's rows between calls.

    Arguments as `simulate`'s: `p` body parameters; `terrain` the ground; `q0`, `qd0` (7,) the
    initial state; `contact0` (6,) the initial contact state (default: penetrating tips anchored
    where they are); `sample_dt`, `step_dt` s; `integrator` "rk4" or "euler"; `contact` the ground
    constants; `limits` when the run ends as fallen or diverged; `dynamics` "physics" or a learned
    model (`simulate`'s): the stepping form of the neural simulator. Refused at once (ValueError)
    as `simulate` refuses them: a start below the ground, steps the ground springs cannot take.
    Needs a C compiler on first use, as the compiled simulator does.

    `out_of_domain` is True once a learned dynamics has refused a sample's start as outside its
    domain (the run then ends as "diverged", `outcome.message` naming the input), False otherwise:
    what tells that end from the physics' own "diverged" (a non-finite state, deep penetration).
    """

    def __init__(self, p: Params, terrain: Terrain, q0: ArrayLike, qd0: ArrayLike, *,
                 contact0: ArrayLike | None = None, sample_dt: float = SAMPLE_DT, step_dt: float = STEP_DT,
                 integrator: str = "rk4", contact: ContactParams | None = None, limits: FallLimits | None = None,
                 dynamics: Dynamics = "physics") -> None:
        from bipedsym.sim.compiled import compiled_sample

        # everything checked before the compiled sample is built (which may take a compiler's seconds)
        sample_dt, step_dt = (_PERIOD.check(name, v, "s") for name, v in (("sample_dt", sample_dt),
                                                                           ("step_dt", step_dt)))
        self._n_sub, _, _, self.sample_dt, self.step_dt = check_run_settings(
            CAPACITY * sample_dt, sample_dt, step_dt, integrator, "compiled")
        self.integrator = integrator
        self.p, self.terrain = p, terrain
        self.contact_params = contact or ContactParams()
        self._learned = _check_dynamics(dynamics, "compiled", self.sample_dt, [p] if isinstance(p, Params) else [],
                                        self.contact_params if isinstance(self.contact_params, ContactParams) else None)
        self.limits = limits or FallLimits()
        checks: tuple[tuple[str, object, type], ...] = (
            ("p", p, Params), ("terrain", terrain, Terrain), ("contact", self.contact_params, ContactParams),
            ("limits", self.limits, FallLimits))
        for name, value, kind in checks:
            if not isinstance(value, kind):
                raise TypeError(f"{name} must be a bipedsym.{kind.__name__}, got {type(value).__name__}")
        check_step(self.contact_params, self.p, self.integrator, self.step_dt, self.sample_dt)
        self._cs = compiled_sample(self._n_sub, integrator, self.step_dt)
        self._held = np.zeros(N_COMMAND)  # the command hold_control copies, read by C through its address
        self._held_bytes = self._held.data.cast("B")
        self.reset(q0, qd0, contact0=contact0)

    def reset(self, q0: ArrayLike, qd0: ArrayLike, *, contact0: ArrayLike | None = None) -> None:
        """Start again from (q0, qd0) (7,) at t = 0, with `contact0` as in the constructor."""
        from bipedsym.sim.compiled import CompiledController

        q0, qd0 = real_array(q0, "q0", 7), real_array(qd0, "qd0", 7)
        if q0.shape != (7,) or qd0.shape != (7,):
            raise ValueError(f"q0 and qd0 must have shape (7,), got {q0.shape} and {qd0.shape}")
        r = _Run(self.p, self.terrain, _no_controller, q0.copy(), qd0.copy(), contact0, self.contact_params,
                 self.limits, CAPACITY)
        _check_start(r, "")
        dynamics = None if self._learned is None else self._learned.compiled_dynamics(self.sample_dt)
        r.dynamics = dynamics
        sampler = self._cs.rows(r.X, r.C, r.cmd, r.win, self.p.as_array(), r.cp, r.F, r.M, r.info,  # no command record
                                dynamics=dynamics)
        hold = CompiledController(self._cs.hold_address, self._held.ctypes.data, lambda: None, self._held)
        stop = r.stop
        self._loop = sampler.loop(hold, self.terrain.points, r.iL, r.iR, self.sample_dt, stop.min_height,
                                  stop.max_penetration, stop.max_tilt)
        self._run = r  # the loop keeps its sampler, and the sampler these rows
        self._rows = sampler.rows_state
        self._k0 = 0  # the sample row 0 holds the state after (time k sample_dt, as in simulate)
        self.outcome = Outcome("ok", "not stepped yet")
        self.out_of_domain = False

    @property
    def done(self) -> bool:
        """Whether the run has ended (fallen or diverged: `outcome` says how); `reset` starts again."""
        return self.outcome != "ok"

    @property
    def t(self) -> float:
        """Time of the current state, s."""
        return (self._k0 + self._rows.k) * self.sample_dt

    @property
    def q(self) -> np.ndarray:
        """The current coordinates (7,) (a copy)."""
        return self._run.X[self._rows.k, Q].copy()

    @property
    def qd(self) -> np.ndarray:
        """The current rates (7,) (a copy)."""
        return self._run.X[self._rows.k, QD].copy()

    @property
    def contact(self) -> np.ndarray:
        """The current contact state (6,) [touching_L, anchor_xL, anchor_yL, touching_R, ...] (a copy):
        what `simulate(..., contact0=)` continues from."""
        return self._run.C[self._rows.k].copy()

    @property
    def touching(self) -> np.ndarray:
        """Whether each tip (L, R) touches the ground now, (2,) bool."""
        return self._run.C[self._rows.k, list(TOUCHING)] > 0.5

    @property
    def forces(self) -> np.ndarray:
        """The last sample's mean tip forces (4,) [F_Lx, F_Ly, F_Rx, F_Ry], N (zeros before the first)."""
        k = self._rows.k
        return self._run.F[k - 1].copy() if k else np.zeros(4)

    @property
    def moments(self) -> np.ndarray:
        """The last sample's mean joint moments (4,), N m (zeros before the first)."""
        k = self._rows.k
        return self._run.M[k - 1].copy() if k else np.zeros(4)

    def step(self, command: ArrayLike | JointCommand, n: int = 1) -> int:
        """Advance by `n` samples holding `command`: 4 joint moments, N m (held over each sample,
        `simulate`'s controller return), or a `bipedsym.JointCommand` (a PD law evaluated at every
        integration step). Returns the samples taken: `n`, or fewer when the run ends (`done`,
        `outcome`). Refused: a command `simulate` would refuse, n not a positive integer, a run that
        has ended (RuntimeError: `reset` first)."""
        n = self._begin(command, n)
        taken = 0
        while n and not self.done:
            k_end = self._piece_end(n)
            k = self._rows.k
            taken += self._after(self._loop.run(k_end), k)
            n -= k_end - k
        self._settle()
        return taken

    def _begin(self, command, n) -> int:
        """Check a step's n and the run, and hold `command`; returns n as an int."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n == {n!r}, must be an integer >= 1")
        if self.done:
            raise RuntimeError(f"the run has ended ({self.outcome}: {self.outcome.message}): reset() first")
        write_command(command, self.t, self._held_bytes)
        return int(n)

    def _piece_end(self, n: int) -> int:
        """The row the loop may run to for the next (at most n) samples, the rows wrapped if full."""
        if self._rows.k == CAPACITY:
            self._wrap()
        return self._rows.k + min(n, CAPACITY - self._rows.k)

    def _after(self, code: int, k: int) -> int:
        """The samples a piece from row k took, the run's end recorded when its LOOP_ code says so."""
        taken = self._rows.k - k
        if code:
            r = self._run
            _loop_ended(r, self._loop, code, self.sample_dt, self._k0 * self.sample_dt)
            self.outcome = r.outcome
            from bipedsym.sim.compiled import LOOP_OUT_OF_DOMAIN

            self.out_of_domain = code == LOOP_OUT_OF_DOMAIN
            if r.k < self._rows.k:  # a diverged sample is not kept: the state stays at the last good one
                self._rows.k = r.k
                taken -= 1
        return taken

    def _settle(self) -> None:
        if not self.done:
            self.outcome = Outcome("ok", f"simulated {self.t:g} s")

    def _wrap(self) -> None:
        """Move the current state to row 0 (the rows are full)."""
        r, k = self._run, self._rows.k
        r.X[0], r.C[0] = r.X[k], r.C[k]
        self._rows.k = 0
        self._k0 += k


def step_simulators(sims: Sequence[Simulator], commands: Sequence, n: int = 1, threads: int | None = None) -> list[int]:
    """Advance many `Simulator`s by `n` samples each, commands[i] held for sims[i], side by side in
    one C call per piece (OpenMP threads, `threads` at most; default every CPU): each robot the same
    bits as its own `Simulator.step`. Returns the samples each took. Refused as `step` refuses (a
    run that has ended included), and two entries that are one simulator."""
    from bipedsym.sim.compiled import LoopBatch

    if len({id(s) for s in sims}) < len(sims):
        raise ValueError("step_simulators: a simulator is given twice; each robot needs its own")
    if len(commands) != len(sims):
        raise ValueError(f"step_simulators: {len(commands)} commands for {len(sims)} simulators")
    remaining = [s._begin(c, n) for s, c in zip(sims, commands, strict=True)]
    taken = [0] * len(sims)
    batch = LoopBatch([s._loop for s in sims], threads)
    live = [i for i, s in enumerate(sims) if remaining[i]]
    while live:
        ends = [sims[i]._piece_end(remaining[i]) for i in live]
        starts = [sims[i]._rows.k for i in live]
        codes = batch.run(ends, live)
        for i, end, start, code in zip(live, ends, starts, codes, strict=True):
            taken[i] += sims[i]._after(code, start)
            remaining[i] -= end - start
        live = [i for i in live if remaining[i] and not sims[i].done]
    for s in sims:
        s._settle()
    return taken
