"""Physics baselines for the one-step table (issue #11, part 3): the generated equations of motion
with known parameters, and a grey box (that physics plus small residual networks).

`PhysicsModel` predicts q[k] from the recorded state at k-1 by integrating A(q) q'' = b(q, q', M, F)
(`bipedsym.model.accelerations`, paper Eq. 4) over one sample with classical RK4 in `n_sub`
substeps (the data set's own step, ``meta["step_dt"]``: 10 of 0.5 ms per 5 ms sample), the inputs
held over the sample:

``"in_interval"``
    M[k], F[k]: the means over the very interval being predicted (`bipedsym.sim.run`). Exact for
    moments held over the sample; a tip force is a stiff spring-damper, so its mean over a
    touch-down sample stands in for a force that rises and falls within it.
``"causal"``
    M[k-1], F[k-1]: the previous interval's means, known before sample k (a strictly causal
    predictor, as a simulator choosing its inputs would have).

Held over the sample, the mean of a force gives the right impulse but not the right path: the
predictions are very close where contact is steady and limited at touch-downs.

`GreyBoxModel` adds to the physics' step one small tanh network per state coordinate
(`bipedsym.learn.networks.NARXNetwork`, LM-trained; 14 networks for q and q'), predicting the
physics' one-step error from the physics' own inputs (the five angles and q' at k-1, M and F of
the variant's lag; x0 and y0 left out, as in `bipedsym.learn.state_model`):

    q[k]  = phi_q(q[k-1], q'[k-1], M, F)  + r_q(x[k])
    q'[k] = phi_qd(q[k-1], q'[k-1], M, F) + r_qd(x[k])

Both follow the model API of `bipedsym.learn.state_model` (``predict``, ``predict_state``,
``rollout``, ``rollout_state``, ``inputs``, ``to_casadi``); ``data`` is any mapping or object
with t (N,) s, q, qd (N, 7), M (N, 4) N m, F (N, 4) N, and optionally ``meta`` (its "params" and
"step_dt" are used when the model is not told them).

Saved forms (`bipedsym._io.write_folder`, the project's model-folder format): `PhysicsModel.save`
writes ``physics_model.json`` (format `PHYSICS_FORMAT`, the robot by name, variant, substeps, sample
period); `GreyBoxModel.save` writes ``networks.npz`` (each residual network's theta and normalisers) and
``grey_box.json`` (format `GREY_BOX_FORMAT`, settings, dt, substeps, robot, the SHA-256 of the
weights); `load` reads either folder back (`PhysicsModel.load`, `GreyBoxModel.load`, or `load` for
both), and `PhysicsModel.from_identified` makes the physics of the parameters `make train`
identified (``results/identified.json``).
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from bipedsym import __version__, _io
from bipedsym.learn.evaluation import COORDINATES, SIGNALS, Input, WalkLike, check_spans, walk_arrays
from bipedsym.learn.features import group_name
from bipedsym.learn.folders import SCALER_FIELDS
from bipedsym.learn.fused import FusedNetwork, joint_weights
from bipedsym.learn.state_model import OUTPUTS
from bipedsym.learn.training import run_jobs
from bipedsym.model import backends
from bipedsym.model.ops import CasadiOps, NumpyOps
from bipedsym.model.params import Params
from bipedsym.sim.integrators import RK4
from bipedsym.sim.run import SAMPLE_DT

ANGLES = COORDINATES[2:]
#: The input lag of M and F per variant (the state always enters at lag 1).
VARIANTS = {"in_interval": 0, "causal": 1}
_DEFAULT_SUBSTEPS = 10
#: The saved forms' manifests and formats (`PhysicsModel.save`, `GreyBoxModel.save`).
PHYSICS_MANIFEST, PHYSICS_FORMAT = "physics_model.json", "bipedsym.PhysicsModel/1"
GREY_BOX_MANIFEST, GREY_BOX_FORMAT, GREY_BOX_WEIGHTS = "grey_box.json", "bipedsym.GreyBoxModel/1", "networks.npz"
#: The estimates of results/identified.json that `PhysicsModel.from_identified` reads.
IDENTIFIED_FITS = ("noise_free", "noisy")


def _physics_inputs(lag: int) -> tuple[Input, ...]:
    return (tuple(Input("q", c, 1) for c in SIGNALS["q"]) + tuple(Input("qd", c, 1) for c in SIGNALS["qd"])
            + tuple(Input("M", c, lag) for c in SIGNALS["M"]) + tuple(Input("F", c, lag) for c in SIGNALS["F"]))


def _meta(data) -> Mapping:
    meta = getattr(data, "meta", None)
    if meta is None and hasattr(data, "keys") and "meta" in data.keys():
        meta = data["meta"]
    if isinstance(meta, np.ndarray) and meta.shape == ():  # np.load of an object entry
        meta = meta.item()
    return meta if isinstance(meta, Mapping) else {}


def _check_int(name: str, v, lo: int = 1) -> None:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
        raise ValueError(f"{name} == {v!r}, must be an integer >= {lo}")


class PhysicsModel:
    """One-step predictions from the equations of motion with known parameters, RK4 over a sample.

    Parameters
    ----------
    params : Params, array (13,), or None
        The robot; None: the one the data records (``data.meta["params"]``), else `Params()`.
    variant : {"in_interval", "causal"}
        M, F held over sample k: their means M[k], F[k] ("in_interval") or M[k-1], F[k-1] ("causal").
    n_sub : int or None
        RK4 substeps per sample; None: sample_dt / ``meta["step_dt"]`` of the data, else
        `_DEFAULT_SUBSTEPS` (10).
    dt : float or None
        The sample period the model is for, s: data sampled otherwise is refused, and `save`
        records it (the step `bipedsym export` writes); None: any data's own period.

    Nothing is fitted: the model predicts from any evenly sampled data set (of period `dt` if given).
    """

    def __init__(self, params: Params | ArrayLike | None = None, *, variant: str = "in_interval",
                 n_sub: int | None = None, dt: float | None = None):
        if variant not in VARIANTS:
            raise ValueError(f"variant == {variant!r}, must be one of {list(VARIANTS)}")
        if n_sub is not None:
            _check_int("n_sub", n_sub)
        if dt is not None and (isinstance(dt, bool) or not isinstance(dt, int | float | np.floating)
                               or not (math.isfinite(dt) and dt > 0)):
            raise ValueError(f"dt == {dt!r}, must be None or the sample period, a finite number > 0 s")
        self.dt = None if dt is None else float(dt)
        if params is not None and not isinstance(params, Params):
            a = np.asarray(params, dtype=float)
            if a.shape != (len(Params.names()),) or not np.all(np.isfinite(a)):
                raise ValueError(f"params must be a Params or a finite array of {len(Params.names())} values in the "
                                 f"order {list(Params.names())}, got {params!r}")
        self.params = params
        self.variant = variant
        self.n_sub = n_sub
        self.source_: dict = {}  # where the parameters came from (`from_identified`), as `save` records it

    # -- inputs -------------------------------------------------------------------------------------

    @property
    def input_lag(self) -> int:
        """Lag of the held M and F: 0 (in-interval means) or 1 (causal)."""
        return VARIANTS[self.variant]

    @property
    def inputs(self) -> tuple[Input, ...]:
        """q and q' at k-1 and M, F at k ("in_interval": not causal) or k-1 ("causal")."""
        return _physics_inputs(self.input_lag)

    @property
    def max_lag(self) -> int:
        """The first predicted row: 1 (both variants reach one sample back)."""
        return 1

    # -- data ---------------------------------------------------------------------------------------

    def robot(self, data: WalkLike | None = None) -> np.ndarray:
        """The parameter vector (13,) used on `data`."""
        p = self.params
        if p is None:
            recorded = _meta(data).get("params") if data is not None else None
            p = Params(**recorded) if recorded else Params()
        return p.as_array() if isinstance(p, Params) else np.asarray(p, dtype=float)

    def _arrays(self, data) -> tuple[dict[str, np.ndarray], float, int]:
        arrays = walk_arrays(data, ("t", "q", "qd", "M", "F"))
        n = len(arrays["t"])
        if n < 2:
            raise ValueError(f"data has {n} samples; a one-step prediction needs at least 2")
        steps = np.diff(arrays["t"])
        dt = float(np.median(steps))
        if not dt > 0 or np.max(np.abs(steps - dt)) > 1e-6 * dt + 1e-12:
            raise ValueError(f"data['t'] must be evenly spaced and increasing, got steps from {steps.min()!r} to "
                             f"{steps.max()!r} s")
        if self.dt is not None and abs(dt - self.dt) > 1e-9:
            raise ValueError(f"data is sampled every {dt:.6g} s, the model is for dt == {self.dt!r} s")
        n_sub = self.n_sub
        if n_sub is None:
            step_dt = _meta(data).get("step_dt")
            n_sub = _DEFAULT_SUBSTEPS if not step_dt else max(1, int(round(dt / float(step_dt))))
        return arrays, dt, int(n_sub)

    # -- the step -----------------------------------------------------------------------------------

    @staticmethod
    def integrate(q, qd, M, F, robot, dt: float, n_sub: int) -> tuple[np.ndarray, np.ndarray]:
        """RK4 over dt in n_sub substeps with M (n, 4), F (n, 4) held; q, qd (n, 7); returns q, q'
        at the end, (n, 7). Batched over the rows; inputs are not checked (the inner step). The
        simulator's own tableau (`bipedsym.sim.integrators.RK4`) on the state x = [q, q'] (n, 14).
        A row that diverges within the sample (held moments and forces a state cannot bear, as at a
        fall's end) comes back non-finite, without NumPy's overflow warnings: the callers mark it
        (`predict_state`: NaN, no prediction; `rollout_state`: diverged from that step on)."""
        A_of, b_of = backends.numpy_function("mass_matrix"), backends.numpy_function("rhs")

        def f(x):
            q, qd = x[..., :7], x[..., 7:]
            qdd = np.linalg.solve(A_of(q, robot), b_of(q, qd, M, F, robot)[..., None])[..., 0]
            return np.concatenate([qd, qdd], axis=-1), 0.0

        x = np.concatenate([q, qd], axis=-1)
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(n_sub):
                x, _ = RK4.step(NumpyOps, f, x, dt / n_sub)
        return x[..., :7], x[..., 7:]

    def _step_rows(self, arrays, k, robot, dt, n_sub):
        lag = self.input_lag
        return self.integrate(arrays["q"][k - 1], arrays["qd"][k - 1], arrays["M"][k - lag], arrays["F"][k - lag],
                              robot, dt, n_sub)

    # -- prediction ---------------------------------------------------------------------------------

    def predict_state(self, data: WalkLike) -> np.ndarray:
        """One-step predictions of (q, q'), (N, 14), aligned with the data's rows; NaN in row 0 and
        in the rows whose step diverged (`integrate`; the evaluation counts the rows it scores)."""
        arrays, dt, n_sub = self._arrays(data)
        k = np.arange(1, len(arrays["t"]))
        q, qd = self._step_rows(arrays, k, self.robot(data), dt, n_sub)
        out = np.full((len(arrays["t"]), 14), np.nan)
        out[k, :7], out[k, 7:] = q, qd
        out[~np.all(np.isfinite(out), axis=1)] = np.nan  # diverged: no prediction, never an infinity
        return out

    def predict(self, data: WalkLike) -> np.ndarray:
        """One-step predictions of q, (N, 7) m and rad, aligned with ``data["q"]``; NaN in row 0."""
        return self.predict_state(data)[:, :7]

    def rollout_state(self, data: WalkLike, start: int, steps: int) -> np.ndarray:
        """(q, q') of samples start+1 .. start+steps, (steps, 14): from the recorded state at
        `start`, each step fed the model's own state and the recorded M and F; NaN from the step
        on which it diverges (a non-finite state)."""
        return self.rollouts_state(data, [start], steps)[0]

    def rollouts_state(self, data: WalkLike, starts: ArrayLike, steps: int) -> np.ndarray:
        """`rollout_state` from many starts at once, (len(starts), steps, 14): the rollouts advanced
        side by side, one batched RK4 per step (the same operations, row by row, as one rollout: the
        same bits for the physics; the grey box's residual networks to rounding, BLAS summing a batch
        in its own order); one that diverges is NaN from that step on while the others go on."""
        arrays, dt, n_sub = self._arrays(data)
        starts = np.array(check_spans(len(arrays["t"]), starts, steps), dtype=np.int64)
        robot, lag = self.robot(data), self.input_lag
        q, qd = arrays["q"][starts], arrays["qd"][starts]
        out = np.full((len(starts), steps, 14), np.nan)
        alive = np.arange(len(starts))
        with np.errstate(over="ignore", invalid="ignore"):
            for i in range(steps):
                q, qd = self._next(q, qd, arrays, starts[alive] + 1 + i, lag, robot, dt, n_sub)
                ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(qd), axis=1)
                alive, q, qd = alive[ok], q[ok], qd[ok]  # diverged: NaN from here on (evaluate counts none)
                out[alive, i, :7], out[alive, i, 7:] = q, qd
                if not len(alive):
                    break
        return out

    def _next(self, q, qd, arrays, k, lag, robot, dt, n_sub):
        """The state after the samples k (n,) from q, qd (n, 7), driven by the recorded inputs."""
        return self.integrate(q, qd, arrays["M"][k - lag], arrays["F"][k - lag], robot, dt, n_sub)

    def rollout(self, data: WalkLike, start: int, steps: int) -> np.ndarray:
        """q[start+1 .. start+steps], (steps, 7), fed back (see `rollout_state`)."""
        return self.rollout_state(data, start, steps)[:, :7]

    def rollouts(self, data: WalkLike, starts: ArrayLike, steps: int) -> np.ndarray:
        """`rollout` from many starts at once, (len(starts), steps, 7) (see `rollouts_state`)."""
        return self.rollouts_state(data, starts, steps)[:, :, :7]

    # -- files --------------------------------------------------------------------------------------

    def manifest(self) -> dict:
        """What `save` writes as physics_model.json (less its files' hashes): format, the robot by name
        (None: the data's), variant, substeps, sample period dt (s; None: the data's)."""
        robot = None if self.params is None else dict(zip(Params.names(), self.robot().tolist(), strict=True))
        return {"format": PHYSICS_FORMAT, "version": __version__, "variant": self.variant, "n_sub": self.n_sub,
                "dt": self.dt, "params": robot, **self.source_}

    def step_settings(self) -> tuple[float, int]:
        """(dt s, substeps) of the model's one step without data, as `bipedsym export` writes it: the
        model's `dt` and `n_sub` (None: `_DEFAULT_SUBSTEPS`). A ValueError when the model has no dt
        (it predicts at any data's period; no step of its own): make it with PhysicsModel(..., dt=...)."""
        if self.dt is None:
            raise ValueError(f"this {type(self).__name__} has no sample period (dt == None: it takes the data's), "
                             f"so it has no step of its own to export; make it with PhysicsModel(..., dt=...) and "
                             f"save it again")
        return self.dt, int(self.n_sub or _DEFAULT_SUBSTEPS)

    def save(self, folder: str | Path) -> Path:
        """Write the model into `folder` as physics_model.json (`bipedsym._io.write_folder`); returns its path."""
        return _io.write_folder(folder, {}, PHYSICS_MANIFEST, self.manifest())

    @classmethod
    def load(cls, folder) -> PhysicsModel:
        """The model `save` wrote; a ValueError naming the file for another format or a damaged entry."""
        meta = _manifest(folder, PHYSICS_MANIFEST, PHYSICS_FORMAT, "physics model")
        where = Path(folder) / PHYSICS_MANIFEST
        params = None if meta.get("params") is None else _robot(meta["params"], where)
        model = cls(params, variant=_variant(meta, where),
                    n_sub=_substeps(meta.get("n_sub"), where, allow_none=True), dt=_sample_dt(meta.get("dt"), where))
        model.source_ = {k: meta[k] for k in ("identified_from", "fit") if k in meta}
        return model

    @classmethod
    def from_identified(cls, path, *, fit: str = "noise_free", variant: str = "in_interval",
                        n_sub: int | None = _DEFAULT_SUBSTEPS, dt: float | None = SAMPLE_DT) -> PhysicsModel:
        """The physics of the body parameters `make train` identified: results/identified.json (`path`,
        `bipedsym.model.identify.report`), its `fit` ("noise_free" or "noisy") estimates, the
        parameters it did not identify at their known values (the file's own "params" table); its sample
        period `dt` s (default the data set's, `bipedsym.sim.run.SAMPLE_DT`: the file records none)."""
        path = Path(path)
        if fit not in IDENTIFIED_FITS:
            raise ValueError(f"fit == {fit!r}, must be one of {list(IDENTIFIED_FITS)}")
        try:
            report = _io.loads(path.read_bytes())
        except FileNotFoundError:
            raise FileNotFoundError(f"no identified parameters at {str(path)!r}; run `make train`") from None
        except ValueError as exc:
            raise ValueError(f"{path} is not valid JSON ({exc}); run `make train` again") from None
        entry = report.get(fit) if isinstance(report, dict) else None
        params = entry.get("params") if isinstance(entry, dict) else None
        if not isinstance(params, dict):
            error = entry.get("error") if isinstance(entry, dict) else None
            raise ValueError(f"{path} holds no identified parameters for {fit!r}"
                             + (f" ({error})" if error else "") + "; run `make train` again")
        model = cls(_robot(params, path), variant=variant, n_sub=n_sub, dt=dt)
        model.source_ = {"identified_from": path.name, "fit": fit}
        return model

    # -- CasADi -------------------------------------------------------------------------------------

    def to_casadi(self, *, dt: float | None = None, n_sub: int | None = None, params=None, sx: bool = False):
        """The step as a CasADi function ``physics_model_step``: inputs ``q_km1`` (7), ``qd_km1`` (7),
        ``M_k``, ``F_k`` (4; ``M_km1``, ``F_km1`` for "causal"), outputs ``q_k``, ``qd_k`` (7): the
        same RK4 on the generated CasADi functions (`bipedsym.model.backends.casadi_function`) over
        `dt` s (None: the model's `dt`, else `bipedsym.sim.run.SAMPLE_DT`) in `n_sub` substeps (None:
        the model's, else `_DEFAULT_SUBSTEPS`), the robot's parameters `params` (default the model's,
        else `Params()`) built in. sx=True: an SX function, each solve written out in scalar operations
        by CasADi's SX solve (what `bipedsym.pipeline.onnx_graph` translates; large), else MX."""
        import casadi as ca

        dt = float(dt or self.dt or SAMPLE_DT)
        n_sub = int(n_sub or self.n_sub or _DEFAULT_SUBSTEPS)
        robot = ca.DM(self.robot() if params is None else PhysicsModel(params).robot())
        A_of, b_of = backends.casadi_function("mass_matrix"), backends.casadi_function("rhs")
        sym: Any = ca.SX.sym if sx else ca.MX.sym  # SX or MX throughout (casadi's stubs type the two apart)
        q0, v0 = sym("q", 7), sym("qd", 7)
        M, F = sym("M", 4), sym("F", 4)

        def f(x):
            return ca.vertcat(x[7:], ca.solve(A_of(x[:7], robot), b_of(x[:7], x[7:], M, F, robot))), 0.0

        x = ca.vertcat(q0, v0)
        for _ in range(n_sub):
            x, _ = RK4.step(CasadiOps, f, x, float(dt) / n_sub)  # the same tableau as integrate's
        q, qd = x[:7], x[7:]
        lag = self.input_lag
        names = ["q_km1", "qd_km1", group_name("M", lag), group_name("F", lag)]
        return ca.Function("physics_model_step", [q0, v0, M, F], [q, qd], names, ["q_k", "qd_k"])


class GreyBoxModel(PhysicsModel):
    """`PhysicsModel` plus one small LM-trained tanh network per state coordinate for its error.

    Parameters
    ----------
    params, variant, n_sub : as `PhysicsModel`.
    hidden : int >= 1
        Hidden neurons of each of the 14 residual networks.
    n_restarts, max_epochs, max_fail, val_fraction, split, seed, backend : `NARXNetwork` settings.
    train_window : (lo, hi) in s, or None
        Training rows: target time in (lo, hi] (default 20-60 s, the paper's split); None: all.

    Attributes
    ----------
    nets_ : list of dict, per output (`bipedsym.learn.state_model.OUTPUTS`): "hidden", "theta",
        the normalisers, "val_loss", "epochs", "stop_reason".
    dt_, n_sub_, robot_ : the sample interval (s), substeps and robot (13,) of the training data.
    fit_time_s_ : float
    """

    def __init__(self, params: Params | ArrayLike | None = None, *, variant: str = "in_interval",
                 n_sub: int | None = None, hidden: int = 7,
                 n_restarts: int = 1, max_epochs: int = 100, max_fail: int = 6, val_fraction: float = 0.15,
                 split: str = "random", train_window: tuple[float, float] | None = (20.0, 60.0), seed: int = 0,
                 backend: str = "auto"):
        super().__init__(params, variant=variant, n_sub=n_sub)
        for name, v in (("hidden", hidden), ("n_restarts", n_restarts), ("max_epochs", max_epochs),
                        ("max_fail", max_fail)):
            _check_int(name, v)
        if not 0 < val_fraction < 1:
            raise ValueError(f"val_fraction == {val_fraction!r}, must be in (0, 1)")
        if train_window is not None:
            lo, hi = (float(v) for v in train_window)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"train_window == {train_window!r}, must be None or (lo, hi) s with lo < hi")
            train_window = (lo, hi)
        self.hidden, self.n_restarts, self.max_epochs, self.max_fail = hidden, n_restarts, max_epochs, max_fail
        self.val_fraction, self.split, self.train_window, self.seed = val_fraction, split, train_window, seed
        self.backend = backend

    @property
    def network_inputs(self) -> tuple[Input, ...]:
        """The residual networks' inputs: the five angles and q' at k-1, M and F at the variant's lag."""
        lag = self.input_lag
        return (tuple(Input("q", c, 1) for c in ANGLES) + tuple(Input("qd", c, 1) for c in SIGNALS["qd"])
                + tuple(Input("M", c, lag) for c in SIGNALS["M"]) + tuple(Input("F", c, lag) for c in SIGNALS["F"]))

    def _features(self, q, qd, M, F) -> np.ndarray:
        return np.concatenate([q[:, 2:], qd, M, F], axis=1)

    def _rows_features(self, arrays, k):
        lag = self.input_lag
        return self._features(arrays["q"][k - 1], arrays["qd"][k - 1], arrays["M"][k - lag], arrays["F"][k - lag])

    # -- training -----------------------------------------------------------------------------------

    def fit(self, data: WalkLike, *, workers: int = 1) -> GreyBoxModel:
        """Train the 14 residual networks on the physics' one-step errors of rows in `train_window`."""
        from bipedsym.learn.networks import NARXNetwork

        t0 = time.perf_counter()
        arrays, dt, n_sub = self._arrays(data)
        robot = self.robot(data)
        k = np.arange(1, len(arrays["t"]))
        if self.train_window is not None:
            t = arrays["t"][k]
            k = k[(t > self.train_window[0] + 1e-6) & (t <= self.train_window[1] + 1e-6)]
        X = self._rows_features(arrays, k)
        if len(k) < 10 * X.shape[1]:
            raise ValueError(f"train_window == {self.train_window!r} holds {len(k)} rows of the data; need at least "
                             f"{10 * X.shape[1]} for {X.shape[1]} inputs")
        q, qd = self._step_rows(arrays, k, robot, dt, n_sub)
        Y = np.concatenate([arrays["q"][k] - q, arrays["qd"][k] - qd], axis=1)
        ests, jobs, counts = [], [], []
        for n in range(len(OUTPUTS)):
            est = NARXNetwork(n_hidden=int(self.hidden), n_restarts=int(self.n_restarts), seed=self.seed + n,
                              max_epochs=int(self.max_epochs), max_fail=int(self.max_fail),
                              val_fraction=self.val_fraction, split=self.split, backend=self.backend)
            mine = est.restart_jobs(X, Y[:, n])
            ests.append(est)
            counts.append(len(mine))
            jobs += mine
        results = run_jobs(jobs, workers)
        at, self.nets_ = 0, []
        for name, est, c in zip(OUTPUTS, ests, counts, strict=True):
            est.set_restarts(jobs[at:at + c], results[at:at + c])
            at += c
            theta = np.concatenate([p.detach().numpy().ravel() for p in est.model_.parameters()])
            net = {"name": name, "hidden": int(self.hidden), "theta": theta, "val_loss": est.result_.val_loss,
                   "epochs": est.result_.n_epochs, "stop_reason": est.result_.stop_reason}
            for side, sc in (("x", est.x_scaler_), ("y", est.y_scaler_)):
                for attr in SCALER_FIELDS:
                    net[f"{side}_{attr}"] = np.asarray(getattr(sc, attr), dtype=float)
            self.nets_.append(net)
        self._fused = FusedNetwork(joint_weights(self.nets_))
        self.dt_, self.n_sub_, self.robot_ = dt, n_sub, robot
        self.n_train_rows_ = int(len(k))
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _fitted(self) -> None:
        if not hasattr(self, "_fused"):
            raise RuntimeError("GreyBoxModel is not fitted yet; call fit(data) first")

    def residual_increments(self, q, qd, M, F) -> np.ndarray:
        """The residual networks' correction to the physics' step, (N, 14) [of q (7), of q' (7)], for rows
        of the step's start q, qd (N, 7), rad, m and their rates, and the interval's M (N, 4), N m, and
        F (N, 4), N (the rows' own lag, `input_lag`): what `step` adds to `PhysicsModel.integrate`."""
        self._fitted()
        return self._fused(self._features(q, qd, M, F))

    def _arrays(self, data):
        arrays, dt, n_sub = super()._arrays(data)
        if hasattr(self, "dt_"):
            if abs(dt - self.dt_) > 1e-9:
                raise ValueError(f"data is sampled every {dt!r} s, the model was trained at {self.dt_!r} s")
            n_sub = self.n_sub_
        return arrays, dt, n_sub

    def robot(self, data: WalkLike | None = None) -> np.ndarray:
        if hasattr(self, "robot_"):
            recorded = _meta(data).get("params") if data is not None and self.params is None else None
            if recorded and not np.allclose(Params(**recorded).as_array(), self.robot_, rtol=1e-12, atol=0):
                raise ValueError(f"data records a robot {recorded} other than the one the model was trained for "
                                 f"({self.robot_.tolist()})")
            return self.robot_
        return super().robot(data)

    # -- prediction ---------------------------------------------------------------------------------

    def _step_rows(self, arrays, k, robot, dt, n_sub):
        q, qd = super()._step_rows(arrays, k, robot, dt, n_sub)
        if not hasattr(self, "_fused"):  # fit: the physics alone
            return q, qd
        d = self._fused(self._rows_features(arrays, k))
        return q + d[:, :7], qd + d[:, 7:]

    def predict_state(self, data: WalkLike) -> np.ndarray:
        self._fitted()
        return super().predict_state(data)

    def rollouts_state(self, data: WalkLike, starts: ArrayLike, steps: int) -> np.ndarray:
        self._fitted()
        return super().rollouts_state(data, starts, steps)

    def _next(self, q, qd, arrays, k, lag, robot, dt, n_sub):
        x = self._features(q, qd, arrays["M"][k - lag], arrays["F"][k - lag])
        qn, qdn = super()._next(q, qd, arrays, k, lag, robot, dt, n_sub)
        d = self._fused(x)
        return qn + d[:, :7], qdn + d[:, 7:]

    # -- files --------------------------------------------------------------------------------------

    def get_params(self, deep: bool = True) -> dict:
        """The settings `__init__` takes (the robot aside) as it keeps them, by name, sorted (the
        state models' `get_params`, scikit-learn's sense; `train_window` a tuple); `deep` is
        accepted for scikit-learn. `resolved_params` gives them as `save` records them."""
        return {name: getattr(self, name) for name in sorted(self.resolved_params())}

    def resolved_params(self) -> dict:
        """The settings `__init__` takes (the robot aside) as `save` records them in grey_box.json's
        "params" (`train_window` a list) and `load` gives them back to the constructor."""
        return {"variant": self.variant, "n_sub": self.n_sub, "hidden": self.hidden, "n_restarts": self.n_restarts,
                "max_epochs": self.max_epochs, "max_fail": self.max_fail, "val_fraction": self.val_fraction,
                "split": self.split, "train_window": None if self.train_window is None else list(self.train_window),
                "seed": self.seed, "backend": self.backend}

    def save(self, folder: str | Path) -> Path:
        """Write the fitted model into `folder`: networks.npz (each residual network's theta and
        normalisers, float64) and grey_box.json (settings, dt, substeps, robot, per-network hidden
        size and validation loss, the weights' SHA-256), manifest last (`bipedsym._io.write_folder`)."""
        self._fitted()
        arrays = {f"{net['name']}/{key}": np.asarray(v, dtype=float) for net in self.nets_ for key, v in net.items()
                  if key == "theta" or key.startswith(("x_", "y_"))}
        networks = [{k: v for k, v in net.items() if k != "theta" and not k.startswith(("x_", "y_"))}
                    for net in self.nets_]
        manifest = {"format": GREY_BOX_FORMAT, "version": __version__, "params": self.resolved_params(),
                    "inputs": [i.as_dict() for i in self.network_inputs], "outputs": list(OUTPUTS), "dt": self.dt_,
                    "substeps": self.n_sub_, "robot": dict(zip(Params.names(), self.robot_.tolist(), strict=True)),
                    "networks": networks, "n_train_rows": getattr(self, "n_train_rows_", None),
                    "fit_time_s": getattr(self, "fit_time_s_", None)}
        return _io.write_folder(folder, {GREY_BOX_WEIGHTS: _io.npz_bytes(**arrays)}, GREY_BOX_MANIFEST, manifest)

    @classmethod
    def load(cls, folder) -> GreyBoxModel:
        """The model `save` wrote; it predicts bit-identically. A ValueError naming the file for another
        format, damaged entries, or weights other than those the manifest lists."""
        meta = _manifest(folder, GREY_BOX_MANIFEST, GREY_BOX_FORMAT, "grey box")
        where, wpath = Path(folder) / GREY_BOX_MANIFEST, Path(folder) / GREY_BOX_WEIGHTS
        settings = meta.get("params")
        if not isinstance(settings, dict):
            raise ValueError(f"{where}: params == {settings!r}, expected a table; {_REMEDY}")
        try:
            model = cls(None, **settings)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where} records settings this version refuses ({exc}); {_REMEDY}") from None
        if meta.get("inputs") != [i.as_dict() for i in model.network_inputs] or meta.get("outputs") != list(OUTPUTS):
            raise ValueError(f"{where} lists inputs or outputs other than this version's; {_REMEDY}")
        dt = meta.get("dt")
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"{where}: dt == {dt!r}, must be the sample period, a finite number > 0 s; {_REMEDY}")
        robot = _robot(meta.get("robot"), where).as_array()
        n_sub = _substeps(meta.get("substeps"), where)
        raw = _io.read_listed(folder, GREY_BOX_MANIFEST, meta, GREY_BOX_WEIGHTS, what="grey box", remedy=_REMEDY)
        n_in = len(model.network_inputs)
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as f:
                nets = []
                for info in meta["networks"]:
                    net = dict(info)
                    for key in ["theta"] + [f"{s}_{a}" for s in "xy" for a in SCALER_FIELDS]:
                        net[key] = np.asarray(f[f"{info['name']}/{key}"], dtype=float)
                    nets.append(net)
        except (KeyError, TypeError, ValueError, OSError) as exc:
            raise ValueError(f"{wpath} does not hold the networks {where} lists ({exc}); {_REMEDY}") from None
        if [n["name"] for n in nets] != list(OUTPUTS):
            raise ValueError(f"{where} lists networks {[n['name'] for n in nets]}, expected {list(OUTPUTS)}; {_REMEDY}")
        for net in nets:
            if net["theta"].shape != ((n_in + 2) * int(net["hidden"]) + 1,) or not all(
                    np.isfinite(v).all() for k, v in net.items() if isinstance(v, np.ndarray)):
                raise ValueError(f"{wpath}: network {net['name']} is not a finite {n_in}-{net['hidden']}-1 network; "
                                 f"{_REMEDY}")
        model.nets_, model.dt_, model.n_sub_, model.robot_ = nets, float(dt), n_sub, robot
        if isinstance(meta.get("n_train_rows"), int):
            model.n_train_rows_ = meta["n_train_rows"]
        if isinstance(meta.get("fit_time_s"), int | float):
            model.fit_time_s_ = float(meta["fit_time_s"])
        model._fused = FusedNetwork(joint_weights(nets))
        return model

    def step_settings(self) -> tuple[float, int]:
        """(dt_, n_sub_): the sample period (s) and substeps the model was trained at."""
        self._fitted()
        return self.dt_, self.n_sub_

    def to_casadi(self, **kwargs):
        """The grey-box step ``grey_box_step`` (the physics' inputs and outputs, `PhysicsModel.to_casadi`)
        with the residual networks added; the trained robot, sample interval and substeps built in."""
        import casadi as ca

        self._fitted()
        phys = PhysicsModel(self.robot_, variant=self.variant).to_casadi(dt=self.dt_, n_sub=self.n_sub_)
        syms = [ca.MX.sym(phys.name_in(i), phys.size1_in(i)) for i in range(4)]
        q, qd = phys(*syms)
        f = self._fused
        x = ca.vertcat(syms[0][2:], syms[1], syms[2], syms[3])
        d = ca.DM(f.W2) @ ca.tanh(ca.DM(f.W1) @ x + ca.DM(f.b1)) + ca.DM(f.b2)
        return ca.Function("grey_box_step", syms, [q + d[:7], qd + d[7:]], [phys.name_in(i) for i in range(4)],
                           ["q_k", "qd_k"])


_REMEDY = "save the model again (PhysicsModel.save, GreyBoxModel.save)"


def _manifest(folder, name: str, fmt: str, what: str) -> dict:
    """The manifest `name` of a saved model folder, checked to be of format `fmt`."""
    _, meta = _io.read_manifest(folder, name, what=what, remedy=_REMEDY)
    if meta.get("format") != fmt:
        raise ValueError(f"{Path(folder) / name} has format {meta.get('format')!r}; this version reads {fmt!r}; "
                         f"{_REMEDY}")
    return meta


def _robot(values, where) -> Params:
    """The `Params` of a manifest's table of parameters by name."""
    try:
        return Params(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: params == {values!r} is not a robot ({exc}); {_REMEDY}") from None


def _variant(meta: Mapping, where) -> str:
    variant = meta.get("variant")
    if variant not in VARIANTS:
        raise ValueError(f"{where}: variant == {variant!r}, must be one of {list(VARIANTS)}; {_REMEDY}")
    return variant


def _sample_dt(v, where) -> float | None:
    """A manifest's sample period: None (a file of a version that recorded none: the data's) or > 0 s."""
    if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0)):
        raise ValueError(f"{where}: dt == {v!r}, must be null or the sample period, a finite number > 0 s; {_REMEDY}")
    return None if v is None else float(v)


def _substeps(v, where, *, allow_none: bool = False) -> int | None:
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"{where}: n_sub == {v!r}, must be an integer >= 1; {_REMEDY}")
    return v


def load(path: str | Path) -> PhysicsModel:
    """The physics or grey box saved at `path` (a folder of `PhysicsModel.save` or `GreyBoxModel.save`),
    or the identified physics of results/identified.json (`PhysicsModel.from_identified`, noise-free fit)."""
    path = Path(path)
    if path.is_file():
        return PhysicsModel.from_identified(path)
    if (path / GREY_BOX_MANIFEST).is_file():
        return GreyBoxModel.load(path)
    return PhysicsModel.load(path)


def fit_models(data, *, workers: int = 1, seed: int = 0, progress=None, **grey_box) -> dict[str, PhysicsModel]:
    """The four baselines of `make train`'s table, the robot and substeps taken from ``data.meta``
    (so they predict walks that record neither): "physics" and "physics_causal" (`PhysicsModel`),
    "grey_box" and "grey_box_causal" (`GreyBoxModel`, trained on `data`'s 20-60 s; `grey_box`: more
    of its settings)."""
    meta = _meta(data)
    robot = PhysicsModel().robot(data)
    n_sub = PhysicsModel()._arrays(data)[2] if meta.get("step_dt") else None
    out: dict[str, PhysicsModel] = {}
    for suffix, variant in (("", "in_interval"), ("_causal", "causal")):
        out["physics" + suffix] = PhysicsModel(robot, variant=variant, n_sub=n_sub)
    for suffix, variant in (("", "in_interval"), ("_causal", "causal")):
        m = GreyBoxModel(robot, variant=variant, n_sub=n_sub, seed=seed, **grey_box).fit(data, workers=workers)
        if progress:
            progress(f"grey box ({variant}): fitted in {m.fit_time_s_:.1f} s")
        out["grey_box" + suffix] = m
    return out


def evaluate_models(data: WalkLike, models: Mapping[str, PhysicsModel]) -> dict[str, dict]:
    """`bipedsym.learn.evaluation.evaluate_model` of each model on `data`, by name, with its
    prediction time (s) recorded as "predict_s"."""
    from bipedsym.learn.evaluation import evaluate_model

    out = {}
    for name, m in models.items():
        t0 = time.perf_counter()
        m.predict(data)
        dt = time.perf_counter() - t0
        out[name] = {**evaluate_model(m, data), "predict_s": dt}
    return out


__all__: Sequence[str] = ("GreyBoxModel", "PhysicsModel", "VARIANTS", "evaluate_models", "fit_models", "load")
