"""The inputs of the learned state models, built from a data set's arrays: the stacked rows (`stacked`),
the leg tips' heights above the terrain and vertical velocities (`tip_signals`), the terrain's points,
the robot's parameter vector, and the names of the input groups. Shared by the state models
(`bipedsym.learn.state_model`), the rollout model and the physics baselines."""

from __future__ import annotations

import functools
from collections.abc import Mapping

import numpy as np

from bipedsym.learn.evaluation import DATA_SHAPES, has_array
from bipedsym.sim.vector_field import N_COMMAND

#: The signals of the stacked rows (`stacked`), in column order, and the first column of each;
#: WIDTH the columns without the command (with it, N_COMMAND more).
SIGNAL_ORDER = ("q", "qd", "M", "F")
COLUMN = {"q": 0, "qd": 7, "M": 14, "F": 18, "command": 22}
WIDTH = COLUMN["command"]


def tip_signals(q: np.ndarray, qd: np.ndarray, J: np.ndarray, robot: np.ndarray, ground: np.ndarray, *,
                gradient: bool = False):
    """The leg tips' [h_L, h_R, yd_L, yd_R], (n, 4): heights above the ground beneath them, m (the
    tip's y less the terrain's height at its x), and vertical velocities, m/s (rows y_L, y_R of
    J q'), of the states q, qd (n, 7), J (n, 4, 7) the tips' Jacobian at q, `robot` (13,) the
    parameters (`bipedsym.model.params.Params.as_array`), `ground` the terrain's points (m, 2)
    (`terrain_points`). The compiled rollout computes the same (`bipedsym.learn.rollout_kernel`).

    With `gradient`, also their derivatives by (q, q'), (n, 4, 14): the heights' by q exactly,
    J_y - slope J_x (the ground's slope under the tip; within a segment), the velocities' by q'
    exactly, J_y, and the velocities' by q, the term dJ/dq q', left out (zero); what the rollout
    model's training back-propagates through."""
    from bipedsym.model import backends
    from bipedsym.sim.ground import surface_height_and_slope

    P = backends.numpy_function("foot_positions")(q, robot)  # (n, 4): x_L, y_L, x_R, y_R
    height, slope = surface_height_and_slope(ground, P[:, [0, 2]], slope=gradient)  # (n, 2) each
    out = np.empty((len(q), 4))
    out[:, :2] = P[:, [1, 3]] - height
    out[:, 2:] = np.einsum("nij,nj->ni", J[:, [1, 3], :], qd)
    if not gradient:
        return out
    G = np.zeros((len(q), 4, 14))
    G[:, :2, :7] = J[:, [1, 3], :] - slope[:, :, None] * J[:, [0, 2], :]
    G[:, 2:, 7:] = J[:, [1, 3], :]
    return out, G


def raw_terrain(data):
    """A data set's terrain as stored, unchecked: ``data["terrain"]`` or ``data.terrain``, else None."""
    if hasattr(data, "keys") and "terrain" in data.keys():
        return data["terrain"]
    return getattr(data, "terrain", None)


def terrain_points(data, who: str = "this model") -> np.ndarray:
    """The terrain's points (m, 2), m, of a data set: ``data["terrain"]`` or ``data.terrain``
    (points, or a `bipedsym.sim.ground.Terrain`), as the polyline `bipedsym.sim.ground.Terrain`
    makes of them (validated: finite, x strictly increasing). Raises ValueError when absent."""
    from bipedsym.sim.ground import Terrain

    raw = raw_terrain(data)
    if raw is None:
        have = sorted(data.keys()) if hasattr(data, "keys") else type(data).__name__
        raise ValueError(f"data has no terrain (has {have}): {who} takes the leg tips' heights above the ground "
                         f"as inputs, so it needs the ground's points, data['terrain'] (m, 2), as a walking data "
                         f"set stores them (np.load('data/walk.npz')); for a simulated run pass "
                         f"dict(t=run.t, q=run.q, qd=run.qd, M=run.M, F=run.F, terrain=terrain.points)")
    if isinstance(raw, Terrain):
        return raw.points
    try:
        return Terrain(raw).points
    except ValueError as exc:
        raise ValueError(f"data['terrain']: {exc}") from None


def stacked(arrays: Mapping[str, np.ndarray], rows: slice = slice(None)) -> np.ndarray:
    """[q, qd, M, F] side by side, (N, 22), and the command after them where `arrays` has it
    (N, 22 + N_COMMAND); `rows` of each."""
    return np.concatenate([arrays[s][rows] for s in (*SIGNAL_ORDER, "command") if s in arrays], axis=1)


def require_command(data, who: str = "this model") -> None:
    """Raise ValueError, naming where it comes from, when a data set lacks its commands (N, 20),
    ``data["command"]`` (`bipedsym.sim.run.Trajectory.command`); `walk_arrays` checks them."""
    if not has_array(data, "command"):
        have = sorted(data.keys()) if hasattr(data, "keys") else \
            sorted(a for a in (*DATA_SHAPES, "terrain") if has_array(data, a))
        raise ValueError(f"data has no command (has arrays {have}): {who} takes the controller's command of each "
                         f"sample as inputs, data['command'] (N, {N_COMMAND}), as `bipedsym dataset` records it (a "
                         f"data set written before data sets recorded it lacks it: re-make it, `make dataset` for "
                         f"data/walk.npz); for a simulated run pass dict(..., command=run.command)")


def robot_vector(data, params=None) -> np.ndarray:
    """The robot's parameter vector (13,): `params`, else the data's recorded one, else `Params()`."""
    from bipedsym.model.params import Params

    if params is None:
        meta = getattr(data, "meta", None)
        if meta is None and hasattr(data, "keys") and "meta" in data.keys():
            meta = data["meta"]
        recorded = meta.get("params") if isinstance(meta, Mapping) else None
        params = Params(**recorded) if recorded else Params()
    return params.as_array() if isinstance(params, Params) else np.asarray(params, dtype=float)


def recorded_robot(recorded: Mapping) -> np.ndarray:
    """`Params(**recorded).as_array()`, remembered for the last few records (a rollout checks the
    data's robot on every call, and building `Params` validates every field: ~0.2 ms)."""
    try:
        key = tuple(sorted((str(k), float(v)) for k, v in recorded.items()))
    except (TypeError, ValueError):
        key = None
    if key is None:
        return robot_vector(None, _params(recorded))
    return _robot_of(key).copy()


@functools.lru_cache(maxsize=8)
def _robot_of(key: tuple) -> np.ndarray:
    return robot_vector(None, _params(dict(key)))


def _params(recorded: Mapping):
    from bipedsym.model.params import Params

    return Params(**recorded)


def foot_jacobians(q: np.ndarray, robot: np.ndarray) -> np.ndarray:
    from bipedsym.model import backends

    return backends.numpy_function("foot_jacobian")(q, robot)


def group_name(signal: str, lag: int) -> str:
    return f"{signal}_k" if lag == 0 else f"{signal}_km{lag}"
