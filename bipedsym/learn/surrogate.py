"""The trained one-step model: the seven networks of `make train` as `Surrogate`, and the models
folder they are saved in (`save_models`, `load_surrogate`).

A models folder holds one ``.npz`` per coordinate (`bipedsym.learn.networks.NARXNetwork.save`) and
``surrogate.json``, which records the run id, the network shape and the SHA-256 of each file;
`load_surrogate` refuses a folder that is incomplete or mixes two runs, naming the file.

Loading and stepping need NumPy only (no torch, which only training needs): `SavedNetwork` reads the
arrays `NARXNetwork.save` writes, and builds the torch network (`SavedNetwork.to_network`) only when
something asks for more than the forward pass (`bipedsym export --models`, `predict`).
"""

from __future__ import annotations

import io
import json
import math
import weakref
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from bipedsym import _io
from bipedsym.learn.evaluation import COORDINATES, WalkLike  # the same tuple as bipedsym.learn.networks's (tested)
from bipedsym.learn.mlp_layout import MLPLayout

if TYPE_CHECKING:
    from bipedsym.learn.networks import NARXNetwork

#: The ``format`` entry of a saved network's metadata (`NARXNetwork.save`).
NETWORK_FORMAT = "bipedsym.NARXNetwork/1"
#: Each surrogate's compiled rollout (`Surrogate.compiled_rollout`), kept beside it so that it pickles.
_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class SavedScaler:
    """A fitted `MapMinMax` as saved: xmin_, xmax_, gain_, offset_ (F,) and the range [ymin, ymax] = [-1, 1]."""

    ymin, ymax = -1.0, 1.0  # MapMinMax's defaults, which `NARXNetwork.fit` uses and `save` does not record

    def __init__(self, xmin_: np.ndarray, xmax_: np.ndarray, gain_: np.ndarray, offset_: np.ndarray) -> None:
        self.xmin_, self.xmax_, self.gain_, self.offset_ = xmin_, xmax_, gain_, offset_


class SavedNetwork:
    """One network as `NARXNetwork.save` wrote it (one .npz), read with NumPy only.

    Attributes
    ----------
    theta : array (P,)
        The flat parameters (`bipedsym.learn.mlp_layout.MLPLayout`).
    n_features_in_, n_hidden : int
        The network's shape, n_features_in_ - n_hidden - 1.
    x_scaler_, y_scaler_ : SavedScaler
        The input and output normalisers.
    meta : dict
        The saved metadata (format, hyper-parameters, restarts, fit time, stop reason).

    Any other attribute of a `NARXNetwork` (``model_``, ``predict``, ``restarts_``, ...) is that of the
    network rebuilt from the same arrays by `to_network`, which needs torch (the ``train`` extra).
    """

    def __init__(self, arrays: dict[str, np.ndarray], source: str = "arrays"):
        meta = json.loads(str(arrays["meta"]))
        if not isinstance(meta, dict) or meta.get("format") != NETWORK_FORMAT:
            fmt = meta.get("format") if isinstance(meta, dict) else None
            raise ValueError(f"{source} is not a saved NARXNetwork (format {fmt!r})")
        self.arrays, self.meta, self.source = arrays, meta, source
        self.n_features_in_ = int(meta["n_features_in"])
        self.n_hidden = int(meta["params"]["n_hidden"])
        self.theta = np.asarray(arrays["theta"], dtype=float)
        size = MLPLayout(self.n_features_in_, self.n_hidden).size
        if self.theta.shape != (size,):
            raise ValueError(f"{source} holds theta of shape {self.theta.shape}, a {self.n_features_in_}-"
                             f"{self.n_hidden}-1 network has ({size},)")
        for key, a in arrays.items():  # a file whose hash was updated would otherwise load and predict NaN
            a = np.asarray(a)
            if key != "meta" and (a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and not np.isfinite(a).all())):
                raise ValueError(f"{source}: {key} holds non-finite or non-numeric entries")
        self.x_scaler_, self.y_scaler_ = (
            SavedScaler(*(arrays[f"{name}_{attr}"] for attr in ("xmin_", "xmax_", "gain_", "offset_")))
            for name in ("x", "y"))

    @classmethod
    def read(cls, path, source: str | None = None) -> SavedNetwork:
        """The network in the .npz at path, or in an open binary file (as `NARXNetwork.load` reads
        it, without torch); `source` names it in messages (default the path)."""
        with np.load(path if hasattr(path, "read") else Path(path), allow_pickle=False) as f:
            return cls({k: f[k] for k in f.files}, source=source or str(path))

    def to_network(self) -> NARXNetwork:
        """The `NARXNetwork` of these arrays (needs torch), bit-identical to `NARXNetwork.load` of the file."""
        net = self.__dict__.get("_network")
        if net is None:
            from bipedsym.learn.networks import NARXNetwork

            net = self.__dict__["_network"] = NARXNetwork.from_arrays(self.arrays, source=self.source)
        return net

    def __getattr__(self, name):  # only called for attributes not set above
        if name.startswith("__") or "arrays" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.to_network(), name)


class Surrogate:
    """The seven trained networks as a one-step model of the biped (the paper's use).

    `step(M, q_prev)` maps moments (N, 4) N m and previous coordinates (N, 7) to the predicted
    coordinates (N, 7). Each network sees the moments and its own coordinate only; `W1` (7 H, 11),
    `b1`, `W2` (7, 7 H), `b2` are the seven as one network on raw values x = [M, q_prev] (`_fused`),
    which `step` evaluates in NumPy and `free_run`/`rollout` in C (`bipedsym.learn.rollout_kernel`).
    """

    def __init__(self, networks: Mapping[str, NARXNetwork | SavedNetwork], meta: dict | None = None):
        missing = [c for c in COORDINATES if c not in networks]
        if missing:
            raise ValueError(f"surrogate lacks networks for {missing}")
        self.networks, self.meta = networks, meta or {}
        self._weights = [_weights(networks[c]) for c in COORDINATES]
        # The seven networks as one (`_fused`), so one step is a handful of array operations, not 7 x 10.
        self.W1, self.b1, self.W2, self.b2 = _fused(self._weights)
        self._W1T, self._W2T = self.W1.T.copy(), self.W2.T.copy()

    def step(self, M: ArrayLike, q_prev: ArrayLike) -> np.ndarray:
        """One step ahead: moments M (N, 4) N m and the previous coordinates q_prev (N, 7) -> q (N, 7).

        One fused evaluation of the seven networks: q = W2 tanh(W1 [M, q_prev] + b1) + b2 (`W1`, ...),
        the normalisation folded into the weights."""
        M = np.asarray(M, dtype=float)
        q_prev = np.asarray(q_prev, dtype=float)
        if M.size == 4 and q_prev.size == 7 and M.shape[-1] == 4 and q_prev.shape[-1] == 7 and M.ndim < 3 \
                and q_prev.ndim < 3:  # one row, (4,) and (7,) or (1, 4) and (1, 7): ~2 us less in 1-D
            x = np.concatenate((M.ravel(), q_prev.ravel()))
            z = np.dot(x, self._W1T)
            z += self.b1
            np.tanh(z, out=z)
            out = np.dot(z, self._W2T)
            out += self.b2
            return out[None]
        M, q_prev = np.atleast_2d(M), np.atleast_2d(q_prev)
        if M.ndim != 2 or q_prev.ndim != 2 or M.shape[-1] != 4 or q_prev.shape[-1] != 7 or \
                M.shape[0] != q_prev.shape[0]:
            raise ValueError(f"step needs M (N, 4) and q_prev (N, 7), got {M.shape} and {q_prev.shape}")
        return np.tanh(np.concatenate((M, q_prev), axis=1) @ self._W1T + self.b1) @ self._W2T + self.b2

    def to_casadi(self) -> Any:
        """The one-step model as a CasADi function surrogate_step(M[4], q_prev[7]) -> q[7] (SX,
        normalisation included), for optimal-control problems that use the networks in place of the
        physics."""
        import casadi as ca

        M, q_prev = ca.SX.sym("M", 4), ca.SX.sym("q_prev", 7)
        outs = []
        for j, (xs, W1, b1, w2, b2, ys) in enumerate(self._weights):
            x = ca.vertcat(M, q_prev[j])
            xn = (x - ca.DM(xs.offset_)) * ca.DM(xs.gain_) + xs.ymin  # MapMinMax.transform
            a = ca.tanh(ca.DM(W1) @ xn + ca.DM(b1))
            yn = ca.dot(ca.DM(w2), a) + float(b2)
            outs.append((yn - ys.ymin) / float(ys.gain_[0]) + float(ys.offset_[0]))  # inverse_transform
        return ca.Function("surrogate_step", [M, q_prev], [ca.vertcat(*outs)], ["M", "q_prev"], ["q"])

    def free_run(self, M: ArrayLike, q0: ArrayLike, *, backend: str = "auto") -> np.ndarray:
        """Feed the predictions back: q[k] = step(M[k], q[k-1]) from q0 (7,), for M (N, 4) -> (N, 7).

        `backend`: ``"auto"`` the whole run in one compiled call (`bipedsym.learn.rollout_kernel`; the
        NumPy loop, with a warning once, where no C compiler works), ``"c"`` only that, ``"numpy"``
        the loop over `step` (the reference)."""
        from bipedsym.learn.rollout_kernel import use_compiled

        compiled = use_compiled(backend)
        M = np.asarray(M, dtype=float)
        q0 = np.asarray(q0, dtype=float)
        if M.ndim != 2 or M.shape[1] != 4 or q0.shape != (7,):
            raise ValueError(f"free_run needs M (N, 4) and q0 (7,), got {M.shape} and {q0.shape}")
        if len(M) == 0:
            return np.empty((0, 7))
        if compiled:
            S = np.zeros((len(M) + 1, 11))  # rows [q, M]: q0 in row 0, M[k] in row k + 1
            S[0, :7] = q0
            S[1:, 7:] = M
            return self.compiled_rollout().run(S, [0], len(M))[0]
        out = np.empty((len(M), 7))
        prev = q0
        for k in range(len(M)):
            prev = self.step(M[k], prev)[0]
            out[k] = prev
        return out

    def compiled_rollout(self):
        """The seven fused networks as a `bipedsym.learn.rollout_kernel.CompiledRollout` on rows [q, M]
        (N, 11): built once per surrogate and kept (the compiled form `rollout` uses)."""
        kernel = _KERNELS.get(self)
        if kernel is None:
            from bipedsym.learn.rollout_kernel import CompiledRollout

            pos = np.arange(11)
            cols = np.r_[7:11, 0:7]  # x = [M[k], q[k-1]]
            lags = np.r_[np.zeros(4, int), np.ones(7, int)]
            kernel = _KERNELS[self] = CompiledRollout(self.W1, self.b1, self.W2, self.b2, n_state=7, mode="direct",
                                                      plain=(pos, cols, lags), width=11)
        return kernel

    # The API every model of `load_surrogate` offers (see `bipedsym.learn.state_model`).

    @property
    def inputs(self) -> tuple:
        """The paper's inputs of each network, `bipedsym.learn.evaluation.Input`s: M[k] (in-interval,
        the mean over the predicted sample) and the network's own coordinate at k-1 (causal)."""
        from bipedsym.learn.evaluation import SIGNALS, Input

        return (*(Input("M", m, 0) for m in SIGNALS["M"]), *(Input("q", c, 1) for c in COORDINATES))

    max_lag = 1

    def predict(self, data: WalkLike) -> np.ndarray:
        """One-step predictions (N, 7) aligned with ``data["q"]``: row k from M[k] and q[k-1]; row 0,
        which has no q[-1], NaN. `data`: any mapping or object with q and M (e.g. np.load of a data set)."""
        from bipedsym.learn.evaluation import walk_arrays

        a = walk_arrays(data, ("q", "M"))
        out = np.full_like(a["q"], np.nan)
        out[1:] = self.step(a["M"][1:], a["q"][:-1])
        return out

    def rollout(self, data: WalkLike, start: int, steps: int, *, backend: str = "auto") -> np.ndarray:
        """q[start+1 .. start+steps] (steps, 7) from the recorded q[start], each step fed the model's
        own prediction and the recorded M (`free_run`, `backend` as there)."""
        from bipedsym.learn.evaluation import check_span, walk_arrays

        a = walk_arrays(data, ("q", "M"))
        check_span(len(a["q"]), start, steps)
        return self.free_run(a["M"][start + 1:start + 1 + steps], a["q"][start], backend=backend)

    def rollouts(self, data: WalkLike, starts: ArrayLike, steps: int, *, backend: str = "auto") -> np.ndarray:
        """`rollout` from many starts at once, (len(starts), steps, 7): the data checked once and,
        compiled, every rollout in one C call (each the bits of its rollout alone)."""
        from bipedsym.learn.evaluation import check_spans, walk_arrays
        from bipedsym.learn.rollout_kernel import use_compiled

        compiled = use_compiled(backend)
        a = walk_arrays(data, ("q", "M"))
        starts = check_spans(len(a["q"]), starts, steps)
        if not starts:
            return np.empty((0, steps, 7))
        if compiled:  # rows [q, M]: a rollout from s reads q[s] and M[s + 1 ..], as free_run's rows
            return self.compiled_rollout().run(np.concatenate([a["q"], a["M"]], axis=1), starts, steps)
        return np.stack([self.free_run(a["M"][s + 1:s + 1 + steps], a["q"][s], backend="numpy") for s in starts])


def _fused(ws) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The seven networks (`_weights` each) as one on raw values, x = [M (4), q_prev (7)] (11,):
    q = W2 tanh(W1 x + b1) + b2, W1 (7 H, 11), W2 (7, 7 H) block-diagonal, the normalisers folded in.
    Network j's x_n = (x_j - o) g + ymin (MapMinMax) gives W1_j diag(g) and b1_j + W1_j (ymin - g o);
    its y = (y_n - ymin_y) / g_y + o_y gives w2_j / g_y and (b2_j - ymin_y) / g_y + o_y."""
    hs = [len(w[2]) for w in ws]
    W1, b1 = np.zeros((sum(hs), 11)), np.zeros(sum(hs))
    W2, b2 = np.zeros((len(ws), sum(hs))), np.zeros(len(ws))
    at = 0
    for j, (xs, w1, bb1, w2, bb2, ys) in enumerate(ws):
        h, g, o = hs[j], np.asarray(xs.gain_, dtype=float), np.asarray(xs.offset_, dtype=float)
        rows = slice(at, at + h)
        scaled = w1 * g  # (h, 5): columns M_0..M_3, then the network's own coordinate
        W1[rows, :4], W1[rows, 4 + j] = scaled[:, :4], scaled[:, 4]
        b1[rows] = bb1 + w1 @ (xs.ymin - g * o)
        gy = float(ys.gain_[0])
        W2[j, rows] = w2 / gy
        b2[j] = (float(bb2) - ys.ymin) / gy + float(ys.offset_[0])
        at += h
    return W1, b1, W2, b2


def _weights(net: NARXNetwork | SavedNetwork):
    """(x scaler, W1, b1, w2, b2, y scaler) as NumPy arrays for a fast forward pass."""
    if isinstance(net, SavedNetwork):
        theta = net.theta
    else:  # a NARXNetwork just trained (torch is loaded already)
        theta = np.concatenate([p.detach().numpy().ravel() for p in net.model_.parameters()])
    W1, b1, w2, b2 = MLPLayout(net.n_features_in_, int(net.n_hidden)).split(theta)
    return net.x_scaler_, W1, b1, w2, b2, net.y_scaler_


MANIFEST = "surrogate.json"


def save_models(folder: Path, networks: dict[str, NARXNetwork], meta: dict) -> Path:
    """The networks (one .npz each) and surrogate.json, which lists each file's SHA-256, under folder
    (`bipedsym._io.write_folder`: the model-folder format of the state models too)."""
    files = {f"{name}.npz": networks[name].to_npz() for name in COORDINATES}
    return _io.write_folder(folder, files, MANIFEST, meta)


#: The fields of surrogate.json that readers use, and what each must be where present (`save_models`'s
#: `meta`, from `bipedsym.pipeline.train`): a wrong type is a ValueError naming the file and the key.
MANIFEST_FIELDS = {
    "coordinates": ("a list of the coordinates' names", lambda v: v == list(COORDINATES)),
    "hidden": ("an integer >= 1 (hidden units per network)", lambda v: type(v) is int and v >= 1),
    "run_id": ("a string (the run's id)", lambda v: isinstance(v, str)),
    "sample_dt": ("a number > 0 (s)", lambda v: type(v) in (int, float) and 0 < v < math.inf),
    "version": ("a string", lambda v: isinstance(v, str)),
    "data": ("an integer or null (the data set's seed)", lambda v: v is None or type(v) is int),
    "train_samples": ("an integer >= 0", lambda v: type(v) is int and v >= 0),
    "test_samples": ("an integer >= 0", lambda v: type(v) is int and v >= 0),
}


def _read_manifest(folder: Path) -> tuple[bytes, dict]:
    """surrogate.json's bytes and fields, each field of `MANIFEST_FIELDS` checked (NaN and Infinity
    are refused when the JSON is parsed, `bipedsym._io.loads`)."""
    raw, meta = _io.read_manifest(folder, MANIFEST, what="surrogate")
    for key, (allowed, ok) in MANIFEST_FIELDS.items():
        if key in meta and not ok(meta[key]):
            expected = f" {list(COORDINATES)}" if key == "coordinates" else ""
            raise ValueError(f"{folder / MANIFEST}: {key} == {meta[key]!r}, must be {allowed}{expected}; the "
                             f"manifest was edited or damaged; run `make train` again")
    return raw, meta


def _load_network(folder: Path, name: str, meta: dict) -> SavedNetwork:
    """One network of a models folder, checked against the folder's manifest."""
    file = folder / name
    raw = _io.read_listed(folder, MANIFEST, meta, name, what="models")
    try:
        net = SavedNetwork.read(io.BytesIO(raw), source=str(file))
    except (ValueError, KeyError, TypeError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{file} is not a readable network ({exc}); run `make train` again") from None
    if net.n_features_in_ != 5 or int(net.n_hidden) != meta.get("hidden", net.n_hidden):
        raise ValueError(f"{file} is a {net.n_features_in_}-{net.n_hidden}-1 network; {folder / MANIFEST} describes "
                         f"5-{meta.get('hidden')}-1 networks")
    return net


class TrainedModel(Protocol):
    """What every model folder `load_surrogate` reads offers (the paper's networks, the state and
    rollout models): one-step predictions of q (N, 7) and rollouts (steps, 7) over a data set, and
    the map as a CasADi function."""

    def predict(self, data: WalkLike) -> np.ndarray: ...

    def rollout(self, data: WalkLike, start: int, steps: int, *, backend: str = "auto") -> np.ndarray: ...

    def to_casadi(self) -> Any: ...


def load_surrogate(path: str | Path) -> TrainedModel:
    """Any model folder `make train` writes, loaded: results/models (the paper's seven networks,
    a `Surrogate`), results/state_model and results/state_model_causal
    (`bipedsym.learn.state_model.StateModel`) or results/rollout_model
    (`bipedsym.learn.rollout_model.RolloutModel`), or results/neural_sim (a
    `bipedsym.learn.neural_sim.NeuralSimulator`: no predict; it is a simulator's dynamics,
    ``simulate(..., dynamics=model)``). Every other one offers ``predict(data) -> (N, 7)``,
    ``rollout(data, start, steps) -> (steps, 7)``, ``inputs`` and ``to_casadi()``; ``data`` a
    walking data set (``np.load("data/walk.npz")``: t, q, qd, M, F, contact, and the terrain's
    points, which the state and rollout models read for the tips' heights above the ground). Only
    the state and rollout models need torch to load.

    The paper's networks (results/models):

    Refuses, with a ValueError naming the file, a folder that lacks a network, holds one that does
    not load, or one whose SHA-256 differs from what surrogate.json records (from another run).
    A run of `make train` finishing meanwhile waits until the networks are read; a folder replaced
    by other means while it is read is read again.
    """
    path = Path(path)
    manifest = path / "state_model.json"
    if manifest.is_file():
        check_in_set(path, manifest.name)
        return _load_model_folder(manifest)
    if (path / "neural_sim.json").is_file():  # results/neural_sim: a dynamics step, not a predictor
        from bipedsym.learn.neural_sim import NeuralSimulator

        return NeuralSimulator.load(path)  # type: ignore[return-value]
    for _ in range(3):
        with _io.reading(path.parent):  # `make train` moving a new set in waits for this read
            surrogate = load_surrogate_once(path)
            if surrogate is not None:
                check_in_set(path, MANIFEST)
        if surrogate is not None:
            return surrogate
    raise ValueError(f"{path / 'surrogate.json'} kept changing while the networks were read (something other "
                     f"than `make train` writing {path}?); try again")


#: The file of a `make train` result set that records the SHA-256 of the set's other files, the
#: models folders' manifests among them (`bipedsym.pipeline.train.write_results`), beside them.
SET_RECORD = "metrics.json"


def check_in_set(folder: Path, manifest: str) -> None:
    """Refuse a model folder of a result set whose manifest is not the one the set records: where
    folder/../metrics.json lists ``{folder name}/{manifest}``, the manifest's SHA-256 must be the one
    listed (a ValueError naming both files: models of one run beside the metrics of another). A
    folder no set record lists (saved on its own, or renamed) is not checked here."""
    record = folder.parent / SET_RECORD
    try:
        text = record.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return
    try:
        metrics = _io.loads(text)
    except ValueError as exc:
        raise ValueError(f"{record} is not valid JSON ({exc}): the result set {folder} belongs to is damaged; "
                         f"run `make train` again") from None
    meta = metrics.get("meta") if isinstance(metrics, dict) else None
    files = meta.get(_io.FOLDER_FILES) if isinstance(meta, dict) else None
    key = f"{folder.name}/{manifest}"
    if not isinstance(files, dict) or key not in files:
        return
    try:
        digest = _io.file_sha256(folder / manifest)
    except FileNotFoundError:
        return  # the folder's own reader reports it
    if digest != files[key]:
        raise ValueError(f"{folder / manifest} is not the one {record} records (its SHA-256 differs): {folder.name}/ "
                         f"and {SET_RECORD} come from different runs (a copy by hand, or a move-in cut short by "
                         f"another tool); run `make train` again")


def _load_model_folder(manifest: Path):
    """The state or rollout model whose folder holds `manifest`, by the format it records."""
    try:
        fmt = json.loads(manifest.read_text()).get("format")
    except (ValueError, AttributeError) as exc:
        raise ValueError(f"{manifest} is not a JSON object ({exc}); run `make train` again") from None
    family = fmt.split("/")[0] if isinstance(fmt, str) else None
    if family == "bipedsym.StateModel":  # its `load` names the versions it reads
        from bipedsym.learn.state_model import StateModel

        return StateModel.load(manifest.parent)
    if family == "bipedsym.RolloutModel":
        from bipedsym.learn.rollout_model import RolloutModel

        return RolloutModel.load(manifest.parent)
    raise ValueError(f"{manifest} records format {fmt!r}, expected a bipedsym.StateModel or bipedsym.RolloutModel "
                     f"folder")


def load_surrogate_once(path: Path) -> Surrogate | None:
    """The surrogate under path, or None when surrogate.json changed while the networks were read."""
    manifest = path / MANIFEST

    def unchanged(raw: bytes) -> bool:
        try:
            return manifest.read_bytes() == raw
        except FileNotFoundError:  # models/ is being replaced this instant
            return False

    raw, meta = _read_manifest(path)
    try:
        nets = {c: _load_network(path, f"{c}.npz", meta) for c in COORDINATES}
    except ValueError:
        if not unchanged(raw):
            return None
        raise
    return Surrogate(nets, meta) if unchanged(raw) else None
