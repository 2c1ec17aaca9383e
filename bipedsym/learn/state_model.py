"""A state surrogate of the biped: per-coordinate networks for q and q', trained by our LM.

The paper's method, extended. The paper predicts each coordinate from the moments M[k] and its own
q[k-1] (`bipedsym.learn.networks`). Here every coordinate of the state (q, q') has its own
n-H-1 tanh network (`NARXNetwork`, trained by `lm_minimize` with the compiled normal equations),
all fed the same inputs: the body's shape and velocity at k-1 and the moments and tip forces, and
predicting the *increment* the kinematics leaves unexplained:

    q[k]  = q[k-1] + dt q'[k-1] + f_q(x[k])        f_q  ~ dt^2 q''/2  (N, 7)
    q'[k] = q'[k-1] + f_qd(x[k])                   f_qd ~ dt q''

So the networks only learn the accelerations (what the equations of motion say), not the
integration, and x0 and y0 stay out of the inputs: the model does not depend on where the robot is
(x0 grows without bound; y0 carries the terrain's height).

Two input sets (`VARIANTS`), labelled as `bipedsym.learn.evaluation.Input`:

``"in_interval"``
    alpha .. gamma_R and q' at k-1, M[k], M[k-1], the tip forces F[k], F[k-1] as generalised
    forces on the five angles, J(q[k-1])^T F (J the leg tips' Jacobian,
    `bipedsym.model.foot_jacobian`, from the robot's recorded geometry), and the tips (below) at
    k-1 (34 inputs). M[k] and F[k] are the means over the very interval being predicted
    (`bipedsym.sim.run`): fine for replaying recorded data, not available to a simulator that has
    to choose them.
``"causal"``
    everything known before sample k: alpha .. gamma_R and q' at k-1, q' at k-2, M and F at k-1,
    the tips at k-1, and the controller's command of sample k, which it decides at the sample's
    start from the state at k-1 (``data["command"]``, `bipedsym.sim.run.Trajectory.command`):
    each joint's PD target, kp and feedforward moment (`COMMAND_INPUTS`; 43 inputs).

The tips: each leg tip's height above the ground beneath it and its vertical velocity at k-1
(`bipedsym.learn.features.tip_signals`: the generated foot kinematics and the data's terrain,
``data["terrain"]``), what says whether and how hard a tip lands within the interval. The
in-interval set takes the tip forces as generalised forces J^T F (a touch-down's force acts on
the angles through the leg's geometry, a product a small tanh network approximates poorly); the
causal set keeps F, and takes the controller's command of sample k, which decides the moment the
PD law applies inside the interval.

The hidden size of every network is chosen by validation (15 % of the training rows held out,
at random as MATLAB's dividerand, `split="random"`; "last" holds out the final block) among
`hidden` (q networks, per coordinate; default `HIDDEN`) and `hidden_qd` (q' networks), with
`RESTARTS` initialisations where one is not enough. Training uses the rows whose target lies in
`train_window` (default 20-60 s: the paper's split, the first 20 s being its test window).
docs/state-models.md ("How the inputs and sizes were chosen") gives the measurements behind each
of these choices.

One API for every model of `make train`:

``predict(data) -> (N, 7)``
    one-step predictions of q aligned with ``data["q"]``, NaN in the first rows whose lags reach
    before the data; ``predict_state`` gives (q, q') as (N, 14);
``rollout(data, start, steps) -> (steps, 7)``
    q[start+1 .. start+steps] from the recorded state up to `start`, fed its own predictions of
    q and q', driven by the recorded M and F; the whole rollout in one compiled call
    (`bipedsym.learn.rollout_kernel`, ~0.4-0.5 us a step), ``backend="numpy"`` the Python loop over
    `step` it is tested against; ``rollout_state`` gives (q, q') as (steps, 14);
``inputs``
    the `Input` list (names, lags, causality); ``to_casadi()`` the step as a CasADi function.

The fourteen networks are evaluated as one fused step (`joint_weights`, `FusedNetwork`): the input normalisation folded
into the first layer, the output's into the second, the networks' hidden layers side by side, so
a step is two small matrix products (NumPy `step` on one row: ~4 us, the state update folded into
the second product).

Fed its own q', this model leaves the data within a fraction of a gait step (its q' networks
are one-step fits); `bipedsym.learn.rollout_model.RolloutModel` is the same networks trained
further on their rollouts.

``data`` is any mapping or object with t (N,) s, q, qd (N, 7), M (N, 4) N m, F (N, 4) N and,
for the tips' inputs, terrain (m, 2) m, the ground's points (``np.load("data/walk.npz")``,
`bipedsym.pipeline.dataset.WalkData`).
"""

from __future__ import annotations

import inspect
import io
import math
import time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from bipedsym import __version__
from bipedsym.learn.evaluation import (
    COORDINATES,
    SIGNALS,
    Input,
    WalkLike,
    check_span,
    check_spans,
    describe_inputs,
    walk_arrays,
)
from bipedsym.learn.features import (
    COLUMN,
    WIDTH,
    foot_jacobians,
    group_name,
    recorded_robot,
    require_command,
    robot_vector,
    stacked,
    terrain_points,
    tip_signals,
)
from bipedsym.learn.folders import (
    MANIFEST,
    SCALER_FIELDS,
    WEIGHTS,
    checked_contents,
    manifest_params,
    read_folder,
    write_folder,
)
from bipedsym.learn.fused import FusedNetwork, joint_weights
from bipedsym.learn.training import run_jobs
from bipedsym.sim.vector_field import N_COMMAND

if TYPE_CHECKING:
    from typing import Self

ANGLES = COORDINATES[2:]
#: Output networks, in the order of the fused step's outputs: the q increments, then the q' ones.
OUTPUTS = tuple(f"q.{c}" for c in COORDINATES) + tuple(f"qd.{c}" for c in COORDINATES)
_STATE = ("q", "qd")


def _inputs(spec: Sequence[tuple[str, Sequence[str], int]]) -> tuple[Input, ...]:
    return tuple(Input(signal, column, lag) for signal, columns, lag in spec for column in columns)


def _per_coordinate(hidden) -> dict[str, tuple[int, ...]]:
    """Candidate hidden sizes by coordinate: a sequence for all seven q networks, or a mapping
    with every coordinate of `COORDINATES` as key."""
    if isinstance(hidden, Mapping):
        if set(hidden) != set(COORDINATES):
            raise ValueError(f"hidden == {dict(hidden)!r}: a mapping must give the candidates of every coordinate "
                             f"{list(COORDINATES)}, and no other key")
        return {c: tuple(hidden[c]) for c in COORDINATES}
    if isinstance(hidden, str | bytes) or not _sizes(hidden):
        raise ValueError(f"hidden == {hidden!r}, must be a non-empty sequence of integers >= 1 or a mapping of such "
                         f"sequences by coordinate")
    return {c: tuple(hidden) for c in COORDINATES}


def training_window(window) -> tuple[float, float] | None:
    """A training window (lo, hi) s as floats, or None; ValueError unless finite with lo < hi."""
    if window is None:
        return None
    try:
        lo, hi = (float(v) for v in window)
        ok = math.isfinite(lo) and math.isfinite(hi) and lo < hi
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"train_window == {window!r}, must be None or (lo, hi) s with lo < hi")
    return lo, hi


def _sizes(v) -> bool:
    """Whether `v` is a non-empty sequence of integers >= 1 (candidate hidden sizes)."""
    try:
        return len(v) > 0 and all(not isinstance(h, bool) and int(h) == h and h >= 1 for h in v)
    except (TypeError, ValueError):
        return False


_JTF_ANGLES = tuple(f"JtF_{c}" for c in ANGLES)
#: The command's columns the causal variant takes: each joint's PD target, stiffness and
#: feedforward moment. The walking controller's kd and limit are constants (2-3 N m s/rad, 400 N m),
#: which carry nothing a network could use.
COMMAND_INPUTS = tuple(c for c in SIGNALS["command"] if c.startswith(("target_", "kp_", "feedforward_")))
#: The input sets, by variant name.
VARIANTS: dict[str, tuple[Input, ...]] = {
    "in_interval": _inputs([("q", ANGLES, 1), ("qd", SIGNALS["qd"], 1), ("M", SIGNALS["M"], 0),
                            ("M", SIGNALS["M"], 1), ("JtF", _JTF_ANGLES, 0), ("JtF", _JTF_ANGLES, 1),
                            ("tip", SIGNALS["tip"], 1)]),
    "causal": _inputs([("q", ANGLES, 1), ("qd", SIGNALS["qd"], 1), ("qd", SIGNALS["qd"], 2),
                       ("M", SIGNALS["M"], 1), ("F", SIGNALS["F"], 1), ("tip", SIGNALS["tip"], 1),
                       ("command", COMMAND_INPUTS, 0)]),
}
#: Candidate hidden sizes of the q networks by variant and coordinate (`StateModel`'s default): the
#: larger networks only where the one-step targets needed them, one candidate where the validation's
#: choice between 6 and 10 was always the same (docs/state-models.md, "How the inputs and sizes were
#: chosen").
HIDDEN: dict[str, dict[str, tuple[int, ...]]] = {
    "in_interval": {"x0": (6,), "y0": (10,), "alpha": (14,), "beta_L": (10,), "beta_R": (14,),
                    "gamma_L": (10,), "gamma_R": (10,)},
    "causal": {"x0": (6,), "y0": (10,), "alpha": (6,), "beta_L": (10,), "beta_R": (10,), "gamma_L": (10,),
               "gamma_R": (10,)},
}
#: Initialisations of the q networks by variant and coordinate (`StateModel`'s default; the others
#: take `n_restarts`, 1): alpha's 14-unit in-interval network lands far from its best in one
#: initialisation of three (docs/state-models.md, "How the inputs and sizes were chosen"), and the
#: validation loss picks it out.
RESTARTS: dict[str, dict[str, int]] = {"in_interval": {"alpha": 3}, "causal": {}}
FORMAT = "bipedsym.StateModel/2"  # /2: the tips' inputs (/1 folders, without them, are refused)
#: The compiled rollout of each fused network (`StepModel.compiled_rollout`), kept beside the model,
#: which stays picklable: (dt and robot it was built for, kernel).
_KERNELS: weakref.WeakKeyDictionary[FusedNetwork, tuple[tuple, Any]] = weakref.WeakKeyDictionary()


class _Layout(NamedTuple):
    """Where a model's inputs come from: x[pos] = S[k - lags, cols] for the plain ones (S the stacked
    rows); per F lag the (positions, coordinates) of the JtF ones; the (positions, columns of
    `tip_signals`) of the tip ones."""

    pos: np.ndarray
    cols: np.ndarray
    lags: np.ndarray
    jtf: dict[int, tuple[list, list]]
    tip: tuple[list, list]


class WalkRows:
    """The rows of one walking data set as scikit-learn's samples: the adapter that lets
    `sklearn.model_selection` (`cross_val_score`, `GridSearchCV`, `KFold`, `TimeSeriesSplit`) split
    a walk in time for the state models, whose `fit` takes a data set, not (X, y).

    Sample i is target row ``rows[i]`` of `data`: q and q' there, predicted from the rows before
    it (which the view keeps, whatever the split). ``view[idx]`` (what scikit-learn's splitters
    take) is the view of those samples; ``len(view)`` and ``view.shape`` (n,) count them.
    `fit` trains on the view's rows (those also in `train_window`), `predict` returns (n, 7), one
    row per sample, and `score` scores those rows. Use splitters that keep time's order (KFold
    without shuffling, `TimeSeriesSplit`): rows next to each other share their inputs' lags, so
    shuffled folds leak.

    Parameters
    ----------
    data : mapping or object
        A walking data set (t (N,) s, q, qd (N, 7), M, F (N, 4), terrain, command: see the module).
    rows : array of int (n,), or None
        Target rows, in [0, N); None: every row.
    """

    def __init__(self, data, rows=None):
        if isinstance(data, WalkRows):
            raise TypeError("data is already a WalkRows view; index it (view[rows]) instead of wrapping it")
        n = len(walk_arrays(data, ("t",), finite=False)["t"])
        rows = np.arange(n) if rows is None else np.asarray(rows)
        if rows.ndim != 1 or (rows.size and (rows.dtype.kind not in "iu" or rows.min() < 0 or rows.max() >= n)):
            raise ValueError(f"rows must be a 1-D array of integers in [0, {n - 1}], got {rows!r:.80}")
        self.data, self.rows = data, rows.astype(np.int64)

    @property
    def shape(self) -> tuple[int]:
        return (len(self.rows),)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index) -> WalkRows:
        # scikit-learn indexes array-likes as view[idx, ...] (`sklearn.utils._safe_indexing`)
        if isinstance(index, tuple):
            if len(index) != 2 or index[1] is not Ellipsis:
                raise IndexError(f"a WalkRows view takes one index (of samples), got {index!r:.80}")
            index = index[0]
        picked = self.rows[index]
        return WalkRows(self.data, np.atleast_1d(picked))

    def __repr__(self) -> str:
        return f"WalkRows({len(self)} of {len(walk_arrays(self.data, ('t',), finite=False)['t'])} rows)"


def data_and_rows(data: WalkLike | WalkRows) -> tuple[Any, np.ndarray | None]:
    """A data set and its chosen target rows: (data, None) for a plain data set, the view's for a `WalkRows`."""
    return (data.data, data.rows) if isinstance(data, WalkRows) else (data, None)


def _check_variant(variant) -> None:
    """ValueError naming `variant` unless it is one of `VARIANTS`."""
    if not (isinstance(variant, str) and variant in VARIANTS):
        raise ValueError(f"variant == {variant!r}, must be one of {list(VARIANTS)}")


def _not_fitted(name: str) -> RuntimeError:
    """The error of a model used before it is fitted: `bipedsym.learn.networks.NotFitted` (scikit-learn's
    NotFittedError and a RuntimeError), or a plain RuntimeError on an install without the training
    extra (which NotFitted needs: torch, scikit-learn), imported only here, on the error's path."""
    message = f"{name} is not fitted yet; call fit(data) first or {name}.load(folder)"
    try:
        from bipedsym.learn.networks import NotFitted
    except ImportError:
        return RuntimeError(message)
    return NotFitted(message)


def _param_repr(v) -> str:
    """A parameter's value as scikit-learn's estimator repr prints it: dicts by sorted keys."""
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_param_repr(k)}: {_param_repr(x)}" for k, x in sorted(v.items())) + "}"
    if isinstance(v, list | tuple):
        inner = ", ".join(_param_repr(x) for x in v)
        return f"[{inner}]" if isinstance(v, list) else f"({inner},)" if len(v) == 1 else f"({inner})"
    return repr(v)


class StepModel:
    """What every state model shares: inputs, the fused step, predict, rollout, to_casadi, and
    scikit-learn's estimator protocol. A subclass sets `variant`, and when fitted `dt_` (s),
    `robot_` (13,) and `_fused`.

    The protocol (`get_params(deep=)`, `set_params`, `clone`, `__sklearn_tags__` as a regressor,
    `__sklearn_is_fitted__` for `check_is_fitted`, `score`, the repr) is written here rather than
    inherited from `sklearn.base.BaseEstimator`/`RegressorMixin`: a saved model loads and
    predicts on the core install, which has no scikit-learn (and importing it takes SciPy,
    ~2 s). scikit-learn's tools duck-type estimators, so `clone`, `is_regressor`,
    `check_is_fitted`, `cross_val_score` and `GridSearchCV` (with `WalkRows`) treat these as
    theirs. `sklearn.utils.estimator_checks.check_estimator` does not apply: its checks feed
    (X, y) arrays, and `fit` takes a walking data set.
    """

    variant: str
    dt_: float
    robot_: np.ndarray
    _fused: FusedNetwork
    meta_: dict  # the manifest, when loaded

    # -- scikit-learn's estimator protocol -----------------------------------------------------------

    @classmethod
    def _get_param_names(cls) -> list[str]:
        """The hyper-parameters: the constructor's arguments, sorted (as scikit-learn's)."""
        return sorted(p.name for p in inspect.signature(cls.__init__).parameters.values() if p.name != "self")

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The hyper-parameters as given to the constructor (or `set_params`), by name; `deep` is
        accepted for scikit-learn (no parameter is an estimator). `resolved_params` gives them as
        `fit` uses them (and as the manifest records them). A loaded model's are the constructor's
        types (`_given_params`): equal to those of a fresh model of the same settings."""
        return {name: getattr(self, name) for name in self._get_param_names()}

    @classmethod
    def _given_params(cls, params: Mapping[str, Any]) -> dict[str, Any]:
        """A manifest's "params" (`resolved_params`: sequences as JSON lists) as the constructor's
        arguments: lists as tuples, as the constructor's defaults are."""
        return {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}

    def set_params(self, **params) -> Self:
        """Set hyper-parameters by name (checked by the next `fit`); returns self."""
        valid = self._get_param_names()
        for name, value in params.items():
            if name not in valid:
                raise ValueError(f"Invalid parameter {name!r} for estimator {type(self).__name__}. Valid parameters "
                                 f"are: {valid!r}.")
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        """As scikit-learn prints an estimator: the parameters that differ from the defaults,
        sorted, wrapped at 80 columns under the opening parenthesis (a value longer than a line
        stays on one line, where scikit-learn would break it)."""
        name = type(self).__name__
        defaults = {p.name: p.default for p in inspect.signature(type(self).__init__).parameters.values()}
        items = [f"{k}={_param_repr(v)}" for k, v in self.get_params(deep=False).items()
                 if defaults[k] is inspect.Parameter.empty or repr(v) != repr(defaults[k])]
        one_line = f"{name}({', '.join(items)})"
        if len(one_line) <= 80:
            return one_line
        # pprint's compact layout, as sklearn.utils._pprint's: items fill lines of 80 - indent + 1
        # columns, the last one leaving room for the ")"
        indent = len(name) + 1
        newline = ",\n" + " " * indent
        out, delim, width = [f"{name}("], "", 81 - indent
        max_width = width
        for n, rep in enumerate(items):
            if n == len(items) - 1:
                width, max_width = width - 1, max_width - 1
            w = len(rep) + 2
            if width < w:
                width = max_width
                delim = newline if delim else delim
            if width >= w:
                width -= w
                out += [delim, rep]
                delim = ", "
            else:
                out += [delim, rep]
                delim = newline
        return "".join(out) + ")"

    def __sklearn_tags__(self):
        """scikit-learn's tags: a regressor of multi-output targets, fitted before use, whose
        input is a data set (a mapping of arrays), not a 2-D array; the targets are inside it."""
        from sklearn.utils import InputTags, RegressorTags, Tags, TargetTags

        return Tags(estimator_type="regressor",
                    target_tags=TargetTags(required=False, two_d_labels=True, multi_output=True,
                                           single_output=False),
                    regressor_tags=RegressorTags(), input_tags=InputTags(two_d_array=False, dict=True))

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "_fused")

    @property
    def fused_network(self) -> FusedNetwork:
        """The fitted model's fourteen networks as one step on raw values (`FusedNetwork`): increments
        d (n, 14) = W2 tanh(W1 x + b1) + b2 of inputs x (n, F) in the order of `inputs`; W1 (H, F),
        b1 (H,), W2 (14, H), b2 (14,), H the hidden units of all fourteen."""
        self._fitted()
        return self._fused

    def score(self, data: WalkLike | WalkRows, y=None, *,
              multioutput: str = "uniform_average") -> float | np.ndarray:
        """R² of the one-step change of q, Δq = q[k] - q[k-1], on the target rows of `data` (a data
        set, or a `WalkRows` view of one) from `max_lag` on: the mean over the seven coordinates
        (`multioutput` "uniform_average", scikit-learn's score), or per coordinate, (7,) in
        `COORDINATES` order ("raw_values").

        Its errors are `predict`'s (q[k-1] is recorded); scored on q itself, R² is 1 to six
        digits for any model (the posture's spread dwarfs one sample's change). R²'s baseline is
        the constant mean change (a constant mean velocity over the rows): 0 predicts that, 1 is
        a perfect prediction, 1 - R² = MSE / var(Δq). It is not persistence (q_hat[k] = q[k-1],
        `evaluate_model`'s ratio), whose MSE is mean(Δq²) = var(Δq) + mean(Δq)²: so
        1 - R² = (model RMSE / persistence RMSE)² × mean(Δq²) / var(Δq), about the ratio² only
        where the mean change is about 0 (the angles, y0). x0 grows as the robot walks: on
        data/walk.npz mean(Δx0²) / var(Δx0) is about 64, and x0's 1 - R² that many times its
        ratio². `y` must be None (the targets are in the data)."""
        from sklearn.metrics import r2_score

        if y is not None:
            raise ValueError(f"y == {type(y).__name__}: the targets are the data's q, pass y=None")
        if multioutput not in ("uniform_average", "raw_values"):
            raise ValueError(f"multioutput == {multioutput!r}, must be one of ['uniform_average', 'raw_values']")
        base, rows = data_and_rows(data)
        k, pred = self._predicted_rows(base, rows)
        q = walk_arrays(base, ("q",))["q"]
        r2 = r2_score(q[k] - q[k - 1], pred - q[k - 1], multioutput=multioutput)
        return float(r2) if multioutput == "uniform_average" else np.asarray(r2, dtype=float)

    # -- inputs -------------------------------------------------------------------------------------

    @property
    def inputs(self) -> tuple[Input, ...]:
        """The networks' inputs (all fourteen see the same), with lags and causality; a ValueError
        naming `variant` where it is none of `VARIANTS` (the constructor stores it unchecked)."""
        _check_variant(self.variant)
        return VARIANTS[self.variant]

    @property
    def max_lag(self) -> int:
        """Largest lag of the inputs (and 1, for the state at k-1): the first predicted row."""
        return max(1, *(i.lag for i in self.inputs))

    def _layout(self) -> _Layout:
        """Where each input comes from (`_Layout`)."""
        plain = [(n, COLUMN[i.signal] + i.index, i.lag) for n, i in enumerate(self.inputs)
                 if i.signal not in ("JtF", "tip")]
        pos, cols, lags = (np.array(v, dtype=int) for v in zip(*plain, strict=True))
        jtf: dict[int, tuple[list, list]] = {}
        tip: tuple[list, list] = ([], [])
        for n, i in enumerate(self.inputs):
            if i.signal == "JtF":
                jtf.setdefault(i.lag, ([], []))[0].append(n)
                jtf[i.lag][1].append(i.index)
            elif i.signal == "tip":
                if i.lag != 1:  # the compiled rollout computes them from the state at k-1 only
                    raise ValueError(f"tip input {i.label}: the tips' inputs are taken at lag 1")
                tip[0].append(n)
                tip[1].append(i.index)
        return _Layout(pos, cols, lags, jtf, tip)

    @property
    def needs_command(self) -> bool:
        """Whether the inputs include the controller's command (the data must then carry it,
        ``data["command"]``)."""
        return any(i.signal == "command" for i in self.inputs)

    @property
    def needs_terrain(self) -> bool:
        """Whether the inputs include the tips' heights above the ground (the data must then carry
        its terrain, ``data["terrain"]``)."""
        return any(i.signal == "tip" for i in self.inputs)

    def _features(self, S: np.ndarray, k: np.ndarray, layout=None, ground: np.ndarray | None = None) -> np.ndarray:
        """Inputs X (n, F) of the target rows k (n,) of the stacked data S (N, 22 or 42), `ground` the
        terrain's points (m, 2) for the tip inputs; trusts its inputs."""
        pos, cols, lags, jtf, tip = layout or self._layout()
        X = np.empty((len(k), len(self.inputs)))
        X[:, pos] = S[k[:, None] - lags[None, :], cols[None, :]]
        if jtf or tip[0]:
            J = foot_jacobians(S[k - 1, 0:7], self.robot_)  # (n, 4, 7) at q[k-1]
            for lag, (where, coords) in jtf.items():
                X[:, where] = np.einsum("nij,ni->nj", J[:, :, coords], S[k - lag, 18:22])
            if tip[0]:
                if ground is None:
                    raise ValueError("the tip inputs need the terrain's points (ground)")
                X[:, tip[0]] = tip_signals(S[k - 1, 0:7], S[k - 1, 7:14], J, self.robot_, ground)[:, tip[1]]
        return X

    def inputs_of(self, S: np.ndarray, rows, ground: np.ndarray | None = None) -> np.ndarray:
        """The networks' inputs X (n, F), in the order of `inputs`, of the target rows `rows` (n,) of
        the stacked rows S (N, 22, or 42 with the command: `bipedsym.learn.features.stacked`'s
        layout, q, q', M, F and the command side by side), `ground` the terrain's points (m, 2), m,
        for the tip inputs. Each target row k reads only the rows k - `max_lag` .. k it needs (the
        command at k; the state, M and F before it). Unchecked: what a loop that builds its own
        rows calls per sample (`bipedsym.learn.state_model_loop`); `regressors` takes a data set."""
        return self._features(S, np.asarray(rows), ground=ground)

    def regressors(self, data: WalkLike, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """Inputs X (n, F) of the target rows k (default: every row from `max_lag` on) and the
        increments Y (n, 14) the networks learn: q[k] - q[k-1] - dt q'[k-1], q'[k] - q'[k-1]."""
        arrays, dt = self._arrays(data, check_dt=hasattr(self, "dt_"))
        S = stacked(arrays)
        k = np.arange(self.max_lag, len(S)) if rows is None else np.asarray(rows)
        X = self._features(S, k, ground=arrays.get("terrain"))
        q, qd = arrays["q"], arrays["qd"]
        Y = np.concatenate([q[k] - q[k - 1] - dt * qd[k - 1], qd[k] - qd[k - 1]], axis=1)
        return X, Y

    def checked_arrays(self, data: WalkLike, check_dt: bool = True) -> tuple[dict[str, np.ndarray], float]:
        """The arrays the model reads of a data set, checked, by name: t (N,) s, q, qd (N, 7), M (N, 4),
        F (N, 4), with ``command`` (N, 20) where `needs_command` and ``terrain``, the ground's points
        (m, 2), m, where `needs_terrain`; and its sample interval, s (with `check_dt`, the model's)."""
        return self._arrays(data, check_dt)

    def _arrays(self, data, check_dt: bool = True) -> tuple[dict[str, np.ndarray], float]:
        """The data's arrays (t, q, qd, M, F, and the terrain's points and the commands when the
        inputs need them), checked, and its sample interval, s."""
        if self.needs_command:
            require_command(data, f"the {self.variant} state model")
        arrays = walk_arrays(data, ("t", "q", "qd", "M", "F", *(("command",) if self.needs_command else ())))
        if self.needs_terrain:
            arrays["terrain"] = terrain_points(data, f"the {self.variant} state model")
        n = len(arrays["t"])
        if n <= self.max_lag:
            raise ValueError(f"data has {n} samples; the {self.variant} state model needs more than {self.max_lag}")
        steps = np.diff(arrays["t"])
        dt = float(np.median(steps))
        if not dt > 0 or np.max(np.abs(steps - dt)) > 1e-6 * max(dt, 1e-300) + 1e-12:
            raise ValueError(f"data['t'] must be evenly spaced and increasing, got steps from {steps.min()!r} to "
                             f"{steps.max()!r} s")
        if check_dt and abs(dt - self.dt_) > 1e-9:
            raise ValueError(f"data is sampled every {dt!r} s, the model was trained at {self.dt_!r} s")
        return arrays, dt

    # -- prediction ---------------------------------------------------------------------------------

    def _fitted(self) -> None:
        if not self.__sklearn_is_fitted__():
            raise _not_fitted(type(self).__name__)

    def _same_robot(self, data) -> None:
        meta = getattr(data, "meta", None)
        recorded = meta.get("params") if isinstance(meta, Mapping) else None
        if recorded and not np.allclose(recorded_robot(recorded), self.robot_, rtol=1e-12, atol=0):
            raise ValueError(f"data records a robot {recorded} other than the one the model was trained for "
                             f"({self.robot_.tolist()}); the tip-force inputs J^T F depend on it")

    def step(self, X, q_prev, qd_prev) -> tuple[np.ndarray, np.ndarray]:
        """One fused step for rows of inputs X (n, F) and the state at k-1, q_prev, qd_prev (n, 7):
        returns q[k], q'[k] (n, 7). Inputs are not checked (the inner step of `predict`/`rollout`);
        one fused evaluation (`FusedNetwork.state_step`)."""
        return self._fused.state_step(X, q_prev, qd_prev, self.dt_)

    def predict_state(self, data: WalkLike) -> np.ndarray:
        """One-step predictions of (q, q'), (N, 14), aligned with the data's rows; NaN in rows < `max_lag`."""
        self._fitted()
        arrays, _ = self._arrays(data)
        self._same_robot(data)
        k = np.arange(self.max_lag, len(arrays["t"]))
        X = self._features(stacked(arrays), k, ground=arrays.get("terrain"))
        out = np.full((len(arrays["t"]), 14), np.nan)
        q, qd = self.step(X, arrays["q"][k - 1], arrays["qd"][k - 1])
        out[k, :7], out[k, 7:] = q, qd
        return out

    def predict(self, data: WalkLike | WalkRows) -> np.ndarray:
        """One-step predictions of q, (N, 7) m and rad, aligned with ``data["q"]``; NaN in rows < `max_lag`.
        Of a `WalkRows` view: (n, 7), the view's rows."""
        base, rows = data_and_rows(data)
        if rows is None:
            return self.predict_state(base)[:, :7]
        return self.predict_state(base)[rows, :7]

    def _predicted_rows(self, data, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The rows k >= `max_lag` among `rows` (None: all) and the one-step q predicted there (n, 7)."""
        pred = self.predict_state(data)[:, :7]
        k = np.arange(len(pred)) if rows is None else rows
        k = k[k >= self.max_lag]
        if not len(k):
            raise ValueError(f"no target row from sample {self.max_lag} on to score (the inputs reach "
                             f"{self.max_lag} samples back)")
        return k, pred[k]

    def rollout_state(self, data: WalkLike, start: int, steps: int, *, backend: str = "auto") -> np.ndarray:
        """(q, q') of samples start+1 .. start+steps, (steps, 14), fed back (see `rollout`)."""
        arrays = self._rollout_arrays(data)
        check_span(len(arrays["t"]), start, steps, first=self.max_lag - 1, why=self._lag_note())
        return self._rollouts(arrays, [start], steps, backend)[0]

    def _rollout_arrays(self, data) -> dict[str, np.ndarray]:
        self._fitted()
        if isinstance(data, WalkRows):
            raise TypeError("rollouts take the data set itself (their starts are its rows), not a WalkRows view")
        arrays, _ = self._arrays(data)
        self._same_robot(data)
        return arrays

    def _lag_note(self) -> str:
        return f" (the {self.variant} inputs reach {self.max_lag} samples back)"

    def _rollouts(self, arrays, starts: list[int], steps: int, backend: str) -> np.ndarray:
        """Rollouts (len(starts), steps, 14) from checked arrays and spans: compiled, all in one C
        call on the rows they read; else the NumPy loop per start."""
        from bipedsym.learn.rollout_kernel import use_compiled

        compiled = use_compiled(backend)
        if not starts:
            return np.empty((0, steps, 14))
        lo, hi = min(starts) + 1 - self.max_lag, max(starts) + steps + 1  # the rows the rollouts read
        S = stacked(arrays, slice(lo, hi))
        ground = arrays.get("terrain")
        if compiled:
            return self.compiled_rollout().run(S, [start - lo for start in starts], steps, ground)
        return np.stack([self.numpy_rollout(S[start + 1 - self.max_lag - lo:start + steps + 1 - lo].copy(),
                                             self.max_lag - 1, steps, ground) for start in starts])

    def numpy_rollout(self, S: np.ndarray, start: int, steps: int, ground: np.ndarray | None = None) -> np.ndarray:
        """(q, q') of rows start+1 .. start+steps, (steps, 14), the rollout as a Python loop over `step`
        (the reference of the compiled one), unchecked: S (N, 22 or 42) the stacked rows
        (`bipedsym.learn.features.stacked`), overwritten after `start` by the predicted state; `ground`
        the terrain's points (m, 2), m, for the tip inputs."""
        layout = self._layout()
        out = np.empty((steps, 14))
        for i in range(steps):
            k = start + 1 + i
            x = self._features(S, np.array([k]), layout, ground)
            q, qd = self.step(x, S[k - 1:k, 0:7], S[k - 1:k, 7:14])
            S[k, 0:7], S[k, 7:14] = q[0], qd[0]
            out[i, :7], out[i, 7:] = q[0], qd[0]
        return out

    def compiled_rollout(self):
        """The compiled rollout (`bipedsym.learn.rollout_kernel.CompiledRollout`) of this model's fused
        network, built once per network, sample interval and robot: its ``run(S, starts, steps, ground)``
        gives (len(starts), steps, 14) rollouts of the stacked rows S, as `numpy_rollout` per start."""
        from bipedsym.learn.rollout_kernel import CompiledRollout

        f = self._fused
        key = (self.dt_, tuple(np.asarray(self.robot_, dtype=float).tolist()))
        cached = _KERNELS.get(f)
        if cached is None or cached[0] != key:
            pos, cols, lags, jtf, tip = self._layout()
            where = [p for lag in jtf for p in jtf[lag][0]]
            coords = [c for lag in jtf for c in jtf[lag][1]]
            jlags = [lag for lag in jtf for _ in jtf[lag][0]]
            kernel = CompiledRollout(f.W1, f.b1, f.W2, f.b2, n_state=14, mode="increment", plain=(pos, cols, lags),
                                     width=WIDTH + self.needs_command * N_COMMAND,
                                     jtf=(where, coords, jlags), tip=tip, f_col=COLUMN["F"],
                                     robot=self.robot_, dt=self.dt_)
            cached = _KERNELS[f] = (key, kernel)
        return cached[1]

    def rollout(self, data: WalkLike, start: int, steps: int, *, backend: str = "auto") -> np.ndarray:
        """q[start+1 .. start+steps], (steps, 7): from the recorded state up to `start`, each step
        fed the model's own q and q' and the recorded M and F. `backend`: ``"auto"`` the compiled
        rollout (`bipedsym.learn.rollout_kernel`; the NumPy loop, with a warning once, where no C
        compiler works), ``"c"`` only that, ``"numpy"`` the NumPy loop over `step` (the reference)."""
        return self.rollout_state(data, start, steps, backend=backend)[:, :7]

    def rollouts_state(self, data: WalkLike, starts, steps: int, *, backend: str = "auto") -> np.ndarray:
        """`rollout_state` from many starts at once, (len(starts), steps, 14): the data checked
        once and, compiled, every rollout in one C call (each the bits of its rollout alone)."""
        arrays = self._rollout_arrays(data)
        starts = check_spans(len(arrays["t"]), starts, steps, first=self.max_lag - 1, why=self._lag_note())
        return self._rollouts(arrays, starts, steps, backend)

    def rollouts(self, data: WalkLike, starts, steps: int, *, backend: str = "auto") -> np.ndarray:
        """`rollout` from many starts at once, (len(starts), steps, 7) (see `rollouts_state`)."""
        return self.rollouts_state(data, starts, steps, backend=backend)[:, :, :7]

    def to_casadi(self, terrain=None):
        """The step as a CasADi function ``state_model_step``: named inputs, one per (signal, lag)
        the model uses (``q_km1`` (7), ``qd_km1`` (7), ``M_k`` (4), ``M_km1``, ``F_k``, ...; the
        state at k-1 is always among them; the causal model's ``command_k`` (20), the whole command
        layout of `bipedsym.sim.vector_field.COMMAND`, of which it reads `COMMAND_INPUTS`: a gait
        optimiser's decision variable), outputs ``q_k`` (7), ``qd_k`` (7).

        With tip inputs the ground's height under the tips enters as well: from `terrain` (its
        points (m, 2) or a `bipedsym.sim.ground.Terrain`), as the piecewise-linear ``pw_lin`` of the
        tips' x at q_km1, end segments extended (so its slope is part of the derivatives an optimiser
        sees); or, with `terrain` None, as the input ``ground_km1`` (2), m, the ground's height at the
        left and right tips' x at q_km1 (`bipedsym.model.foot_positions`), which the caller computes.

        The step is `casadi_parts`' two functions around the fused network (`FusedNetwork`)."""
        import casadi as ca

        features, update = self.casadi_parts(terrain)
        syms = features.sx_in()
        f = self._fused
        d = ca.DM(f.W2) @ ca.tanh(ca.DM(f.W1) @ features(*syms) + ca.DM(f.b1)) + ca.DM(f.b2)
        q, qd = update(syms[0], syms[1], d)
        return ca.Function("state_model_step", syms, [q, qd], features.name_in(), ["q_k", "qd_k"])

    def casadi_parts(self, terrain=None):
        """The analytic parts of `to_casadi`'s step, as two CasADi SX functions: ``state_model_features``
        of the named inputs (as `to_casadi`'s, `terrain` as there) -> x (F,), the fused network's inputs in
        the order of `inputs`; and ``state_model_update(q_km1, qd_km1, d (14,)) -> (q_k, qd_k)``, the state
        update q_k = q_km1 + dt qd_km1 + d[:7], qd_k = qd_km1 + d[7:] from the network's increments d.
        `bipedsym export --models` puts the network between them as dense layers."""
        import casadi as ca

        self._fitted()
        points = None if terrain is None or not self.needs_terrain else terrain_points({"terrain": terrain},
                                                                                      "to_casadi")
        groups = [("q", 1), ("qd", 1)]
        for i in self.inputs:
            if (i.signal, i.lag) not in groups:
                groups.append((i.signal, i.lag))
        groups = [("F" if s == "JtF" else "ground" if s == "tip" else s, lag) for s, lag in groups]
        groups = [g for g in dict.fromkeys(groups) if not (g[0] == "ground" and points is not None)]
        syms = {g: ca.SX.sym(group_name(*g), 2 if g[0] == "ground" else len(SIGNALS[g[0]])) for g in groups}
        J = tips = None
        if any(i.signal in ("JtF", "tip") for i in self.inputs):
            from bipedsym.model import backends

            q_prev, robot = syms[("q", 1)], ca.DM(self.robot_)
            J = backends.casadi_function("foot_jacobian")(q_prev, robot)  # (4, 7)
            if self.needs_terrain:
                P = backends.casadi_function("foot_positions")(q_prev, robot)
                v = J @ syms[("qd", 1)]
                if points is None:
                    g = syms[("ground", 1)]
                else:
                    xs, ys = ca.DM(points[:, 0]), ca.DM(points[:, 1])
                    g = [ca.pw_lin(P[0], xs, ys), ca.pw_lin(P[2], xs, ys)]
                tips = [P[1] - g[0], P[3] - g[1], v[1], v[3]]

        def value(i):
            if i.signal == "JtF":
                return ca.dot(J[:, i.index], syms[("F", i.lag)])
            if i.signal == "tip":
                return tips[i.index]
            return syms[(i.signal, i.lag)][i.index]

        x = ca.vertcat(*[value(i) for i in self.inputs])
        names = [group_name(*g) for g in groups]
        features = ca.Function("state_model_features", [syms[g] for g in groups], [x], names, ["x"])
        q_prev, qd_prev, d = ca.SX.sym("q_km1", 7), ca.SX.sym("qd_km1", 7), ca.SX.sym("d", 14)
        update = ca.Function("state_model_update", [q_prev, qd_prev, d],
                             [q_prev + self.dt_ * qd_prev + d[:7], qd_prev + d[7:]], ["q_km1", "qd_km1", "d"],
                             ["q_k", "qd_k"])
        return features, update

class StateModel(StepModel):
    """Per-coordinate LM networks for the state (q, q') of the biped, one step ahead.

    Parameters
    ----------
    variant : {"in_interval", "causal"}
        Input set (`VARIANTS`).
    hidden : sequence of int >= 1, mapping of such by coordinate, or None
        Candidate hidden sizes of the q networks: one sequence for all seven, or per coordinate
        ({"x0": (6,), "y0": (10,), ...}, every coordinate of `COORDINATES`); None: the variant's
        `HIDDEN`. Each network keeps the candidate of lowest validation loss.
    hidden_qd : sequence of int >= 1
        Candidate hidden sizes of the q' networks.
    n_restarts : int
        Random initialisations per network and hidden size (the one of lowest validation loss kept).
    restarts : mapping of coordinate to int >= 1, or None
        Initialisations of the q networks of these coordinates instead (others: `n_restarts`);
        None: the variant's `RESTARTS` where it asks for more than `n_restarts`.
    max_epochs, max_epochs_qd, max_fail : LM settings (`lm_minimize`) of the q and q' networks.
    val_fraction : float in (0, 1)
        Share of the training rows held out for early stopping and the choice of the hidden size.
    split : {"random", "last"}
        Which rows are held out: a random subset (MATLAB's dividerand) or the final block.
    train_window : (lo, hi) in s, or None
        Rows whose target time lies in (lo, hi]; None: all rows.
    seed : int
        Seed of the initialisations.
    backend : {"auto", "c", "torch"}
        How the LM epochs are computed (`MLPNormalEquations`).

    Attributes
    ----------
    nets_ : list of dict
        Per output (`OUTPUTS`): "hidden", "theta" (P,), the scalers' arrays ("x_gain_", ...), and
        "val_loss" per candidate hidden size (normalised units).
    dt_ : float
        Sample interval of the training data, s.
    fit_time_s_ : float

    Notes
    -----
    A scikit-learn regressor in its protocol (`StepModel`): the constructor stores its arguments
    as given, `fit` checks them (`resolved_params`), so `sklearn.base.clone` gives an equal
    unfitted model, which fits to the same bits; `set_params`, `is_regressor`, `check_is_fitted`,
    `score` (R² of the one-step change of q) and the repr are scikit-learn's. `fit` takes a
    walking data set, not (X, y): `check_estimator` does not apply, and cross-validation splits a
    walk in time through `WalkRows` (docs/state-models.md, "scikit-learn").
    """

    fit_time_s_: float | None  # None when loaded from a manifest that does not record it
    n_train_rows_: int | None

    def __init__(self, variant: str = "in_interval", *,
                 hidden: Sequence[int] | Mapping[str, Sequence[int]] | None = None,
                 hidden_qd: Sequence[int] = (6,), n_restarts: int = 1, restarts: Mapping[str, int] | None = None,
                 max_epochs: int = 150,
                 max_epochs_qd: int = 60, max_fail: int = 12, val_fraction: float = 0.15, split: str = "random",
                 train_window: tuple[float, float] | None = (20.0, 60.0), seed: int = 0, backend: str = "auto"):
        # scikit-learn's convention: the arguments stored as given (`clone` checks it), checked and
        # resolved by fit (`_check_hyper`, `resolved_params`)
        self.variant = variant
        self.hidden = hidden
        self.hidden_qd = hidden_qd
        self.n_restarts = n_restarts
        self.restarts = restarts
        self.max_epochs = max_epochs
        self.max_epochs_qd = max_epochs_qd
        self.max_fail = max_fail
        self.val_fraction = val_fraction
        self.split = split
        self.train_window = train_window
        self.seed = seed
        self.backend = backend

    # -- hyper-parameters ---------------------------------------------------------------------------

    def resolved_params(self) -> dict:
        """The hyper-parameters as `fit` uses them, checked (ValueError naming the bad one):
        `hidden` per coordinate (None: the variant's `HIDDEN`), sequences as lists, `train_window`
        as floats; the manifest's "params" (`save`), from which `load` rebuilds the model."""
        self._check_hyper()
        window = self._window()
        return {"variant": self.variant, "hidden": {c: list(h) for c, h in self._hidden().items()},
                "hidden_qd": list(self.hidden_qd),
                "n_restarts": self.n_restarts, "restarts": None if self.restarts is None else dict(self.restarts),
                "max_epochs": self.max_epochs,
                "max_epochs_qd": self.max_epochs_qd,
                "max_fail": self.max_fail, "val_fraction": self.val_fraction, "split": self.split,
                "train_window": None if window is None else list(window), "seed": self.seed,
                "backend": self.backend}

    @classmethod
    def _given_params(cls, params: Mapping[str, Any]) -> dict[str, Any]:
        """A manifest's "params" as the constructor's arguments (`StepModel._given_params`), `hidden`
        in its shortest form that resolves to the recorded sizes: None where they are the variant's
        `HIDDEN`, one tuple where every coordinate has the same, else a mapping of tuples."""
        out = super()._given_params(params)
        hidden, variant = params.get("hidden"), params.get("variant", "in_interval")
        if isinstance(hidden, Mapping) and set(hidden) == set(COORDINATES):
            sizes = {c: tuple(hidden[c]) for c in COORDINATES}
            if isinstance(variant, str) and sizes == HIDDEN.get(variant):
                out["hidden"] = None
            elif len(set(sizes.values())) == 1:
                out["hidden"] = sizes[COORDINATES[0]]
            else:
                out["hidden"] = sizes
        return out

    def _hidden(self) -> dict[str, tuple[int, ...]]:
        """Candidate hidden sizes of the q networks by coordinate (`hidden` resolved)."""
        return _per_coordinate(HIDDEN.get(self.variant, HIDDEN["in_interval"]) if self.hidden is None else self.hidden)

    def _window(self) -> tuple[float, float] | None:
        """`train_window` as (lo, hi) floats, s, or None."""
        return training_window(self.train_window)

    def _check_hyper(self) -> None:
        _check_variant(self.variant)
        for name, v in [*((f"hidden[{c!r}]", h) for c, h in self._hidden().items()), ("hidden_qd", self.hidden_qd)]:
            if isinstance(v, str | bytes) or not _sizes(v):
                raise ValueError(f"{name} == {v!r}, must be a non-empty sequence of integers >= 1")
        if self.split not in ("random", "last"):
            raise ValueError(f"split == {self.split!r}, must be one of ['last', 'random']")
        checked = [(name, getattr(self, name)) for name in ("n_restarts", "max_epochs", "max_epochs_qd", "max_fail",
                                                             "seed")]
        if self.restarts is not None and (not isinstance(self.restarts, Mapping) or
                                          set(self.restarts) - set(COORDINATES)):
            raise ValueError(f"restarts == {self.restarts!r}, must be None or map coordinates of {list(COORDINATES)} "
                             f"to integers >= 1")
        for name, v in [*checked, *((f"restarts[{c!r}]", v) for c, v in (self.restarts or {}).items())]:
            try:
                ok = not isinstance(v, bool) and int(v) == v and v >= (0 if name == "seed" else 1)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"{name} == {v!r}, must be an integer >= {0 if name == 'seed' else 1}")
        if isinstance(self.val_fraction, bool) or not isinstance(self.val_fraction, int | float) or \
                not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction == {self.val_fraction!r}, must be in (0, 1)")
        self._window()  # (backend is checked by restart_jobs: its names live in networks, which needs torch)

    def _tries(self, coordinate: str) -> int:
        """Initialisations of the coordinate's q network: `restarts`' entry, else `n_restarts`; with
        `restarts` None, the larger of `n_restarts` and the variant's `RESTARTS` entry."""
        if self.restarts is not None:
            return int(self.restarts.get(coordinate, self.n_restarts))
        return max(int(self.n_restarts), RESTARTS.get(self.variant, {}).get(coordinate, 1))

    # -- training -----------------------------------------------------------------------------------

    def restart_jobs(self, data: WalkLike | WalkRows, *, params=None) -> list:
        """The LM runs of `fit` as picklable jobs (`bipedsym.learn.networks.fit_restart`), one per
        output network, hidden size and initialisation, for a pool shared with other models
        (`make train`); hand their results to `set_restarts`. `params`: the robot (`Params`), by
        default the one the data records (``data.meta["params"]``), else `Params()`."""
        from bipedsym.learn.networks import NARXNetwork, check_backend

        self._check_hyper()
        check_backend(self.backend)
        hidden, window = self._hidden(), self._window()
        base, chosen = data_and_rows(data)
        self._t0 = time.perf_counter()
        self.robot_ = robot_vector(base, params)
        arrays, self.dt_ = self._arrays(base, check_dt=False)
        X, Y = self.regressors(base)
        k = np.arange(self.max_lag, len(arrays["t"]))
        rows = np.ones(len(k), bool)
        if window is not None:
            t = arrays["t"][k]
            rows = (t > window[0] + 1e-6) & (t <= window[1] + 1e-6)
        if chosen is not None:  # a WalkRows view: its rows only
            rows &= np.isin(k, chosen)
        if rows.sum() < 10 * X.shape[1]:
            raise ValueError(f"train_window == {self.train_window!r} holds {int(rows.sum())} rows of the data"
                             f"{'' if chosen is None else ' in the view'}; need at least {10 * X.shape[1]} for "
                             f"{X.shape[1]} inputs")
        self._candidates, jobs = [], []
        for n, name in enumerate(OUTPUTS):
            velocity = name.startswith("qd.")
            for h in tuple(self.hidden_qd) if velocity else hidden[name[2:]]:
                tries = self.n_restarts if velocity else self._tries(name[2:])
                est = NARXNetwork(n_hidden=int(h), n_restarts=int(tries), seed=self.seed + n,
                                  max_epochs=int(self.max_epochs_qd if velocity else self.max_epochs),
                                  max_fail=int(self.max_fail), val_fraction=self.val_fraction, split=self.split,
                                  backend=self.backend)
                mine = est.restart_jobs(X[rows], Y[rows, n])
                self._candidates.append((name, int(h), est, len(mine)))
                jobs += mine
        self.n_train_rows_ = int(rows.sum())
        return jobs

    def set_restarts(self, jobs: list, results: list) -> StateModel:
        """Keep, per output network, the hidden size and initialisation of lowest validation loss."""
        if not hasattr(self, "_candidates") or len(jobs) != len(results) or \
                len(jobs) != sum(c[3] for c in self._candidates):
            raise ValueError(f"{len(results)} results for {len(jobs)} jobs; call restart_jobs(data) first and pass "
                             f"its jobs with their results in the same order")
        at = 0
        best: dict[str, list[tuple[int, Any, Any]]] = {}
        for name, h, est, n_jobs in self._candidates:
            est.set_restarts(jobs[at:at + n_jobs], results[at:at + n_jobs])
            at += n_jobs
            val = est.result_.val_loss
            best.setdefault(name, []).append((h, val, est))
        self.nets_ = []
        for name in OUTPUTS:
            h, _, est = min(best[name], key=lambda c: (c[1], c[0]))
            theta = np.concatenate([p.detach().numpy().ravel() for p in est.model_.parameters()])
            net = {"name": name, "hidden": h, "theta": theta,
                   "val_loss": {str(c[0]): c[1] for c in best[name]},
                   "epochs": est.result_.n_epochs, "stop_reason": est.result_.stop_reason}
            for side, sc in (("x", est.x_scaler_), ("y", est.y_scaler_)):
                for attr in SCALER_FIELDS:
                    net[f"{side}_{attr}"] = np.asarray(getattr(sc, attr), dtype=float)
            self.nets_.append(net)
        del self._candidates
        self.fit_time_s_ = time.perf_counter() - getattr(self, "_t0", time.perf_counter())
        self._fused = FusedNetwork(joint_weights(self.nets_))
        return self

    def fit(self, data: WalkLike | WalkRows, *, workers: int = 1, params=None) -> StateModel:
        """Train on `data` (rows in `train_window`; of a `WalkRows` view, its rows among those), the
        LM runs spread over `workers` processes; `params` as for `restart_jobs`. Returns self."""
        jobs = self.restart_jobs(data, params=params)
        return self.set_restarts(jobs, run_jobs(jobs, workers))

    # -- files --------------------------------------------------------------------------------------

    def manifest(self) -> dict:
        """What `save` writes as state_model.json (less the weights file's hash)."""
        self._fitted()
        return {"format": FORMAT, "version": __version__, "params": self.resolved_params(),
                **describe_inputs(self.inputs), "outputs": list(OUTPUTS), "coordinates": list(COORDINATES),
                "dt": self.dt_, "max_lag": self.max_lag, "robot": self.robot_.tolist(),
                "targets": "q[k] - q[k-1] - dt q'[k-1] (q.*), q'[k] - q'[k-1] (qd.*)",
                "networks": [{k: v for k, v in net.items() if k not in ("theta",) and not k.startswith(("x_", "y_"))}
                             for net in self.nets_],
                "n_train_rows": getattr(self, "n_train_rows_", None), "fit_time_s": getattr(self, "fit_time_s_", None)}

    def save(self, folder, meta: Mapping | None = None) -> Path:
        """Write the model into `folder`: networks.npz (weights and normalisers), then
        state_model.json (settings, inputs, per-network hidden size and validation losses, the
        SHA-256 of networks.npz, and `meta`), both replaced atomically as a pair."""
        self._fitted()
        arrays = {}
        for net in self.nets_:
            for key, v in net.items():
                if key == "theta" or key.startswith(("x_", "y_")):
                    arrays[f"{net['name']}/{key}"] = np.asarray(v, dtype=float)
        return write_folder(folder, arrays, {**self.manifest(), **(dict(meta) if meta else {})})

    @classmethod
    def load(cls, folder) -> StateModel:
        """Read a model written by `save`; it predicts bit-identically. Refuses, naming the file, a
        folder without its manifest or weights, or whose weights are not the ones the manifest lists."""
        meta, raw = read_folder(folder, FORMAT, "StateModel")
        path, wpath = Path(folder) / MANIFEST, Path(folder) / WEIGHTS
        try:
            return cls._loaded(folder, meta, raw, path, wpath)
        except (KeyError, TypeError, AttributeError) as exc:  # a manifest field missing or of the wrong type
            raise ValueError(f"{path} is damaged ({type(exc).__name__}: {exc}); retrain it with `make train`") from None

    @classmethod
    def _loaded(cls, folder, meta: dict, raw: bytes, path: Path, wpath: Path) -> StateModel:
        model = cls(**cls._given_params(manifest_params(folder, meta, "StateModel")))
        model._check_hyper()
        if [i.as_dict() for i in model.inputs] != meta.get("inputs"):
            raise ValueError(f"{path} lists inputs that differ from this version's {model.variant!r} variant; "
                             f"retrain it with `make train`")
        with np.load(io.BytesIO(raw), allow_pickle=False) as f:
            dt, robot = checked_contents(folder, meta, {k: f[k] for k in f.files}, "StateModel")
            nets = []
            for info in meta["networks"]:
                net = dict(info)
                for key in ["theta"] + [f"{s}_{a}" for s in "xy" for a in SCALER_FIELDS]:
                    net[key] = f[f"{info['name']}/{key}"]
                if net["theta"].size != (len(model.inputs) + 2) * int(net["hidden"]) + 1:
                    raise ValueError(f"{wpath}: network {info['name']} has {net['theta'].size} weights, not those of "
                                     f"a {len(model.inputs)}-{net['hidden']}-1 network")
                nets.append(net)
        if [n["name"] for n in nets] != list(OUTPUTS):
            raise ValueError(f"{path} lists networks {[n['name'] for n in nets]}, expected {list(OUTPUTS)}")
        model.nets_, model.dt_, model.robot_ = nets, dt, robot
        model.fit_time_s_, model.n_train_rows_ = meta.get("fit_time_s"), meta.get("n_train_rows")
        model.meta_ = meta
        model._fused = FusedNetwork(joint_weights(nets))
        return model


