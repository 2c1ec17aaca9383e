"""A joint model of the biped's full state (q, q'), trained on its own rollouts.

The per-coordinate networks of `bipedsym.learn.state_model` are trained one step ahead; fed their
own q and q', their errors in q' integrate, and a rollout over one step of the gait (touch-down
to touch-down, about 0.3 s) leaves the data by several times each angle's range (measured). This
model is the same fourteen networks taken as one (`joint_weights`: the hidden layers side by
side, the output layer now full, so every output may use every hidden unit), started from a
trained `StateModel` (of the sizes `START_HIDDEN`) and trained further on the multi-step loss

    L = mean over starts s, steps i = 1..H, coordinates c of ((q_hat[s+i, c] - q[s+i, c]) / range_c)^2

where q_hat is the model's rollout from the recorded state at s, fed its own state and driven by
the recorded M and F, and range_c the coordinate's range over the training rows (y0 and the five
angles; x0 is left out). The starts are the touch-downs of the training rows and the samples half
a step after them; H = `horizon_s`, the horizon grows from 2 samples to H over the first quarter of
the iterations (a long rollout from the one-step networks diverges, and its gradient with it).

The optimiser is Adam with back-propagation through the rollout, then LM on a part of the
weights. LM on every weight does not fit: it needs the Jacobian of every residual (starts x H x 6,
~1e5) by every weight (~5000), formed by one forward-mode pass per weight or one reverse pass per
residual, and J^T J of 1e5 x 5000^2 = 2.5e12 multiply-adds per epoch, where one Adam iteration
costs one rollout and its backward pass; `fit` records both costs as measured on the problem
(`lm_epoch_estimate_s`, `adam_iteration_s`). It does fit on seven rows of the output layer
(`LM_ROWS`: the q networks of the five angles and the knees' q' networks, P = 7 (H + 1) ~ 735
weights): their sensitivities d state / d theta (starts x 14 x P) are carried forward through the
rollout (`_normal_equations`, one (14 x 14) x (14 x P) product per start and step, in single
precision, as J^T J, P^2 per residual), and `lm_iterations` LM steps (Marquardt's damping and
scaling, each accepted only when it lowers the training loss, computed in double precision; the
weights of the lowest validation loss kept) follow the Adam run at ~1.3 s each.

Why these rows, steps and learning rates: docs/state-models.md ("How the inputs and sizes were
chosen", the rollout model).

The tip forces' generalised forces J(q[k-1])^T F[k] and the tips' heights above the ground and
vertical velocities use the model's own state at k-1 in the rollout. During training J is
evaluated on the rolled-out q but not differentiated (the J^T F inputs count as constants of each
step), which leaves out a small part of the gradient; the tips' inputs, which change quickly with
q, are differentiated to first order (`tip_signals` with ``gradient``: d h / d q = J_y - slope J_x).

The API is the state model's (`predict`, `predict_state`, `rollout`, `rollout_state`, `inputs`,
`to_casadi`), inherited; `save`/`load` write one folder (networks.npz + state_model.json).
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from bipedsym import __version__
from bipedsym.learn.evaluation import COORDINATES, WalkLike, describe_inputs, touchdowns
from bipedsym.learn.features import foot_jacobians, stacked, tip_signals
from bipedsym.learn.folders import checked_contents, manifest_params, read_folder, write_folder
from bipedsym.learn.fused import FusedNetwork, joint_weights
from bipedsym.learn.state_model import OUTPUTS, StateModel, StepModel, WalkRows, data_and_rows, training_window

FORMAT = "bipedsym.RolloutModel/2"  # /2: the tips' inputs, the LM phase
_JOINT = ("W1", "b1", "W2", "b2", "x_gain", "x_offset", "y_gain", "y_offset")
_TRAINED = ("W1", "b1", "W2", "b2")
#: Coordinates in the loss (x0 only grows; its error is the distance walked).
LOSS_COORDINATES = COORDINATES[1:]
#: Output rows the LM phase trains (`RolloutModel.lm_iterations`): the five angles' q networks and
#: the knees' q' networks (`OUTPUTS`); the knees' four rows alone left some starts above 4 % (module
#: docstring).
LM_ROWS = tuple(OUTPUTS.index(name) for name in ("q.alpha", "q.beta_L", "q.beta_R", "q.gamma_L", "q.gamma_R",
                                                 "qd.gamma_L", "qd.gamma_R"))
#: Hidden sizes of the in-interval state model this model starts from (`fit_models`, `fit` without
#: `init`): those the one-step model's validation chose among 6 and 10 units before its alpha and
#: beta_R networks grew to 14 and gamma_L's to 10 (`HIDDEN`); they share the others (x0, y0, beta_L,
#: gamma_R and the seven q' networks). Started from the 14-unit alpha and beta_R (before the tips'
#: inputs), the knees' rollout RMSE was 5.9 % / 6.1 % of their range instead of 4.2 % / 4.2 % (unseen
#: seeds 1-3, worst seed); gamma_L's start at 10 units was not measured;
#: the outcome of the Adam run scatters with the start and its settings (the knees 3.7-6.1 % over
#: lr 1.5e-3 and 6e-3, clip 0.3, 500-600 iterations, horizon 0.35 s, q' networks of 10 units or 120
#: epochs, from either start), so this keeps the measured start, not a better one in general.
START_HIDDEN = {"x0": (6,), "y0": (10,), "alpha": (10,), "beta_L": (10,), "beta_R": (10,), "gamma_L": (6,),
                "gamma_R": (10,)}


class RolloutModel(StepModel):
    """The joint model of the state, trained by Adam on the rollout loss, then by LM on seven
    output rows (`LM_ROWS`, module docstring).

    Parameters
    ----------
    horizon_s : float
        Length of each training rollout, s.
    iterations : int
        Adam iterations (each one full batch: every start's rollout).
    lr : float
        Adam's initial learning rate, on the normalised weights (cosine decay to a tenth).
    clip : float
        Largest gradient norm (clipped beyond).
    lm_iterations : int >= 0
        LM steps on the output rows `LM_ROWS` after Adam (0: none).
    lm_mu : float
        LM's initial damping (Marquardt's, relative to J^T J's diagonal).
    val_fraction : float in [0, 1)
        Share of the starts (the last ones in time) held out; the weights of the lowest validation
        loss (at the full horizon) are kept.
    train_window : (lo, hi) s or None
        Starts whose rollouts lie in (lo, hi].
    min_air_s : float
        Touch-down detection (`bipedsym.learn.evaluation.touchdowns`).
    seed : int
        Seed of the state model `fit` trains when it is given none.

    Attributes
    ----------
    joint_ : dict of arrays
        `joint_weights` layout: W1 (H, F), b1, W2 (14, H), b2, and the fixed normalisers.
    history_ : dict
        Per evaluation of the Adam run: "iteration", "horizon", "loss", "val_loss".
    lm_log_ : list of dict
        Per accepted LM step: the training loss before and after it ("loss_before", "loss"), the
        validation loss after it, and the damping mu then.
    adam_val_loss_, best_val_loss_ : float
        The lowest validation loss of the Adam run, and after the LM steps.
    fit_time_s_, lm_epoch_estimate_s_, adam_iteration_s_, lm_phase_s_ : float
        s: the whole fit, an estimated LM epoch on every weight, an Adam iteration, the LM steps.

    Notes
    -----
    A scikit-learn regressor in its protocol, as `StateModel` (`StepModel`): arguments stored as
    given and checked by `fit`, `clone`, `get_params`/`set_params`, `score`, `check_is_fitted`;
    `fit(WalkRows(...))` trains on the starts whose rollouts lie in the view's rows.
    """

    variant = "in_interval"  # the inputs (`VARIANTS`): those of the state model it starts from

    def __init__(self, *, horizon_s: float = 0.3, iterations: int = 400, lr: float = 3e-3, clip: float = 1.0,
                 lm_iterations: int = 5, lm_mu: float = 1e-2, val_fraction: float = 0.15,
                 train_window: tuple[float, float] | None = (20.0, 60.0), min_air_s: float = 0.15, seed: int = 0):
        # stored as given (scikit-learn's convention, `StepModel`); checked by fit (`_check_hyper`)
        self.horizon_s = horizon_s
        self.iterations = iterations
        self.lm_iterations = lm_iterations
        self.lm_mu = lm_mu
        self.lr = lr
        self.clip = clip
        self.val_fraction = val_fraction
        self.train_window = train_window
        self.min_air_s = min_air_s
        self.seed = seed

    def resolved_params(self) -> dict:
        """The hyper-parameters as `fit` uses them, checked (ValueError naming the bad one),
        `train_window` as a list of floats: the manifest's "params" (`save`)."""
        self._check_hyper()
        window = training_window(self.train_window)
        return {"horizon_s": self.horizon_s, "iterations": self.iterations, "lr": self.lr, "clip": self.clip,
                "lm_iterations": self.lm_iterations, "lm_mu": self.lm_mu, "val_fraction": self.val_fraction,
                "train_window": None if window is None else list(window),
                "min_air_s": self.min_air_s, "seed": self.seed}

    def _check_hyper(self) -> None:
        for name in ("horizon_s", "lr", "clip", "min_air_s", "lm_mu"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} == {v!r}, must be a finite number > 0")
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int | np.integer) or \
                self.iterations < 1:
            raise ValueError(f"iterations == {self.iterations!r}, must be an integer >= 1")
        if isinstance(self.lm_iterations, bool) or not isinstance(self.lm_iterations, int | np.integer) or \
                self.lm_iterations < 0:
            raise ValueError(f"lm_iterations == {self.lm_iterations!r}, must be an integer >= 0")
        if isinstance(self.val_fraction, bool) or not isinstance(self.val_fraction, int | float) or \
                not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction == {self.val_fraction!r}, must be in [0, 1)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ValueError(f"seed == {self.seed!r}, must be an integer >= 0")
        training_window(self.train_window)

    # -- training -----------------------------------------------------------------------------------

    def fit(self, data: WalkLike | WalkRows, init: StateModel | None = None, *, workers: int = 1,
            params=None) -> RolloutModel:
        """Train on `data`, starting from the in-interval state model `init` (trained here on the
        same data when None, `workers` processes). Torch runs on one thread meanwhile (the
        rollout's operations are small: a second thread only waits; 400 iterations took 23-34 s
        on one thread, 91 s on two, 2 shared cores); its setting is restored afterwards."""
        import torch

        previous = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self._fit(data, init, workers=workers, params=params)
        finally:
            torch.set_num_threads(previous)

    def _fit(self, data, init, *, workers, params) -> RolloutModel:
        import torch

        self._check_hyper()
        t0 = time.perf_counter()
        view, (data, chosen) = data, data_and_rows(data)
        if init is None:
            start = StateModel("in_interval", hidden=START_HIDDEN, restarts={}, seed=self.seed)
            init = start.fit(view, workers=workers, params=params)
        if init.variant != self.variant or not hasattr(init, "nets_"):
            raise ValueError(f"init must be a fitted StateModel of the {self.variant!r} variant, got "
                             f"{type(init).__name__} {getattr(init, 'variant', None)!r}")
        self.dt_, self.robot_ = init.dt_, init.robot_
        arrays, _ = self._arrays(data)
        self._same_robot(data)
        joint = {k: np.array(v, dtype=float) for k, v in joint_weights(init.nets_).items()}
        starts, val_starts, scale = self._starts(data, arrays, chosen)
        steps = max(1, int(round(self.horizon_s / self.dt_)))
        S = torch.from_numpy(stacked(arrays))
        fixed = {k: torch.from_numpy(joint[k]) for k in _JOINT if k not in _TRAINED}
        weights = {k: torch.from_numpy(joint[k].copy()).requires_grad_(True) for k in _TRAINED}
        scale_t = torch.from_numpy(scale)
        opt = torch.optim.Adam(list(weights.values()), lr=self.lr)
        layout = self._layout()
        ground = arrays.get("terrain")

        def loss_of(idx, horizon):
            return self._rollout_loss(S, idx, horizon, weights, fixed, scale_t, layout, ground)

        with torch.no_grad():
            best_val = float(loss_of(val_starts, steps)) if len(val_starts) else math.inf
        best = {k: v.detach().clone() for k, v in weights.items()}
        self.history_: dict[str, list[float | None]] = {"iteration": [0], "horizon": [steps], "loss": [None],
                                                         "val_loss": [best_val]}
        t_iter = time.perf_counter()
        ramp = max(1, self.iterations // 4)
        for it in range(1, self.iterations + 1):
            horizon = min(steps, 2 + (steps - 2) * (it - 1) // ramp) if steps > 2 else steps
            for group in opt.param_groups:  # cosine decay to a tenth over the iterations
                group["lr"] = self.lr * (0.55 + 0.45 * math.cos(math.pi * (it - 1) / self.iterations))
            opt.zero_grad()
            loss = loss_of(starts, horizon)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(list(weights.values()), self.clip)
            opt.step()
            if it % 10 == 0 or it == self.iterations:
                with torch.no_grad():
                    val = float(loss_of(val_starts, steps)) if len(val_starts) else float(loss_of(starts, steps))
                self.history_["iteration"].append(it)
                self.history_["horizon"].append(horizon)
                self.history_["loss"].append(float(loss.detach()))
                self.history_["val_loss"].append(val)
                if horizon == steps and val < best_val:
                    best_val, best = val, {k: v.detach().clone() for k, v in weights.items()}
        self.adam_iteration_s_ = (time.perf_counter() - t_iter) / self.iterations
        self.lm_epoch_estimate_s_ = self._lm_cost(S, starts, steps, weights, fixed, scale_t, layout, ground)
        t_lm = time.perf_counter()
        self.adam_val_loss_, self.lm_log_ = best_val, []
        if self.lm_iterations:
            best, best_val, self.lm_log_ = self._lm_phase(S, starts, val_starts, steps, best, fixed, scale_t, layout,
                                                          ground, best_val)
        self.lm_phase_s_ = time.perf_counter() - t_lm
        for k in _TRAINED:
            joint[k] = best[k].numpy().copy()
        self.joint_ = joint
        self.best_val_loss_ = best_val
        self.init_val_loss_ = self.history_["val_loss"][0]
        self.n_starts_ = (len(starts), len(val_starts))
        self.horizon_steps_ = steps
        self._fused = FusedNetwork(self.joint_)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _starts(self, data, arrays, chosen=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Training and validation start samples, and the loss's per-coordinate ranges (6,); with
        `chosen` (a `WalkRows` view's rows) the starts whose every rolled-out row is among them,
        and the ranges over them."""
        t, q = arrays["t"], arrays["q"]
        steps = max(1, int(round(self.horizon_s / self.dt_)))
        lo, hi = training_window(self.train_window) or (-math.inf, math.inf)
        td = touchdowns(data, min_air_s=self.min_air_s)
        mids = (td[:-1] + td[1:]) // 2
        cand = np.unique(np.concatenate([td, mids]))
        ok = (cand >= self.max_lag - 1) & (cand + steps <= len(t) - 1)
        cand = cand[ok]
        cand = cand[(t[cand] > lo) & (t[np.minimum(cand + steps, len(t) - 1)] <= hi + 1e-6)]
        inside = np.ones(len(t), bool)
        if chosen is not None:
            inside = np.isin(np.arange(len(t)), chosen)
            cand = cand[np.all(inside[cand[:, None] + np.arange(1, steps + 1)[None, :]], axis=1)]
        if len(cand) < 4:
            raise ValueError(f"only {len(cand)} rollout starts (touch-downs and mid-steps) inside train_window == "
                             f"{self.train_window!r}; need at least 4")
        n_val = int(round(self.val_fraction * len(cand)))
        rows = (t > lo) & (t <= hi + 1e-6) & inside
        cols = [COORDINATES.index(c) for c in LOSS_COORDINATES]
        span = q[rows][:, cols].max(axis=0) - q[rows][:, cols].min(axis=0)
        return cand[:len(cand) - n_val], cand[len(cand) - n_val:], np.where(span > 0, span, 1.0)

    def _rollout_loss(self, S, starts, horizon, weights, fixed, scale, layout, ground=None):
        """Mean squared rollout error (normalised by each coordinate's range) of the starts, torch;
        `ground` the terrain's points for the tip inputs."""
        import torch

        pos, cols, lags, jtf, tip = layout
        idx = torch.from_numpy(np.asarray(starts, dtype=np.int64))
        # The inputs gathered by blocks (one per source and lag: the rolled-out state, the recorded
        # rows, J^T F, the tips), side by side, then put in the inputs' order by one index: a handful
        # of tensor operations per step instead of one per input.
        state_cols = cols < 14  # inputs taken from the (rolled-out) state
        blocks: list[tuple[str, int, list[int]]] = []
        order: list[int] = []
        for st in (True, False):
            for lag in sorted(set(lags[state_cols == st].tolist())):
                mine = (state_cols == st) & (lags == lag)
                blocks.append(("state" if st else "data", lag, cols[mine].tolist()))
                order += pos[mine].tolist()
        for lag, (where, coords) in jtf.items():
            blocks.append(("jtf", lag, list(coords)))
            order += list(where)
        if tip[0]:
            blocks.append(("tip", 1, list(tip[1])))
            order += list(tip[0])
        inverse = torch.from_numpy(np.argsort(np.asarray(order)))
        # history[-l] is the state at sample k - l: recorded up to the start, predicted after it
        lag_max = self.max_lag
        history = [S[idx - lag_max + 1 + j, :14] for j in range(lag_max)]
        g, o = fixed["x_gain"], fixed["x_offset"]
        yg, yo = fixed["y_gain"], fixed["y_offset"]
        W1, b1, W2, b2 = (weights[k] for k in _TRAINED)
        loss_cols = [COORDINATES.index(c) for c in LOSS_COORDINATES]
        total = 0.0
        for i in range(horizon):
            k = idx + 1 + i
            prev = history[-1]
            J_np = J = None
            if jtf or tip[0]:
                J_np = foot_jacobians(prev[:, :7].detach().numpy(), self.robot_)
                J = torch.from_numpy(J_np)
            parts = []
            for source, lag, columns in blocks:
                if source == "state":
                    parts.append(history[-lag][:, columns])
                elif source == "data":
                    parts.append(S[k - lag][:, columns])
                elif source == "jtf":
                    parts.append(torch.einsum("nij,ni->nj", J[:, :, columns], S[k - lag, 18:22]))
                else:  # the tips: their values, and their first-order dependence on the rolled-out state
                    values, G = tip_signals(prev[:, :7].detach().numpy(), prev[:, 7:].detach().numpy(), J_np,
                                            self.robot_, ground, gradient=True)
                    tips = torch.from_numpy(values) + torch.einsum("nij,nj->ni", torch.from_numpy(G),
                                                                   prev - prev.detach())
                    parts.append(tips[:, columns])
            x = torch.cat(parts, dim=1)[:, inverse]
            xn = (x - o) * g - 1.0
            yn = torch.tanh(xn @ W1.T + b1) @ W2.T + b2
            d = (yn + 1.0) / yg + yo
            q = prev[:, :7] + self.dt_ * prev[:, 7:] + d[:, :7]
            qd = prev[:, 7:] + d[:, 7:]
            state = torch.cat([q, qd], dim=1)
            history = history[1:] + [state] if lag_max > 1 else [state]
            err = (q[:, loss_cols] - S[k][:, loss_cols]) / scale
            total = total + (err * err).mean()
        return total / horizon

    def _normal_equations(self, S, starts, horizon, weights, fixed, scale, layout, ground, rows, dtype=None):
        """LM's normal equations on the rollout residual, by forward sensitivities: J^T J (P, P),
        J^T r (P,) and the loss (as `_rollout_loss`), J the residuals' derivative by the output
        layer's rows `rows` (W2[r, :], b2[r]; P = len(rows) (H + 1)). The sensitivities T = d
        state / d theta (n, 14, P) are carried through the rollout: the inputs from the state and
        the tips (to first order, `tip_signals`) depend on them, J^T F counts as a constant. T and
        J^T J are computed in `dtype` (default: S's); the LM phase takes single precision, half the
        memory traffic and the products that cost this pass (its steps are checked on the loss, in
        double precision)."""
        import torch

        pos, cols, lags, jtf, tip = layout
        if self.max_lag != 1:
            raise ValueError("the LM phase takes inputs at lags 0 and 1 only")
        idx = torch.from_numpy(np.asarray(starts, dtype=np.int64))
        W1, b1, W2, b2 = (weights[k] for k in _TRAINED)
        g, o, yg, yo = fixed["x_gain"], fixed["x_offset"], fixed["y_gain"], fixed["y_offset"]
        state_mask = cols < 14
        s_pos = torch.from_numpy(pos[state_mask])
        s_col = torch.from_numpy(cols[state_mask])
        W1n = W1 * g  # d (W1 x_n) / d x
        W1x = torch.cat([W1n[:, s_pos], W1n[:, torch.as_tensor(tip[0], dtype=torch.long)]], dim=1)
        tip_cols = torch.as_tensor(tip[1], dtype=torch.long)
        H = W1.shape[0]
        n, P = len(starts), len(rows) * (H + 1)
        loss_cols = [COORDINATES.index(c) for c in LOSS_COORDINATES]
        state = S[idx, :14].clone()
        tdt = S.dtype if dtype is None else dtype
        T = torch.zeros(n, 14, P, dtype=tdt)
        step_matrix = torch.eye(14, dtype=S.dtype)  # q[k] = q[k-1] + dt q'[k-1] + d_q, q'[k] = q'[k-1] + d_q'
        step_matrix[:7, 7:] += self.dt_ * torch.eye(7, dtype=S.dtype)
        inv_scale = (1.0 / scale).to(tdt)
        JtJ, Jtr, total = torch.zeros(P, P, dtype=S.dtype), torch.zeros(P, dtype=S.dtype), 0.0
        x = torch.empty(n, len(self.inputs), dtype=S.dtype)
        for i in range(horizon):
            k = idx + 1 + i
            J_np = foot_jacobians(state[:, :7].numpy(), self.robot_)
            for p_, c_, l_, st in zip(pos.tolist(), cols.tolist(), lags.tolist(), state_mask.tolist(), strict=True):
                x[:, p_] = state[:, c_] if st else S[k - l_, c_]
            J = torch.from_numpy(J_np)
            for lag, (where, coords) in jtf.items():
                x[:, where] = torch.einsum("nij,ni->nj", J[:, :, coords], S[k - lag, 18:22])
            G_tip = None
            if tip[0]:
                values, G = tip_signals(state[:, :7].numpy(), state[:, 7:].numpy(), J_np, self.robot_, ground,
                                        gradient=True)
                x[:, tip[0]] = torch.from_numpy(values[:, tip[1]])
                G_tip = torch.from_numpy(G)[:, tip_cols, :]  # (n, tips, 14)
            h = torch.tanh(((x - o) * g - 1.0) @ W1.T + b1)
            d = (h @ W2.T + b2 + 1.0) / yg + yo
            # d y / d theta through the inputs, (W2 diag(1 - h^2) W1) (n, 14, inputs) times the inputs'
            # derivatives by the state at k-1 (n, inputs, 14), with the integration's: one (n, 14, 14)
            # matrix times the sensitivities T (n, 14, P) (the (n, H, P) product would be ~80 MB a step)
            A = (W2[None] * (1.0 - h * h)[:, None, :] / yg[None, :, None]) @ W1x
            M = torch.zeros(n, 14, 14, dtype=S.dtype)
            M[:, :, s_col] += A[:, :, :len(s_col)]
            if G_tip is not None:
                M += A[:, :, len(s_col):] @ G_tip
            T = (M + step_matrix).to(tdt) @ T
            for j, r in enumerate(rows):  # the direct part: y[r] = W2[r] . h + b2[r]
                T[:, r, j * (H + 1):j * (H + 1) + H] += (h / yg[r]).to(tdt)
                T[:, r, j * (H + 1) + H] += float(1.0 / yg[r])
            q = state[:, :7] + self.dt_ * state[:, 7:] + d[:, :7]
            state = torch.cat([q, state[:, 7:] + d[:, 7:]], dim=1)
            r = ((q[:, loss_cols] - S[k][:, loss_cols]) / scale).reshape(-1)
            Jk = (T[:, loss_cols, :] * inv_scale[None, :, None]).reshape(-1, P)
            JtJ += (Jk.T @ Jk).to(JtJ.dtype)
            Jtr += (Jk.T @ r.to(tdt)).to(Jtr.dtype)
            total += float(r @ r) / r.numel()
        return JtJ, Jtr, total / horizon

    def _lm_phase(self, S, starts, val_starts, steps, best, fixed, scale, layout, ground, best_val):
        """`lm_iterations` LM steps on the output rows `LM_ROWS` from the Adam run's best weights,
        each accepted when it lowers the training loss (the damping mu x 3 down, else x 4 up and
        tried again, Marquardt's diagonal scaling); the weights of the lowest validation loss kept.
        Returns (weights, validation loss, log of (training loss, validation loss, mu))."""
        import torch

        rows = list(LM_ROWS)
        w = {k: v.detach().clone() for k, v in best.items()}
        H = w["W1"].shape[0]
        mu, log = self.lm_mu, []

        def theta_of(w):
            return torch.cat([torch.cat([w["W2"][r], w["b2"][r:r + 1]]) for r in rows])

        def with_theta(w, theta):
            out = {k: v.clone() for k, v in w.items()}
            for j, r in enumerate(rows):
                out["W2"][r], out["b2"][r] = theta[j * (H + 1):j * (H + 1) + H], theta[j * (H + 1) + H]
            return out

        with torch.no_grad():
            for _ in range(self.lm_iterations):
                JtJ, Jtr, loss = self._normal_equations(S, starts, steps, w, fixed, scale, layout, ground, rows,
                                                        dtype=torch.float32)
                diag = torch.diagonal(JtJ)
                theta, accepted = theta_of(w), False
                for _ in range(6):
                    step = torch.linalg.solve(JtJ + mu * torch.diag(diag + 1e-12 * diag.max()), Jtr)
                    trial = with_theta(w, theta - step)
                    after = float(self._rollout_loss(S, starts, steps, trial, fixed, scale, layout, ground))
                    if after < loss:
                        w, mu, accepted = trial, mu / 3, True
                        break
                    mu *= 4
                if not accepted:
                    break
                val = float(self._rollout_loss(S, val_starts if len(val_starts) else starts, steps, w, fixed, scale,
                                               layout, ground))
                log.append({"loss_before": loss, "loss": after, "val_loss": val, "mu": mu})
                if val < best_val:
                    best_val, best = val, {k: v.clone() for k, v in w.items()}
        return best, best_val, log

    def _lm_cost(self, S, starts, steps, weights, fixed, scale, layout, ground=None) -> float:
        """Measured estimate of one LM epoch on this problem, s: the Jacobian of all residuals
        (one forward-mode directional derivative per weight, timed on 5 and scaled) plus J^T J
        (residuals x weights^2 multiply-adds at the rate of one timed matrix product)."""
        import torch

        n_w = sum(v.numel() for v in weights.values())
        n_res = len(starts) * steps * len(LOSS_COORDINATES)
        t0 = time.perf_counter()
        with torch.no_grad():
            for _ in range(2):
                self._rollout_loss(S, starts, steps, weights, fixed, scale, layout, ground)
        forward = (time.perf_counter() - t0) / 2
        a = np.random.default_rng(0).standard_normal((2000, 500))
        t0 = time.perf_counter()
        a.T @ a
        rate = 2000 * 500 * 500 / max(time.perf_counter() - t0, 1e-9)
        # a forward-mode pass costs about 2-3 plain ones; count 2
        return float(n_w * 2 * forward + n_res * n_w * n_w / rate)

    # -- files --------------------------------------------------------------------------------------

    def manifest(self) -> dict:
        self._fitted()
        return {"format": FORMAT, "version": __version__, "params": self.resolved_params(), "variant": self.variant,
                **describe_inputs(self.inputs), "outputs": list(OUTPUTS), "coordinates": list(COORDINATES),
                "dt": self.dt_, "max_lag": self.max_lag, "robot": self.robot_.tolist(),
                "hidden_total": int(self.joint_["W1"].shape[0]), "optimiser": "Adam, back-propagation through the "
                "rollout (LM on every weight does not fit: see lm_epoch_estimate_s), then LM on the output "
                f"rows {[OUTPUTS[r] for r in LM_ROWS]} (forward sensitivities)",
                "loss": "mean ((q_hat - q) / range)^2 over rollouts of horizon_s from touch-downs and mid-steps, "
                        f"coordinates {list(LOSS_COORDINATES)}",
                "horizon_steps": getattr(self, "horizon_steps_", None), "n_starts": getattr(self, "n_starts_", None),
                "init_val_loss": getattr(self, "init_val_loss_", None),
                "best_val_loss": getattr(self, "best_val_loss_", None),
                "adam_iteration_s": getattr(self, "adam_iteration_s_", None),
                "lm_epoch_estimate_s": getattr(self, "lm_epoch_estimate_s_", None),
                "adam_val_loss": getattr(self, "adam_val_loss_", None),
                "lm_phase_s": getattr(self, "lm_phase_s_", None),
                "lm_log": getattr(self, "lm_log_", None),
                "fit_time_s": getattr(self, "fit_time_s_", None), "history": getattr(self, "history_", None)}

    def save(self, folder, meta: Mapping | None = None) -> Path:
        """networks.npz (the joint weights) and state_model.json, as a pair (see `StateModel.save`)."""
        self._fitted()
        return write_folder(folder, {k: self.joint_[k] for k in _JOINT}, {**self.manifest(), **(dict(meta or {}))})

    @classmethod
    def load(cls, folder) -> RolloutModel:
        """Read a model written by `save`; it predicts bit-identically."""
        meta, raw = read_folder(folder, FORMAT, "RolloutModel")
        try:
            return cls._loaded(folder, meta, raw)
        except (KeyError, TypeError, AttributeError) as exc:  # a manifest field missing or of the wrong type
            path = Path(folder) / "state_model.json"
            raise ValueError(f"{path} is damaged ({type(exc).__name__}: {exc}); retrain it with `make train`") from None

    @classmethod
    def _loaded(cls, folder, meta: dict, raw: bytes) -> RolloutModel:
        model = cls(**cls._given_params(manifest_params(folder, meta, "RolloutModel")))
        model._check_hyper()
        if [i.as_dict() for i in model.inputs] != meta.get("inputs"):
            raise ValueError(f"{Path(folder) / 'state_model.json'} lists inputs that differ from this version's; "
                             f"retrain it with `make train`")
        with np.load(io.BytesIO(raw), allow_pickle=False) as f:
            model.joint_ = {k: f[k] for k in _JOINT}
        dt, robot = checked_contents(folder, meta, model.joint_, "RolloutModel")
        n_h, n_in = model.joint_["W1"].shape
        if n_in != len(model.inputs) or model.joint_["W2"].shape != (len(OUTPUTS), n_h):
            raise ValueError(f"{Path(folder) / 'networks.npz'} holds weights of shape {model.joint_['W1'].shape}, "
                             f"{model.joint_['W2'].shape}; expected (H, {len(model.inputs)}), ({len(OUTPUTS)}, H)")
        model.dt_, model.robot_ = dt, robot
        model.meta_ = meta
        model._fused = FusedNetwork(model.joint_)
        return model



# -- make train -------------------------------------------------------------------------------------

#: The models `make train` writes, by folder under its output folder.
MODEL_FOLDERS = ("state_model", "state_model_causal", "rollout_model")


def fit_models(data, *, workers: int = 1, seed: int = 0, progress=print,
               beside: Callable[[], object] | None = None) -> dict[str, StepModel]:
    """The three models of `MODEL_FOLDERS` trained on `data`: both state models' LM runs in one
    pool of `workers` processes (with the networks of the rollout model's start, `START_HIDDEN`, that differ),
    then the rollout model from that start. `beside`, if
    given, is called when the LM runs are done, just before the rollout model's training, which
    runs on one thread: a caller starts other work there for the CPUs it leaves idle."""
    from bipedsym.learn.networks import job_key
    from bipedsym.learn.training import run_jobs

    t0 = time.perf_counter()
    state = StateModel("in_interval", seed=seed)
    causal = StateModel("causal", seed=seed)
    start = StateModel("in_interval", hidden=START_HIDDEN, restarts={}, seed=seed)  # the rollout model's start
    models = (state, causal, start)
    jobs = [m.restart_jobs(data) for m in models]
    # the start shares all but three networks with `state` (same inputs, output, size and seed: the
    # same LM run), so each distinct run is made once
    flat = {job_key(job): job for mine in jobs for job in mine}
    results = dict(zip(flat, run_jobs(list(flat.values()), workers), strict=True))
    for m, mine in zip(models, jobs, strict=True):
        m.set_restarts(mine, [results[job_key(job)] for job in mine])
    t1 = time.perf_counter()
    progress(f"state models: {len(flat)} LM networks in {t1 - t0:.1f} s ({workers} processes)")
    if beside is not None:
        beside()
    rollout = RolloutModel(seed=seed).fit(data, init=start)
    progress(f"rollout model: {rollout.iterations} Adam iterations and {len(rollout.lm_log_)} LM steps in "
             f"{rollout.fit_time_s_:.1f} s")
    state.fit_time_s_ = causal.fit_time_s_ = t1 - t0
    return {"state_model": state, "state_model_causal": causal, "rollout_model": rollout}


def report(models: Mapping[str, StepModel], data, unseen: Mapping[str, object]) -> dict:
    """Everything `make train` says about the models: per model its inputs and their causality,
    `evaluate` on the training data set (paper and walking windows: not seen in training, as the
    training rows are 20-60 s) and on each unseen walk (all windows), and on each unseen walk the
    touch-down to touch-down rollouts of 3-20 s (`evaluate_rollout`)."""
    from bipedsym.learn.evaluation import evaluate_model, evaluate_rollout

    out = {}
    for name, m in models.items():
        row = {**describe_inputs(m.inputs), "fit_time_s": getattr(m, "fit_time_s_", None),
               "training_data": evaluate_model(m, data, windows={"paper": (0.0, 20.0), "walking": (3.0, 20.0)}),
               "unseen": {}}
        for seed, walk in unseen.items():
            row["unseen"][str(seed)] = {"one_step": evaluate_model(m, walk), "rollout": evaluate_rollout(m, walk)}
        out[name] = row
    return out


def markdown(rep: Mapping) -> str:
    """table1.md's section on the state models: one-step ratios to persistence per unseen seed
    (walking and rough windows) and the rollouts' RMSE as % of each angle's range."""
    cols = list(LOSS_COORDINATES)

    def fmt(v, spec):
        return "—" if v is None or not math.isfinite(v) else format(v, spec)

    lines = ["## State models (one step ahead, unseen terrain seeds)", "",
             "Ratio = persistence RMSE / model RMSE (higher is better); rollout: touch-down to next touch-down, "
             "3-20 s, RMSE in % of the angle's range (lower is better).", "",
             "| model | inputs | seed | measure | " + " | ".join(cols) + " |", "|---|---|---|---|" + "---|" * len(cols)]
    for name, row in rep.items():
        kind = "causal" if row["causal"] else "in-interval (" + ", ".join(row["in_interval"][:2]) + ", ...)"
        for seed, u in row["unseen"].items():
            for window in ("walking", "rough"):
                cs = u["one_step"]["windows"][window]["coordinates"]
                lines.append(f"| {name} | {kind} | {seed} | one step, {window} | " + " | ".join(
                    fmt(cs[c]["ratio"]["persistence"], ".0f") + "×" for c in cols) + " |")
            rc = u["rollout"]["coordinates"]
            lines.append(f"| {name} | {kind} | {seed} | rollout ({u['rollout']['segments']} steps) | " + " | ".join(
                fmt(rc[c]["RMSE_percent_of_range"], ".1f") + " %" for c in cols) + " |")
    return "\n".join(lines) + "\n"
