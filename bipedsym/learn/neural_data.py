"""Training rows for the neural simulator (`bipedsym.learn.neural_sim`): what a sample starts from
(state, contact state, command, terrain windows) and what the physics makes of it (the next state,
the sample's mean tip forces).

Rows come from physics walks (`walk_rows`), with the controller's commands perturbed
(`PerturbedController`) so that the corrections a controller makes are in the data, and from the
model's own closed-loop visits, relabelled by one physics sample each (`physics_labels`: data
aggregation, DAgger).
"""

from __future__ import annotations

import math

import numpy as np

from bipedsym.model import backends
from bipedsym.model.params import Params
from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import WINDOW, ContactParams, Terrain
from bipedsym.sim.run import SAMPLE_DT, STEP_DT, Trajectory, initial_contact
from bipedsym.sim.vector_field import ANCHOR, N_CONTACT, N_STATE, TOUCHING, Q

#: The fields of a set of rows: n rows each of x (14,), contact (6,), command (20,), windows (32,)
#: (what sample k starts from) and x_next (14,), F (4,) (what the physics makes of it).
ROW_FIELDS = ("x", "contact", "command", "windows", "x_next", "F")


class PerturbedController:
    """A controller's commands with noise added, for training data that holds corrections: per joint
    an Ornstein-Uhlenbeck offset on the target (`target_sd` rad) and on the feedforward (`feedforward_sd`
    N m), with time constant `tau` s, and kp, kd scaled once by log-normal factors (`gain_sd`). `rng`
    a NumPy Generator; `sample_dt` s the sample period it is called at."""

    def __init__(self, inner, rng: np.random.Generator, sample_dt: float, *, target_sd: float = 0.02,
                 feedforward_sd: float = 3.0, tau: float = 0.1, gain_sd: float = 0.1):
        self.inner, self.rng = inner, rng
        self._a = sample_dt / tau
        self._sd = np.array([target_sd, feedforward_sd]) * math.sqrt(2 * self._a)
        self._offsets = np.zeros((2, 4))
        self._kp, self._kd = np.exp(gain_sd * rng.standard_normal((2, 4)))

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> JointCommand:
        c = self.inner(t, q, qd)
        self._offsets += -self._a * self._offsets + self._sd[:, None] * self.rng.standard_normal((2, 4))
        target, ff = np.broadcast_to(c.target, 4), np.broadcast_to(c.feedforward, 4)
        return JointCommand((target + self._offsets[0]).tolist(), (np.broadcast_to(c.kp, 4) * self._kp).tolist(),
                            (np.broadcast_to(c.kd, 4) * self._kd).tolist(), (ff + self._offsets[1]).tolist(), c.limit)


def terrain_windows(terrain: Terrain, x: np.ndarray, p: Params) -> np.ndarray:
    """The terrain windows (n, 32) a sample from each state of x (n, 14) runs on: per tip the WINDOW
    points from `Terrain.window_start` of its abscissa (as the simulator hands them over)."""
    tips = backends.numpy_function("foot_positions")(x[:, Q], p.as_array())
    flat, idx = terrain.points.ravel(), np.arange(2 * WINDOW)
    starts = [terrain.window_starts(tips[:, i]) for i in (0, 2)]
    return np.concatenate([flat[2 * s[:, None] + idx] for s in starts], axis=1)


def walk_rows(trajectory: Trajectory, terrain: Terrain, p: Params, cp: ContactParams) -> dict[str, np.ndarray]:
    """A simulated run's rows (`ROW_FIELDS`): its samples' starting states, contact states (rebuilt
    from the recorded touching flags and anchors; the first from the start), commands and windows,
    and what followed each."""
    tr = trajectory
    if tr.q0 is None or tr.qd0 is None or tr.anchor is None or tr.command is None:
        raise ValueError("walk_rows needs a trajectory from simulate (its q0, qd0, anchor and command)")
    X = np.empty((len(tr.t) + 1, N_STATE))
    X[0] = np.concatenate([tr.q0, tr.qd0])
    X[1:] = np.concatenate([tr.q, tr.qd], axis=1)
    C = np.empty((len(tr.t) + 1, N_CONTACT))
    C[0] = initial_contact(p, terrain, tr.q0, tr.qd0, cp)
    for side in (0, 1):
        C[1:, TOUCHING[side]] = tr.contact[:, side]
        C[1:, ANCHOR[side]] = tr.anchor[:, side]
    n = len(tr.t)
    return {"x": X[:n], "contact": C[:n], "command": tr.command, "windows": terrain_windows(terrain, X[:n], p),
            "x_next": X[1:], "F": tr.F}


def physics_labels(rows: dict[str, np.ndarray], p: Params, cp: ContactParams, *, threads: int | None = None
                   ) -> dict[str, np.ndarray]:
    """`rows` with x_next and F replaced by one physics sample from each row's start (x, contact,
    command, windows): the labels of states the model visited itself."""
    from bipedsym.sim.compiled import CompiledSample

    n = len(rows["x"])
    out = dict(rows)
    if n == 0:
        return out
    cs = CompiledSample(round(SAMPLE_DT / STEP_DT), "rk4", STEP_DT, max(n, 2), threads)  # simulate's defaults
    for name in ("x", "contact", "command", "windows"):
        cs.inputs[name][:n] = rows[name]
    cs.inputs["p"][:] = p.as_array()
    cs.inputs["cp"][:] = cp.as_array()
    cs.run()
    out["x_next"], out["F"] = cs.outputs["x_next"][:n].copy(), cs.outputs["F_mean"][:n].copy()
    return out


def perturbed_states(rows: dict[str, np.ndarray], n: int, scale: float, rng: np.random.Generator
                     ) -> dict[str, np.ndarray]:
    """n of the rows (drawn without repeats; all of them if fewer) with their state perturbed:
    q' by normal deviates of `scale` times each rate's spread over the rows, q (but x0) by a
    twentieth of that; the labels (x_next, F) are stale, for `physics_labels` to replace."""
    idx = rng.choice(len(rows["x"]), min(n, len(rows["x"])), replace=False)
    out = {k: v[idx].copy() for k, v in rows.items()}
    spread = rows["x"].std(axis=0) * np.concatenate([np.full(N_STATE // 2, 0.05), np.ones(N_STATE // 2)])
    spread[0] = 0.0  # x0: the model is robot-centric, and the windows belong to the tips where they are
    out["x"] = out["x"] + scale * spread * rng.standard_normal(out["x"].shape)
    return out


def concatenated(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Sets of rows joined into one."""
    return {k: np.concatenate([part[k] for part in parts]) for k in ROW_FIELDS}
