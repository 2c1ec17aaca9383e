"""A causal state model as a simulator's dynamics: the walking controller in closed loop on it.

`StateModelDynamics(model)` stands in for the physics sample in `bipedsym.simulate`'s loop, as the
neural simulator does (`dynamics=`): the same controllers (the compiled `WalkingController` reads
the model's own state at every sample), the same stop checks (`FallLimits`: a fall; a non-finite
state or a tip too deep: diverged), the same `Trajectory`::

    from bipedsym.learn.state_model import StateModel
    from bipedsym.learn.state_model_loop import StateModelDynamics

    model = StateModel.load("results/state_model_causal")
    walk = bs.simulate(p, terrain, WalkingController(p, terrain), q0, qd0, 60.0,
                       dynamics=StateModelDynamics(model))

A sample k, from the state x[k-1] and contact state c[k-1] at its start and the controller's
command u[k] (`bipedsym.learn.state_model.VARIANTS["causal"]`'s inputs):

1. the model's inputs (`StepModel.inputs_of`): the angles and q' at k-1, q' at k-2, M and F at
   k-1, the tips at k-1 (the terrain under them: the loop's windows), u[k];
2. the next state x[k] by the fused networks (`StepModel.step`), refused when it is physically
   impossible (`implausible`: the torso centre flown above the legs' reach, a hip or knee bent
   through the link beside it; the issue #22 walks passed through torsos 1.5-1.8 m up and knees at
   3-10 rad): the sample is not taken and the run ends as "diverged", naming what was wrong;
3. what the model needs of sample k for sample k + 1, computed by the laws a simulator has, on
   the model's own states, never from a physics walk: the contact state c[k] by the ground law's
   rules (`bipedsym.sim.vector_field.contact_update`: touching iff penetrating, the anchor set on
   touch-down and moved while sliding); the interval's mean tip forces F[k], the trapezoid of the
   ground law's force (`bipedsym.sim.ground.tip_force`) at (x[k-1], c[k-1]) and at (x[k], c[k]);
   the mean joint moments M[k], the trapezoid of u[k]'s PD law
   (`bipedsym.sim.vector_field.joint_moments`) at x[k-1] and x[k]. The info row: the penetration
   at the sample's end (the physics reports the deepest over its substeps), sliding, the tips' x.

No recorded history: the first sample's q'[k-2] is the start's own q' (at rest: zero, as
`start_state` gives it), its M[k-1] the first command's PD moment at the start state (what holds
the robot still there) and its F[k-1] the ground law's force at the start state with its initial
contact (zero for `start_state`'s tips, 1 mm above the ground).

Why no domain check like the neural simulator's (each input within its training range, widened):
the committed causal model was trained on the walk's 20-60 s, and the standing start lies outside
that range (its torso lean alpha 0.05 rad against 0.108-0.180 rad in training, from 0.063 rad
widened; its right hip -0.30 rad against 0.285-0.844 rad, from -0.037 widened), so such a check
would refuse every walk at its first sample.

Cost: every sample is a Python callback from the compiled loop (NumPy feature building, the fused
networks, the ground and PD laws on scalars): ~4 ms a sample on a loaded 2-core machine, some 100x
the compiled physics sample; fine for a baseline that falls within a few dozen samples (issue #22),
minutes for a walk of 60 s.
"""

from __future__ import annotations

import ctypes
import math
from types import SimpleNamespace

import numpy as np

from bipedsym import _io
from bipedsym.model import backends
from bipedsym.model.ops import NumpyOps
from bipedsym.model.params import Params
from bipedsym.sim.compiled import SIZES_IN, SIZES_OUT
from bipedsym.sim.ground import surface_height, tip_force
from bipedsym.sim.vector_field import (
    ANCHOR,
    N_COMMAND,
    N_FORCES,
    QD,
    TOUCHING,
    WINDOWS,
    Q,
    contact_update,
    joint_moments,
)

#: The loop's dynamics_fn (bipedsym/csrc/sample_loop.h) as a ctypes callback type: self, x, contact,
#: command, windows, p, cp -> x_next, contact_next, F, M, info; returns 0, 1 (failed), 2 (refused).
_DOUBLES = ctypes.POINTER(ctypes.c_double)
DYNAMICS_FN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, *([_DOUBLES] * 11))
#: A state is implausible (`implausible`) with the torso centre higher above the ground than
#: PLAUSIBLE_REACH times the legs' full reach l1 + l2 + r0 (a jump of 10 % of it, ~13 cm, which the
#: walking gait never makes), or with a joint bent by more than JOINT_LIMIT rad (through its link).
PLAUSIBLE_REACH, JOINT_LIMIT = 1.1, math.pi
_KINEMATICS = SimpleNamespace(foot_positions=backends.numpy_function("foot_positions"),
                              foot_velocities=backends.numpy_function("foot_velocities"))
#: The callback's arrays' lengths, in its arguments' order (the physics sample's inputs, then outputs).
_SIZES = (*SIZES_IN, *SIZES_OUT)


def ground_forces(x: np.ndarray, contact: np.ndarray, windows: np.ndarray, p: np.ndarray, cp) -> np.ndarray:
    """The ground law's tip forces (4,) [F_Lx, F_Ly, F_Rx, F_Ry], N, on the state x (14,) with the
    contact state `contact` (6,), the terrain windows (32,), p (13,) and the ground's constants cp
    (6,) (`bipedsym.sim.ground.tip_force`, Eqs. 5-8)."""
    q, qd = x[Q], x[QD]
    tips, vel = _KINEMATICS.foot_positions(q, p), _KINEMATICS.foot_velocities(q, qd, p)
    F = np.empty(N_FORCES)
    for side in (0, 1):
        a = ANCHOR[side]
        F[2 * side], F[2 * side + 1], *_ = tip_force(
            NumpyOps, cp, windows[WINDOWS[side]], (tips[2 * side], tips[2 * side + 1]),
            (vel[2 * side], vel[2 * side + 1]), contact[TOUCHING[side]], (contact[a.start], contact[a.start + 1]))
    return F


def implausible(x: np.ndarray, ground: np.ndarray, p: np.ndarray) -> str:
    """Why the state x (14,) is physically impossible for the robot p (13,) on the ground `ground`
    (its points (m, 2), m, at least those under the torso), or "" when it is not: the torso centre
    above the ground beneath it by more than PLAUSIBLE_REACH (l1 + l2 + r0); a hip (beta, relative
    to the torso) or knee (gamma, relative to the thigh) beyond +-JOINT_LIMIT rad; a non-finite
    state is the loop's own stop (diverged)."""
    robot = dict(zip(Params.names(), p.tolist(), strict=True))
    reach = PLAUSIBLE_REACH * (robot["l1"] + robot["l2"] + robot["r0"])
    height = x[1] - surface_height(ground, x[0])
    if height > reach:
        return (f"the torso centre {height:.3g} m above the ground, higher than {PLAUSIBLE_REACH:g} times the legs' "
                f"reach l1 + l2 + r0 ({reach:.3g} m): an implausible state")
    for name, j in (("beta_L", 3), ("beta_R", 4), ("gamma_L", 5), ("gamma_R", 6)):
        if abs(x[j]) > JOINT_LIMIT:
            return (f"{name} == {x[j]:.3g} rad, bent through its link (|{name}| > {JOINT_LIMIT:.4g} rad): an "
                    "implausible state")
    return ""


class StateModelDynamics:
    """A fitted causal state model (`bipedsym.learn.state_model.StepModel` whose inputs are all known
    before the sample, such as ``StateModel.load("results/state_model_causal")``) as ``dynamics=`` of
    `bipedsym.simulate`, `simulate_batch` and `Simulator` (the module docstring says what a sample
    computes). `name` is what a trajectory's ``settings["dynamics"]`` calls it.

    Refused (ValueError naming the value): anything but a fitted state model, a model with an input
    of the predicted interval itself (the in-interval variant's M[k], F[k]: a simulator cannot
    know them before the sample), a model without the command or the tips among its inputs. A run
    on a body other than the model's (``model.robot_``) is refused by `simulate` (`trained_on`).
    """

    def __init__(self, model, *, name: str = "causal_state_model"):
        from bipedsym.learn.state_model import StepModel

        if not isinstance(model, StepModel) or not model.__sklearn_is_fitted__():
            raise ValueError(f"model == {model!r:.120}, must be a fitted state model (StateModel.load(folder), e.g. "
                             "results/state_model_causal)")
        later = [i.label for i in model.inputs if not i.causal]
        if later:
            raise ValueError(f"model == {model!r:.80} takes inputs of the predicted interval itself ({', '.join(later)}"
                             f"), which no simulator knows before the sample: only a causal model (variant 'causal', "
                             f"results/state_model_causal) runs in closed loop")
        if not (model.needs_command and model.needs_terrain):
            raise ValueError(f"model == {model!r:.80} must take the controller's command and the tips' heights among "
                             "its inputs (the causal variant does)")
        if not isinstance(name, str) or not name:
            raise ValueError(f"name == {name!r}, must be a non-empty string")
        self.model, self.name, self.sample_dt = model, name, float(model.dt_)

    def compiled_dynamics(self, sample_dt: float):
        """A fresh step (its own history, started at the first sample: the module docstring) as the
        loop's `bipedsym.sim.compiled.CompiledDynamics`, a ctypes callback into `_Sample`."""
        from bipedsym.sim.compiled import CompiledDynamics

        if abs(sample_dt - self.sample_dt) > 1e-12 * self.sample_dt:
            raise ValueError(f"sample_dt == {sample_dt} s, but this state model steps {self.sample_dt} s samples")
        step = _Sample(self)
        step.callback = DYNAMICS_FN(step)  # alive as long as the step: C holds its address
        address = ctypes.cast(step.callback, ctypes.c_void_p).value
        assert address is not None
        # keep: the step, whose `error` the loop chains a failed run's RuntimeError from (sim/run.py)
        return CompiledDynamics(address, 0, keep=step, refusal=step.refusal)

    def trained_on(self) -> dict:
        """The body the model learned ({"params": ...} as `Params.as_dict` names it): `simulate`
        refuses a run on another (its tips' inputs and its dynamics are that body's)."""
        return {"params": dict(zip(Params.names(), np.asarray(self.model.robot_, dtype=float).tolist(), strict=True))}

    def describe(self) -> dict:
        """What a trajectory's settings record of the dynamics: the name, the model's variant, its
        sample period and the SHA-256 of its networks' weights (each network's theta, in order)."""
        digest = _io.sha256(b"".join(np.ascontiguousarray(net["theta"], dtype=float).tobytes()
                                     for net in getattr(self.model, "nets_", ())))
        return {"name": self.name, "variant": getattr(self.model, "variant", None), "sample_dt": self.sample_dt,
                "weights_sha256": digest}


class _Sample:
    """One run's step: the callback the compiled loop calls once per sample, and the history the
    model's lagged inputs need (q' at the previous sample's start, its M and F). An exception inside
    the step cannot unwind through C: it is kept as `error`, the sample reports a failure (1), and
    the run raises a RuntimeError naming it (`refusal`), chained from it."""

    def __init__(self, dyn: StateModelDynamics):
        self.dyn, self.model = dyn, dyn.model
        self.S = np.zeros((3, 22 + N_COMMAND))  # stacked rows k-2, k-1, k (`features.stacked`'s layout)
        self.history: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # q'[k-2], M[k-1], F[k-1]
        self.why = ""
        self.error: BaseException | None = None
        self.callback: object = None  # the ctypes callback into this step (`compiled_dynamics`)

    def refusal(self) -> str:
        return self.why or (f"the state model's step failed ({type(self.error).__name__}: {self.error})"
                            if self.error is not None else "")

    def __call__(self, _self, *pointers) -> int:
        try:
            return self._sample(*(np.ctypeslib.as_array(ptr, shape=(n,)) for ptr, n in zip(pointers, _SIZES,
                                                                                          strict=True)))
        except Exception as exc:  # noqa: BLE001 - C cannot unwind: the loop ends, `refusal` names it
            self.error = exc
            return 1

    def _sample(self, x, contact, command, windows, p, cp, x_next, contact_next, F, M, info) -> int:
        model, S, cpl = self.model, self.S, cp.tolist()
        x = x.copy()
        if self.history is None:  # the first sample: no recorded history (the module docstring)
            self.history = (x[QD].copy(), joint_moments(NumpyOps, command, x[Q], x[QD]),
                            ground_forces(x, contact, windows, p, cpl))
        qd_before, M_before, F_before = self.history
        S[0, 7:14] = qd_before
        S[1, :14], S[1, 14:18], S[1, 18:22] = x, M_before, F_before
        S[2, 22:] = command
        ground = np.unique(windows.reshape(-1, 2), axis=0)  # both tips' windows: terrain points, x increasing
        q1, qd1 = model.step(model.inputs_of(S, [2], ground), x[None, Q], x[None, QD])
        x_new = np.concatenate([q1[0], qd1[0]])
        if np.isfinite(x_new).all():  # (a non-finite state is the loop's own stop: diverged)
            self.why = implausible(x_new, ground, p)
            if self.why:
                return 2
        c_new, step_info = contact_update(NumpyOps, _KINEMATICS, x_new, contact, windows, p, cpl)
        F_mean = (ground_forces(x, contact, windows, p, cpl) + ground_forces(x_new, c_new, windows, p, cpl)) / 2
        M_mean = (joint_moments(NumpyOps, command, x[Q], x[QD]) + joint_moments(NumpyOps, command, x_new[Q],
                                                                               x_new[QD])) / 2
        tips = _KINEMATICS.foot_positions(x_new[Q], p)
        x_next[:], contact_next[:], F[:], M[:] = x_new, c_new, F_mean, M_mean
        info[:] = [*np.asarray(step_info).tolist(), tips[0], tips[2]]
        self.history = (x[QD].copy(), M_mean, F_mean)
        return 0
