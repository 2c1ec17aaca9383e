"""One evaluation for every model of the biped's coordinates: `evaluate`.

Every model `make train` reports (the paper's networks, the state models, the rollout model) is
judged the same way: its one-step predictions of q (N, 7), aligned with the data's rows, per
coordinate and per time window, by

    RMSE  = sqrt(mean((q_hat - q)**2))      units of the coordinate (m or rad)
    MAE   = mean(|q_hat - q|)
    ratio = RMSE_baseline / RMSE            how many times smaller the model's error is

against two baselines that use nothing but the coordinate's own past, so a model that only copies
its input scores 1:

    persistence             q_hat[k] = q[k-1]
    linear extrapolation    q_hat[k] = 2 q[k-1] - q[k-2]

All three are scored on the same rows: those in the window where the model gives a prediction
(finite) and both baselines exist (k >= 2).

Windows are in seconds of the data's own clock t, a row k counts when lo < t[k] <= hi (sample k is
the state at the end of its interval, t[k] = (k + 1) dt, `bipedsym.sim.run`). `WINDOWS`:

    paper     0-20 s    the paper's test window (the first 4000 samples)
    walking   3-20 s    the same without the start-up (the terrain is flat until 3 m)
    rough    20-60 s    the roughest part; on the training seed it is the training data, so report
                        it for unseen terrain seeds (`bipedsym dataset --seed 1`)

Inputs are labelled (`Input`): *causal* when known before sample k (anything at k-1 or earlier),
*in-interval* when it is a mean over the very interval being predicted (M[k], F[k] of the data
set): fine for replaying recorded data, not available to a simulator that has to choose M[k].

    >>> import numpy as np
    >>> t = np.arange(1, 11) * 0.5
    >>> q = np.tile(t[:, None] ** 2, (1, 7))
    >>> r = evaluate(q, q + 0.01, {"t": t, "q": q}, windows={"all": (0.0, 5.0)})
    >>> round(r["windows"]["all"]["coordinates"]["alpha"]["ratio"]["linear_extrapolation"], 6)
    50.0
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from bipedsym.model.equations import COORDINATES
from bipedsym.sim.vector_field import COMMAND_FIELDS, N_COMMAND

if TYPE_CHECKING:
    from bipedsym.pipeline.dataset import WalkData
    from bipedsym.sim.run import Trajectory

#: A walking data set as the learned models read it: ``np.load("data/walk.npz")`` or a dict (a mapping of
#: arrays by name), a `bipedsym.pipeline.dataset.WalkData`, or a `bipedsym.sim.run.Trajectory`. The state
#: models' fit, predict and score also take a `bipedsym.learn.state_model.WalkRows` view of one
#: (``WalkLike | WalkRows``, scikit-learn's samples), which lives beside them.
WalkLike: TypeAlias = "Mapping[str, ArrayLike] | WalkData | Trajectory"

#: Coordinates of q, in column order (as `bipedsym.learn.networks.COORDINATES`, which needs torch).
#: Joint moments M (N, 4), N m, and tip forces F (N, 4), N, in column order (`bipedsym.model.equations`).
MOMENTS = ("M_L1", "M_R1", "M_L2", "M_R2")
FORCES = ("F_Lx", "F_Ly", "F_Rx", "F_Ry")
#: Column names of each signal: those of a data set; "JtF", the tip forces as generalised forces
#: J(q[k-1])^T F[k-lag] on each coordinate (J the leg tips' Jacobian, `bipedsym.model.foot_jacobian`);
#: and "tip", each leg tip's height above the ground beneath it, h_L, h_R (m: the tip's y less the
#: terrain's height at its x), and its vertical velocity, yd_L, yd_R (m/s), from q and q' at k-lag and
#: the data's terrain (`bipedsym.model.foot_positions`, `bipedsym.sim.ground.Terrain.height`);
#: "command", the controller's command each sample ran under (``data["command"]``, (N, 20),
#: `bipedsym.sim.run.Trajectory.command`): per field of `bipedsym.sim.vector_field.COMMAND_FIELDS`
#: (target rad, kp N m/rad, kd N m s/rad, feedforward N m, limit N m) one column per joint, named as
#: the joint's moment (target_L1 ... limit_R2).
SIGNALS = {"q": COORDINATES, "qd": tuple(f"{c}_dot" for c in COORDINATES), "M": MOMENTS, "F": FORCES,
           "JtF": tuple(f"JtF_{c}" for c in COORDINATES), "tip": ("h_L", "h_R", "yd_L", "yd_R"),
           "command": tuple(f"{f}_{m[2:]}" for f in COMMAND_FIELDS for m in MOMENTS)}
#: Arrays of a walking data set and the trailing shape of each (t is (N,)).
DATA_SHAPES = {"t": (), "q": (7,), "qd": (7,), "M": (4,), "F": (4,), "contact": (2,)}
#: Arrays a data set may carry beside those, for the models that take them (`walk_arrays` checks
#: them when asked for).
OPTIONAL_SHAPES = {"command": (N_COMMAND,)}
#: Evaluation windows (lo, hi] in seconds.
WINDOWS = {"paper": (0.0, 20.0), "walking": (3.0, 20.0), "rough": (20.0, 60.0)}
_T_TOL = 1e-6  # s: t is (k + 1) dt in floating point


@dataclass(frozen=True)
class Input:
    """One input of a model: a column of a data set's signal at a lag.

    Parameters
    ----------
    signal : {"q", "qd", "M", "F", "JtF", "tip", "command"}
    column : str
        Column name (`SIGNALS`), e.g. "alpha" for q, "alpha_dot" for qd, "M_L1" for M, "JtF_alpha"
        for the generalised tip force on alpha, "h_L" for the left tip's height above the ground.
    lag : int >= 0
        Samples back from the predicted sample k: 0 is the interval mean M[k] or F[k] (in-interval),
        1 is k-1. For JtF the lag is that of F; J is always taken at q[k-1]. The tips' heights and
        velocities are functions of the state (and the terrain), so, like q, lag >= 1 (the state
        models take them at lag 1). The command of sample k (lag 0) is decided by the controller at
        the sample's start, from the state at k-1: causal, unlike M[k] and F[k].
    """

    signal: str
    column: str
    lag: int

    def __post_init__(self):
        if self.signal not in SIGNALS:
            raise ValueError(f"signal == {self.signal!r}, must be one of {sorted(SIGNALS)}")
        if self.column not in SIGNALS[self.signal]:
            raise ValueError(f"column == {self.column!r}, must be one of {list(SIGNALS[self.signal])} for "
                             f"signal {self.signal!r}")
        if isinstance(self.lag, bool) or int(self.lag) != self.lag or self.lag < 0:
            raise ValueError(f"lag == {self.lag!r}, must be an integer >= 0")
        if self.lag == 0 and self.signal in ("q", "qd", "tip"):
            raise ValueError(f"{self.signal}.{self.column} at lag 0 is the target itself; lag must be >= 1")

    @property
    def causal(self) -> bool:
        """Known before sample k (lag >= 1, or the command of sample k); False for the interval
        means M[k], F[k] and J^T F[k]."""
        return self.lag >= 1 or self.signal == "command"

    @property
    def index(self) -> int:
        """Column index in the signal's array."""
        return SIGNALS[self.signal].index(self.column)

    @property
    def label(self) -> str:
        """E.g. "alpha[k-1]", "M_L1[k]"."""
        return f"{self.column}[k]" if self.lag == 0 else f"{self.column}[k-{self.lag}]"

    def as_dict(self) -> dict:
        return {"signal": self.signal, "column": self.column, "lag": int(self.lag), "label": self.label,
                "causal": self.causal}

    @classmethod
    def from_dict(cls, d: Mapping) -> Input:
        return cls(str(d["signal"]), str(d["column"]), int(d["lag"]))


def describe_inputs(inputs: Sequence[Input]) -> dict:
    """JSON-ready labels of a model's inputs: each one's label and causality, and the model's
    ("causal" only when every input is)."""
    inputs = list(inputs)
    return {"inputs": [i.as_dict() for i in inputs],
            "causal": all(i.causal for i in inputs),
            "in_interval": [i.label for i in inputs if not i.causal]}


def check_span(n: int, start, steps, *, first: int = 0, why: str = "") -> None:
    """Refuse a rollout span that a data set of `n` samples cannot hold: `start` an integer in
    [first, n - 2] (`first`: the earliest start a model's lags allow, `why` says so), `steps` an
    integer in [1, n - 1 - start]. Raises ValueError naming the value and the allowed range."""
    for name, v in (("start", start), ("steps", steps)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"{name} == {v!r}, must be an integer")
    if not first <= start <= n - 2:
        raise ValueError(f"start == {start}, must be in [{first}, {n - 2}] for data of {n} samples{why}")
    if not 1 <= steps <= n - 1 - start:
        raise ValueError(f"steps == {steps}, must be in [1, {n - 1 - start}] from start == {start} "
                         f"(the data ends at sample {n - 1})")


def check_spans(n: int, starts, steps, *, first: int = 0, why: str = "") -> list[int]:
    """`check_span` for each of many rollout starts (a sequence of integers; none is fine, `steps`
    still checked); returns them as a list of ints. Raises ValueError naming the value."""
    a = np.asarray(starts)
    if a.ndim > 1 or (a.size and a.dtype.kind not in "iu"):
        raise ValueError(f"starts must be a sequence of sample indices (integers), got {starts!r}")
    out = [int(v) for v in a.reshape(-1)]
    for start in out:
        check_span(n, start, steps, first=first, why=why)
    if not out and (isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1):
        raise ValueError(f"steps == {steps!r}, must be an integer >= 1")
    return out


def walk_arrays(data: WalkLike, keys: Sequence[str] = tuple(DATA_SHAPES), *,
                finite: bool = True) -> dict[str, np.ndarray]:
    """The arrays `keys` of a data set as float64 (contact as bool), shapes checked.

    Parameters
    ----------
    data : mapping or object
        Anything with the arrays as items (``np.load("data/walk.npz")``, a dict) or attributes
        (`bipedsym.pipeline.dataset.WalkData`, `bipedsym.sim.run.Trajectory`).
    keys : names from `DATA_SHAPES` and `OPTIONAL_SHAPES`
    finite : bool
        Refuse NaN and infinities.

    Raises
    ------
    ValueError naming the missing array, the expected and actual shape, or the first bad entry.
    """
    out, n = {}, None
    missing = [k for k in keys if not has_array(data, k)]
    if missing:
        have = sorted(data.keys()) if hasattr(data, "keys") else type(data).__name__
        raise ValueError(f"data lacks arrays {missing} (has {have}); a walking data set has "
                         f"{list(DATA_SHAPES)} (`bipedsym dataset --out PATH`)")
    shapes = {**DATA_SHAPES, **OPTIONAL_SHAPES}
    for k in keys:
        if k not in shapes:
            raise ValueError(f"unknown array {k!r}, must be one of {list(shapes)}")
        raw = data[k] if hasattr(data, "keys") else getattr(data, k)  # type: ignore[index]  # a mapping, by its keys
        try:
            a = np.asarray(raw, dtype=bool if k == "contact" else float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"data[{k!r}] must be an array of numbers, got {type(raw).__name__}") from exc
        want = shapes[k]
        if a.ndim != 1 + len(want) or a.shape[1:] != want:
            raise ValueError(f"data[{k!r}] must have shape (N{''.join(f', {w}' for w in want)}), got {a.shape}")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise ValueError(f"data[{k!r}] has {a.shape[0]} samples, data[{keys[0]!r}] has {n}")
        if finite and k != "contact" and not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0].tolist()
            raise ValueError(f"data[{k!r}] must be finite; non-finite entry at {bad} ({a[tuple(bad)]!r})")
        out[k] = a
    return out


def has_array(data, key: str) -> bool:
    """Whether a data set (a mapping, or an object with the arrays as attributes) holds `key`."""
    if hasattr(data, "keys"):
        return key in data.keys()
    return getattr(data, key, None) is not None  # a WalkData of a file without the array holds None


def persistence(q: np.ndarray) -> np.ndarray:
    """q_hat[k] = q[k-1], (N, ...) with NaN in row 0."""
    out = np.full(q.shape, np.nan)
    out[1:] = q[:-1]
    return out


def linear_extrapolation(q: np.ndarray) -> np.ndarray:
    """q_hat[k] = 2 q[k-1] - q[k-2], (N, ...) with NaN in rows 0 and 1."""
    out = np.full(q.shape, np.nan)
    out[2:] = 2.0 * q[1:-1] - q[:-2]
    return out


#: Baselines by name: functions of the actual values (N, 7) giving predictions aligned with them.
BASELINES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"persistence": persistence,
                                                            "linear_extrapolation": linear_extrapolation}


def window_rows(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Boolean mask of the rows with lo < t <= hi (s)."""
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"window ({lo!r}, {hi!r}) must be finite with lo < hi (s)")
    return (t > lo + _T_TOL) & (t <= hi + _T_TOL)


def _ratio(base: float, model: float) -> float:
    if model == 0.0:
        return math.inf if base > 0.0 else math.nan
    return base / model


def evaluate(actual, predicted, data, *, windows: Mapping[str, tuple[float, float]] = WINDOWS,
             baselines: Sequence[str] | Mapping[str, np.ndarray] = tuple(BASELINES), inputs=None,
             coordinates: Sequence[str] = COORDINATES) -> dict:
    """RMSE, MAE and the ratios to the baselines, per window and coordinate.

    Parameters
    ----------
    actual : array (N, C)
        Recorded values, aligned with data's rows (usually ``data["q"]``), m or rad.
    predicted : array (N, C)
        The model's one-step predictions of the same rows; NaN where the model gives none (its
        lags reach before the data). Infinite entries are refused.
    data : mapping or object with t (N,), s
        Only t is used (and "seed" of ``data.meta`` / ``data["meta"]``, recorded when present).
    windows : mapping name -> (lo, hi), s
        Rows with lo < t <= hi. A window with no usable row is reported with n == 0 and None values.
    baselines : names from `BASELINES`, or a mapping name -> array (N, C) of predictions
        The references of the ratios; computed from `actual`.
    inputs : sequence of `Input` or None
        The model's inputs, recorded with their causality (`describe_inputs`).
    coordinates : names of the C columns

    Returns
    -------
    dict with
        "windows": {name: {"t": [lo, hi], "n": rows scored, "coordinates": {coordinate: {
            "RMSE", "MAE", "baselines": {baseline: {"RMSE", "MAE"}},
            "ratio": {baseline: RMSE_baseline / RMSE}}}}}
        "baselines": the baseline names; "data_seed" (or None);
        "inputs", "causal", "in_interval" when `inputs` is given.
    """
    a = np.asarray(actual, dtype=float)
    p = np.asarray(predicted, dtype=float)
    coordinates = tuple(coordinates)
    if a.ndim != 2 or a.shape[1] != len(coordinates):
        raise ValueError(f"actual must have shape (N, {len(coordinates)}), got {a.shape}")
    if p.shape != a.shape:
        raise ValueError(f"predicted must have the shape of actual {a.shape}, got {p.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise ValueError(f"actual must be finite; non-finite entry at {bad}")
    if np.any(np.isinf(p)):
        bad = np.argwhere(np.isinf(p))[0].tolist()
        raise ValueError(f"predicted holds an infinite entry at {bad}: the model diverged (NaN marks rows "
                         f"without a prediction)")
    t = walk_arrays(data, ("t",))["t"]
    if t.shape[0] != a.shape[0]:
        raise ValueError(f"data['t'] has {t.shape[0]} samples, actual has {a.shape[0]}")
    if isinstance(baselines, Mapping):
        refs = {name: np.asarray(v, dtype=float) for name, v in baselines.items()}
        for name, v in refs.items():
            if v.shape != a.shape:
                raise ValueError(f"baseline {name!r} must have shape {a.shape}, got {v.shape}")
    else:
        unknown = [b for b in baselines if b not in BASELINES]
        if unknown:
            raise ValueError(f"baselines {unknown} unknown, must be among {list(BASELINES)} (or pass a mapping "
                             f"name -> predictions)")
        refs = {name: BASELINES[name](a) for name in baselines}
    usable = np.isfinite(p)
    for v in refs.values():
        usable &= np.isfinite(v)
    out = {"baselines": list(refs), "data_seed": _seed(data), "windows": {}}
    for wname, (lo, hi) in windows.items():
        rows = window_rows(t, float(lo), float(hi))
        coords: dict[str, dict[str, Any]] = {}
        n_min = None
        for j, c in enumerate(coordinates):
            r = rows & usable[:, j]
            n = int(r.sum())
            n_min = n if n_min is None else min(n_min, n)
            if n == 0:
                coords[c] = {"RMSE": None, "MAE": None, "n": 0, "baselines": {b: {"RMSE": None, "MAE": None}
                                                                             for b in refs},
                             "ratio": {b: None for b in refs}}
                continue
            e = p[r, j] - a[r, j]
            rmse, mae = float(np.sqrt(np.mean(e * e))), float(np.mean(np.abs(e)))
            base: dict[str, dict[str, float]] = {}
            for b, v in refs.items():
                eb = v[r, j] - a[r, j]
                base[b] = {"RMSE": float(np.sqrt(np.mean(eb * eb))), "MAE": float(np.mean(np.abs(eb)))}
            coords[c] = {"RMSE": rmse, "MAE": mae, "n": n, "baselines": base,
                         "ratio": {b: _ratio(base[b]["RMSE"], rmse) for b in refs}}
        out["windows"][wname] = {"t": [float(lo), float(hi)], "n": n_min or 0, "coordinates": coords}
    if inputs is not None:
        out.update(describe_inputs(inputs))
    return out


def _seed(data):
    meta = getattr(data, "meta", None)
    if meta is None and hasattr(data, "keys") and "meta" in data.keys():
        meta = data["meta"]
    if isinstance(meta, Mapping) and isinstance(meta.get("seed"), int):
        return meta["seed"]
    return None


def evaluate_model(model, data, **kwargs) -> dict:
    """`evaluate` of a model's one-step predictions ``model.predict(data)`` against ``data["q"]``,
    with the model's `inputs` recorded."""
    q = walk_arrays(data, ("q",))["q"]
    return evaluate(q, model.predict(data), data, inputs=getattr(model, "inputs", None), **kwargs)


def ratio_table(result: Mapping, window: str, baseline: str = "persistence",
                coordinates: Sequence[str] = COORDINATES[1:], title: str | None = None) -> str:
    """Markdown table of one window of an `evaluate` result: RMSE, MAE and the ratio to `baseline`
    for each coordinate (x0 left out by default: it only grows, its persistence error is the speed)."""
    w = result["windows"][window]

    def fmt(v, spec=".3g"):
        return "—" if v is None or not math.isfinite(v) else format(v, spec)

    lo, hi = w["t"]
    head = title or f"{window} window ({lo:g}-{hi:g} s)"
    lines = [f"{head}{' — causal inputs' if result.get('causal') else ''}", "",
             "| | " + " | ".join(coordinates) + " |", "|---|" + "---|" * len(coordinates)]
    cs = w["coordinates"]
    lines.append("| RMSE | " + " | ".join(fmt(cs[c]["RMSE"]) for c in coordinates) + " |")
    lines.append("| MAE | " + " | ".join(fmt(cs[c]["MAE"]) for c in coordinates) + " |")
    lines.append(f"| RMSE {baseline} | " + " | ".join(fmt(cs[c]["baselines"][baseline]["RMSE"]) for c in coordinates)
                 + " |")
    lines.append(f"| ratio to {baseline} | " + " | ".join(fmt(cs[c]["ratio"][baseline], ".1f") + "×"
                                                         for c in coordinates) + " |")
    return "\n".join(lines) + "\n"


def touchdowns(data, *, min_air_s: float = 0.15) -> np.ndarray:
    """Samples k (sorted) at which a leg tip touches down after at least `min_air_s` in the air.

    The contact flags ring at a touch-down (the tip bounces for a few samples, and once more after
    about 10-20 samples); a swing lasts 0.2-0.4 s at the data set's gait, so 0.15 s keeps one
    touch-down per step."""
    arrays = walk_arrays(data, ("t", "contact"))
    t, c = arrays["t"], arrays["contact"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    need = max(1, int(round(min_air_s / dt)))
    out = []
    for leg in range(c.shape[1]):
        on = c[:, leg]
        air = 0
        for k in range(len(on)):
            if on[k]:
                if air >= need and k > 0:
                    out.append(k)
                air = 0
            else:
                air += 1
    return np.array(sorted(out), dtype=int)


def evaluate_rollout(model, data, *, window: tuple[float, float] = WINDOWS["walking"], min_air_s: float = 0.15,
                     coordinates: Sequence[str] = COORDINATES) -> dict:
    """Rollouts of `model` from each touch-down to the next inside `window` (s), against the data.

    Each segment starts at the recorded state of touch-down sample k_i and runs
    ``model.rollout(data, k_i, k_{i+1} - k_i)``, fed its own state, driven by the recorded inputs.
    Per coordinate: RMSE and the largest error over all segments' samples, the coordinate's range
    (max - min of the recorded values in the window) and the RMSE as a percentage of that range.
    """
    arrays = walk_arrays(data, ("t", "q"))
    t, q = arrays["t"], arrays["q"]
    rows = window_rows(t, *window)
    td = [k for k in touchdowns(data, min_air_s=min_air_s) if rows[k]]
    lag = int(getattr(model, "max_lag", 1))
    segments = [(a, b) for a, b in zip(td[:-1], td[1:], strict=True) if a >= lag - 1 and rows[b]]
    if not segments:
        raise ValueError(f"no touch-down to touch-down segment inside the window {window} s")
    err = np.concatenate([model.rollout(data, a, b - a) - q[a + 1:b + 1] for a, b in segments])
    span = q[rows].max(axis=0) - q[rows].min(axis=0)
    out: dict[str, Any] = {"window": [float(window[0]), float(window[1])], "segments": len(segments),
           "samples": int(err.shape[0]), "mean_segment_s": float(err.shape[0] / len(segments) * (t[1] - t[0])),
           "coordinates": {}}
    for j, c in enumerate(coordinates):
        rmse = float(np.sqrt(np.mean(err[:, j] ** 2)))
        out["coordinates"][c] = {"RMSE": rmse, "max_error": float(np.max(np.abs(err[:, j]))), "range": float(span[j]),
                                 "RMSE_percent_of_range": 100.0 * rmse / span[j] if span[j] > 0 else None}
    if getattr(model, "inputs", None) is not None:
        out.update(describe_inputs(model.inputs))
    return out
