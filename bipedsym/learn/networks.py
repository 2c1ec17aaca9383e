"""The paper's one-step NARX networks: one 5-7-1 tanh network per coordinate, trained by LM.

Pieces
------
`lagged_inputs`, `paper_inputs`
    Input matrix and target of one coordinate: the joint moments M (N, 4) in N m at chosen lags and
    the coordinate's own past values (m or rad), as in the paper (moments at k, coordinate at k-1).
`MapMinMax`
    Per-feature affine map of the training range onto [-1, 1], like MATLAB's mapminmax.
`MLP`
    n_inputs - n_hidden (tanh) - 1 (linear) torch module, float64, Nguyen-Widrow initialisation as
    MATLAB's initnw. `mlp_forward_flat` / `mlp_jacobian_flat` give its output and exact Jacobian
    from the flat parameter vector in closed form (tested against torch.func), which is what makes
    LM on 8000 samples cheap.
`NARXNetwork`
    scikit-learn style estimator: normalise, several random initialisations, LM (trainlm rules,
    `bipedsym.learn.lm`), keep the best on validation; save/load to one .npz.

The prediction is one step ahead (series-parallel): the measured q[k-1] is an input, as in the paper.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import cast

import numpy as np
import torch
from numpy.typing import ArrayLike
from sklearn.base import BaseEstimator, OneToOneFeatureMixin, RegressorMixin, TransformerMixin
from sklearn.exceptions import NotFittedError
from sklearn.utils.validation import validate_data
from threadpoolctl import threadpool_limits

from bipedsym import _io
from bipedsym._validate import finite_array
from bipedsym.learn import mlp_kernel
from bipedsym.learn.lm import LMResult, lm_minimize
from bipedsym.learn.mlp_layout import MLPLayout
from bipedsym.model.equations import COORDINATES

#: Coordinates of q, in column order (bipedsym.model).


def _coordinate_index(j, n_coords: int) -> int:
    if isinstance(j, str):
        if j not in COORDINATES:
            raise ValueError(f"j == {j!r}, must be one of {list(COORDINATES)} or a column index")
        j = COORDINATES.index(j)
    if int(j) != j or not 0 <= j < n_coords:
        raise ValueError(f"j == {j!r}, must be an integer in [0, {n_coords - 1}]")
    return int(j)


def lagged_inputs(M: ArrayLike, q: ArrayLike, j: int, moment_lags: Sequence[int] = (0,),
                  output_lags: Sequence[int] = (1,)) -> tuple[np.ndarray, np.ndarray]:
    """Regressors and target of coordinate j from lagged moments and lagged outputs.

    Parameters
    ----------
    M : array (N, n_moments)
        Joint moments per sample, N m.
    q : array (N, n_coords)
        Coordinates per sample (m or rad).
    j : int or str
        Column of q to predict, or its name in `COORDINATES`.
    moment_lags : sequence of int >= 0
        Lags of M in the inputs (0 = the current sample k).
    output_lags : sequence of int >= 1
        Lags of q[:, j] in the inputs (lag 0 would hand the target to the network).

    Returns
    -------
    X : array (N - L, n_moments * len(moment_lags) + len(output_lags))
        Row for k = L..N-1, L the largest lag: [M[k - l] for l in moment_lags], then
        [q[k - l, j] for l in output_lags].
    y : array (N - L,)
        q[k, j].
    """
    M = finite_array(M, "M")
    q = finite_array(q, "q")
    if M.ndim != 2 or q.ndim != 2:
        raise ValueError(f"M and q must be 2-D (N, n), got shapes {M.shape} and {q.shape}")
    if M.shape[0] != q.shape[0]:
        raise ValueError(f"M and q must have the same number of samples, got {M.shape[0]} and {q.shape[0]}")
    j = _coordinate_index(j, q.shape[1])
    moment_lags, output_lags = tuple(moment_lags), tuple(output_lags)
    if any(int(m) != m or m < 0 for m in moment_lags):
        raise ValueError(f"moment_lags == {moment_lags!r}, must be integers >= 0")
    if not output_lags or any(int(m) != m or m < 1 for m in output_lags):
        raise ValueError(f"output_lags == {output_lags!r}, must be a non-empty sequence of integers >= 1")
    n = M.shape[0]
    lag = max(max(moment_lags, default=0), max(output_lags))
    if n <= lag:
        raise ValueError(f"need more than {lag} samples for lags up to {lag}, got N == {n}")
    k = np.arange(lag, n)
    cols = [M[k - m] for m in moment_lags] + [q[k - m, j:j + 1] for m in output_lags]
    return np.concatenate(cols, axis=1), q[k, j].copy()


def paper_inputs(M: ArrayLike, q: ArrayLike, j: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's inputs: X (N-1, 5) = [M[k] (4 moments, N m), q[k-1, j]], y (N-1,) = q[k, j], k = 1..N-1."""
    return lagged_inputs(M, q, j, moment_lags=(0,), output_lags=(1,))


class NotFitted(NotFittedError, RuntimeError):
    """A model used before it is fitted: scikit-learn's NotFittedError (so its tools recognise it),
    and a RuntimeError as bipedsym raised before."""


class MapMinMax(OneToOneFeatureMixin, TransformerMixin, BaseEstimator):
    """Map each feature's training [min, max] onto [ymin, ymax] = [-1, 1], like MATLAB's mapminmax.

    A scikit-learn transformer (pipelines, `clone`). It is `sklearn.preprocessing.MinMaxScaler(
    feature_range=(ymin, ymax))` but for constant features, which MinMaxScaler maps to ymin.

    A constant training feature (max == min) gets gain 1 and is centred on (ymin + ymax) / 2, so it
    neither divides by zero nor carries a large offset into the network. (MATLAB keeps gain 1 too
    but passes the value through unshifted.)

    Parameters
    ----------
    ymin, ymax : float
        Target range, ymin < ymax.

    Attributes
    ----------
    xmin_, xmax_ : array (F,)
        Training minimum and maximum per feature.
    gain_, offset_ : array (F,)
        y = (x - offset_) * gain_ + ymin.
    """

    def __init__(self, ymin: float = -1.0, ymax: float = 1.0):
        self.ymin = ymin
        self.ymax = ymax

    def fit(self, X: ArrayLike, y: None = None) -> MapMinMax:
        """Learn per-feature ranges of X (N, F) or (N,); `y` is ignored (pipelines pass it)."""
        if not self.ymin < self.ymax:
            raise ValueError(f"ymin == {self.ymin!r}, ymax == {self.ymax!r}: must satisfy ymin < ymax")
        X = self._as_2d(X, reset=True)
        self.xmin_, self.xmax_ = X.min(axis=0), X.max(axis=0)
        self.n_features_in_ = X.shape[1]
        span = self.xmax_ - self.xmin_
        const = span == 0
        self.gain_ = np.where(const, 1.0, (self.ymax - self.ymin) / np.where(const, 1.0, span))
        # For a constant feature put its value at the range centre: y = (x - xmin) + centre.
        self.offset_ = np.where(const, self.xmin_ - 0.5 * (self.ymax - self.ymin), self.xmin_)
        return self

    def transform(self, X: ArrayLike) -> np.ndarray:
        """Normalised X, same shape as X."""
        X2 = self._checked(X)
        return ((X2 - self.offset_) * self.gain_ + self.ymin).reshape(np.asarray(X).shape)

    def inverse_transform(self, Y: ArrayLike) -> np.ndarray:
        """Original units from normalised Y, same shape as Y."""
        Y2 = self._checked(Y)
        return ((Y2 - self.ymin) / self.gain_ + self.offset_).reshape(np.asarray(Y).shape)

    def fit_transform(self, X: ArrayLike, y: None = None) -> np.ndarray:
        """`fit` on X, then `transform` it."""
        return self.fit(X).transform(X)

    def _checked(self, X) -> np.ndarray:
        if not hasattr(self, "gain_"):
            raise NotFitted("MapMinMax is not fitted yet; call fit(X) with the training data first")
        return self._as_2d(X, reset=False)

    def _as_2d(self, X, reset: bool) -> np.ndarray:
        """X (N, F) as scikit-learn checks it (finite, real, dense, at least one sample, F as fitted),
        or X (N,) as one feature (MATLAB's mapminmax takes vectors; bipedsym normalises y so)."""
        if np.asarray(X).ndim == 1:
            X = finite_array(X, "X")[:, None]
            if len(X) == 0:
                raise ValueError("X has 0 samples, need at least 1")
            if not reset and self.gain_.size != 1:
                raise ValueError(f"X (N,) is 1 feature, the normaliser was fitted on {self.gain_.size}: Reshape your "
                                 f"data to (N, {self.gain_.size})")
            return X
        return validate_data(self, X, dtype=np.float64, reset=reset)


class MLP(torch.nn.Module):
    """n_inputs - n_hidden (tanh) - 1 (linear) network, float64.

    Parameters
    ----------
    n_inputs, n_hidden : int
        Layer sizes (>= 1).
    seed : int or None
        Seed of the initialisation (None: torch's global generator).
    init : {"nguyen-widrow", "small"}
        "nguyen-widrow": MATLAB initnw for inputs in [-1, 1] -- hidden rows of norm
        0.7 n_hidden**(1/n_inputs), biases spread over [-norm, norm] so the tanh active regions tile
        the input box; output weights and bias uniform in [-1, 1] (rands). "small": all uniform in
        [-0.1, 0.1].

    Notes
    -----
    forward: X (N, n_inputs) -> (N,). Flat parameter order (`parameters()`): hidden.weight
    (n_hidden, n_inputs) row-major, hidden.bias, out.weight, out.bias (`MLPLayout`).
    """

    def __init__(self, n_inputs: int = 5, n_hidden: int = 7, seed: int | None = None, init: str = "nguyen-widrow"):
        super().__init__()
        for name, v in (("n_inputs", n_inputs), ("n_hidden", n_hidden)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} == {v!r}, must be an integer >= 1")
        if init not in ("nguyen-widrow", "small"):
            raise ValueError(f"init == {init!r}, must be one of ['nguyen-widrow', 'small']")
        self.n_inputs, self.n_hidden = int(n_inputs), int(n_hidden)
        self.hidden = torch.nn.Linear(self.n_inputs, self.n_hidden, dtype=torch.float64)
        self.out = torch.nn.Linear(self.n_hidden, 1, dtype=torch.float64)
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        with torch.no_grad():
            self._initialise(init, gen)

    def _initialise(self, init: str, gen) -> None:
        h, i = self.n_hidden, self.n_inputs

        def uniform(shape, scale):
            return (torch.rand(shape, generator=gen, dtype=torch.float64) * 2 - 1) * scale

        if init == "small":
            for p in self.parameters():
                p.copy_(uniform(p.shape, 0.1))
            return
        # MATLAB's initnw: row directions from uniform draws (rands, normalised rows), magnitude
        # 0.7 h^(1/i). Everything here is exact or correctly rounded in software, the same bits on
        # every CPU: torch.rand is built from integer bits (randn would go through libm's log and
        # cos, and a float power through libm's pow, whose last bits glibc picks by CPU); the row
        # norms and the bias grid in plain Python, since torch's vectorised norm and linspace round
        # differently by CPU (linspace measured to) -- and the initial point decides LM's whole path.
        mag = 0.7 * float(Decimal(h) ** (Decimal(1) / Decimal(i)))
        w = uniform((h, i), 1.0)
        norms = torch.tensor([[max(math.sqrt(math.fsum(v * v for v in row)), 1e-12)] for row in w.tolist()],
                             dtype=torch.float64)
        w = mag * w / norms
        step = 2.0 / (h - 1) if h > 1 else 0.0
        grid = torch.tensor([-1.0 + step * k if 2 * k < h else 1.0 - step * (h - 1 - k) for k in range(h)],
                            dtype=torch.float64)
        b = mag * grid * torch.sign(w[:, 0]) if h > 1 else torch.zeros(1)
        self.hidden.weight.copy_(w)
        self.hidden.bias.copy_(b)
        self.out.weight.copy_(uniform((1, h), 1.0))
        self.out.bias.copy_(uniform((1,), 1.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Outputs (N,) of inputs x (N, n_inputs), both normalised."""
        return self.out(torch.tanh(self.hidden(x))).squeeze(-1)


def n_mlp_params(n_inputs: int, n_hidden: int) -> int:
    """Number of parameters of an n_inputs - n_hidden - 1 MLP: (n_inputs + 2) n_hidden + 1."""
    return MLPLayout(n_inputs, n_hidden).size


def mlp_forward_flat(theta: torch.Tensor, X: torch.Tensor, n_hidden: int) -> torch.Tensor:
    """MLP output (N,) from the flat parameters theta (P,) (`MLPLayout`) on inputs X (N, n_inputs)."""
    w1, b1, w2, b2 = MLPLayout(X.shape[1], n_hidden).split(theta)
    return torch.tanh(torch.addmm(b1, X, w1.T)) @ w2 + b2


def mlp_jacobian_flat(theta: torch.Tensor, X: torch.Tensor, n_hidden: int) -> tuple[torch.Tensor, torch.Tensor]:
    """MLP output (N,) and its exact Jacobian d out / d theta (N, P), closed form.

    With a = tanh(W1 x + b1), out = w2 . a + b2: d out/dW1[h, i] = w2[h] (1 - a_h^2) x_i,
    d out/db1[h] = w2[h] (1 - a_h^2), d out/dw2[h] = a_h, d out/db2 = 1 (columns in `MLPLayout` order).
    """
    w1, b1, w2, b2 = MLPLayout(X.shape[1], n_hidden).split(theta)
    a = torch.tanh(torch.addmm(b1, X, w1.T))
    d = (1 - a * a) * w2
    n = X.shape[0]
    jac = torch.cat([(d[:, :, None] * X[:, None, :]).reshape(n, -1), d, a, torch.ones((n, 1), dtype=X.dtype)], dim=1)
    return a @ w2 + b2, jac


#: How LM epochs are computed (`MLPNormalEquations`): "auto" is "c" where the kernels compile.
BACKENDS = ("auto", "c", "torch")


def check_backend(backend: str) -> None:
    """Refuse an LM backend other than `BACKENDS`, naming it."""
    if backend not in BACKENDS:
        raise ValueError(f"backend == {backend!r}, must be one of {list(BACKENDS)}")


class MLPNormalEquations:
    """J^T J, J^T e and mean(e**2) of the MLP residual e = out(theta, X) - y, for `lm_minimize`.

    The LM epoch cost is dominated by J^T J (N P^2 multiply-adds). It runs as one syrk through
    NumPy's BLAS (OpenBLAS: 1.3 ms against torch/MKL's 2.2 ms for P = 50, N = 6800 on one core,
    measured) on the closed-form Jacobian of `mlp_jacobian_flat`, written transposed into a reused
    (P, N) buffer so nothing of size N P is allocated per epoch. The Jacobian rows and the
    activations come from the compiled kernels of `bipedsym.learn.mlp_kernel` ("c": e as an extra row, so
    the one syrk gives J^T e too, and b2's all-ones column as row sums) or from torch operations
    ("torch", the reference; the two agree to rounding, tested). `loss(theta, bound)` is the trial
    loss for `lm_minimize` that may stop early once a step is sure to be rejected.

    `residual(theta)` is the training residual for `lm_minimize`'s trial steps; it keeps the hidden
    activations of the last theta it saw, and the next call of the instance at that same tensor
    (the accepted step, which lm_minimize passes on unchanged) reuses them instead of running the
    hidden layer again. Tensors are matched by identity, so theta must not be modified in place.

    Parameters
    ----------
    X : Tensor (N, n_inputs), float64
    y : Tensor (N,), float64
    n_hidden : int
    backend : {"auto", "c", "torch"}
        "auto": "c" where the kernels compile (a C compiler is found), else "torch".

    Notes
    -----
    Call with theta (P,); returns (Tensor (P, P), Tensor (P,), float). Matches the J^T J of
    `mlp_jacobian_flat` (and of torch.func) to rounding.
    """

    def __init__(self, X: torch.Tensor, y: torch.Tensor, n_hidden: int, backend: str = "auto"):
        check_backend(backend)
        self.xt = X.to(torch.float64).T.contiguous()  # (I, N)
        self.y = y.to(torch.float64).contiguous()
        self.n_hidden = int(n_hidden)
        self.layout = MLPLayout(self.xt.shape[0], self.n_hidden)
        if backend == "auto":
            backend = "c" if mlp_kernel.available() else "torch"
        self.backend = backend
        n_params = self.layout.size
        if backend == "c":
            self._kernel = mlp_kernel.MLPKernel(self.xt.numpy(), self.y.numpy(), self.n_hidden)
        else:
            self.jt = torch.empty((n_params, self.xt.shape[1]), dtype=torch.float64)
            self._jt_np = self.jt.numpy()  # shares memory
        self._seen: torch.Tensor | None = None  # the theta of the last residual evaluation
        # torch backend: (activations (H, N), residual (N,)) of the last residual evaluation
        self._cached: tuple[torch.Tensor | None, torch.Tensor | None] = (None, None)

    def _hidden(self, theta: torch.Tensor, out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """r = 1 / (exp(2 z) + 1) (H, N) of the hidden pre-activations z, and the residual (N,).

        tanh(z) = 1 - 2 r: torch's float64 exp is ~3x faster than its tanh, the form is exact to
        rounding in absolute terms and saturates cleanly (exp overflow gives r = 0, tanh = 1), and
        the output w2 . (1 - 2 r) + b2 needs no second pass over r.
        """
        w1, b1, w2, b2 = self.layout.split(theta.detach())
        r = torch.addmm(b1[:, None], w1, self.xt, beta=2.0, alpha=2.0, out=out)
        r.exp_().add_(1.0).reciprocal_()
        return r, (w2.sum() + b2 - self.y) - 2.0 * (w2 @ r)

    def residual(self, theta: torch.Tensor) -> torch.Tensor:
        """Training residual e (N,) at theta (P,); remembers the activations for the next call."""
        self._seen = None
        if self.backend == "c":
            self._kernel.residual(theta.detach().numpy())
            e = torch.from_numpy(self._kernel.e.copy())
        else:
            r, e = self._hidden(theta)
            self._cached = (r, e)
        self._seen = theta
        return e

    def loss(self, theta: torch.Tensor, bound: float = math.inf) -> float:
        """mean(e**2) at theta (P,), as `lm_minimize`'s ``trial_loss``: with the "c" backend it
        stops once the sum of squares passes bound N (1 + 1e-12) and then returns a value > bound
        (the margin covers the rounding of the division, so the accept/reject decision is exactly
        that of the full sum). A complete evaluation is remembered like `residual`'s."""
        if self.backend != "c":
            e = self.residual(theta)
            return float(e @ e) / e.numel()
        self._seen = None
        n = self._kernel.n
        limit = bound * n * (1.0 + 1e-12)
        sse = self._kernel.residual(theta.detach().numpy(), limit)
        if not sse > limit:  # complete (NaN included: it never passes the limit)
            self._seen = theta
        return sse / n

    def __call__(self, theta: torch.Tensor):
        if self._seen is not theta:
            self.residual(theta)
        i, n = self.xt.shape
        h, layout = self.n_hidden, self.layout
        if self.backend == "c":
            jtj_np, jte_np = self._kernel.normal_equations(theta.detach().numpy())
            e_np = self._kernel.e
            return torch.from_numpy(jtj_np.copy()), torch.from_numpy(jte_np.copy()), float(e_np @ e_np) / n
        r, e = self._cached
        if r is None or e is None:  # cannot happen: the residual call above fills the cache
            raise RuntimeError("MLPNormalEquations: no activations cached for theta")
        jt = self.jt  # rows in MLPLayout order
        a = jt[layout.w2]  # the d out/d w2 rows are the activations themselves
        torch.mul(r, -2.0, out=a).add_(1.0)
        w2 = layout.split(theta.detach())[2]
        d = jt[layout.b1]
        torch.mul(a, a, out=d)
        d.neg_().add_(1.0).mul_(w2[:, None])
        torch.mul(d[:, None, :], self.xt[None, :, :], out=jt[layout.W1].view(h, i, n))
        jt[layout.b2] = 1.0
        jtj = torch.from_numpy(self._jt_np @ self._jt_np.T)
        return jtj, jt @ e, float(e @ e) / n


@dataclass(frozen=True)
class RestartJob:
    """One random initialisation of a `NARXNetwork` fit: normalised data, split and settings."""

    seed: int
    x_train: torch.Tensor
    y_train: torch.Tensor
    x_val: torch.Tensor | None
    y_val: torch.Tensor | None
    settings: dict


def job_key(job: RestartJob) -> tuple:
    """What makes an LM run (`RestartJob`): its seed, settings and data. Two jobs of one key give
    the same result, so a pool runs each key once."""
    data = b"".join(np.ascontiguousarray(a.numpy()).tobytes() + repr(tuple(a.shape)).encode()
                    for a in (job.x_train, job.y_train, job.x_val, job.y_val) if a is not None)
    return job.seed, tuple(sorted(job.settings.items())), hashlib.sha256(data).hexdigest()


def fit_restart(job: RestartJob) -> LMResult:
    """Train one initialisation by LM on a single BLAS/torch thread (N P^2 ~ 2e7 flops per epoch:
    more threads only spin-wait; restarts run in parallel as processes instead)."""
    st = job.settings
    h = int(st["n_hidden"])
    backend = st.get("backend", "auto")
    normal_equations = MLPNormalEquations(job.x_train, job.y_train, h, backend=backend)
    # y_val is set together with x_val (`NARXNetwork.restart_jobs`)
    val = None if job.x_val is None else MLPNormalEquations(job.x_val, cast(torch.Tensor, job.y_val), h,
                                                            backend=backend)
    net = MLP(job.x_train.shape[1], h, seed=job.seed, init=st["init"])
    theta0 = torch.cat([p.detach().reshape(-1) for p in net.parameters()])
    with single_thread(st["n_threads"]):
        return lm_minimize(normal_equations.residual, theta0, normal_equations=normal_equations,
                           trial_loss=normal_equations.loss,
                           val_residual=None if val is None else val.residual,
                           val_loss=None if val is None else val.loss, mu=st["mu"], min_grad=st["min_grad"],
                           max_epochs=st["max_epochs"], max_fail=st["max_fail"])


@contextmanager
def single_thread(n_threads: int | None) -> Iterator[None]:
    if n_threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(int(n_threads))
    try:
        with threadpool_limits(int(n_threads), user_api="blas"):
            yield
    finally:
        torch.set_num_threads(previous)


class NARXNetwork(RegressorMixin, BaseEstimator):
    """One-step predictor y[k] = f(x[k]) by a 1-hidden-layer tanh network trained with LM.

    A scikit-learn regressor (`get_params`, `set_params`, `clone`, `score` as R², pipelines, grid
    searches, `sklearn.utils.estimator_checks.check_estimator`).

    Parameters
    ----------
    n_hidden : int
        Hidden tanh neurons (paper: 7).
    n_restarts : int
        Random initialisations trained; the one with the lowest validation loss is kept.
    seed : int
        Seed of the initialisations and of the random validation split.
    max_epochs, max_fail, mu, min_grad : LM settings (`bipedsym.learn.lm.lm_minimize`); trainlm defaults.
    val_fraction : float
        Share of the samples given to `fit` held out for early stopping, in [0, 1).
        0 disables validation (then restarts are compared on training loss).
    split : {"random", "last"}
        "random": a random subset, as MATLAB's dividerand; "last": the final block of samples.
    init : {"nguyen-widrow", "small"}
        Initialisation of `MLP`.
    n_threads : int or None
        torch and BLAS threads during fit (the global settings are restored afterwards). With
        N P^2 ~ 2e7 flops per epoch one thread is fastest; more threads spin-wait and collapse
        (measured 12x slower with 2 threads on 2 shared cores). For the seven coordinates run
        separate processes instead. None leaves torch's setting alone.
    backend : {"auto", "c", "torch"}
        How the LM epochs are computed (`MLPNormalEquations`): compiled kernels or torch
        operations; the same results to rounding. "auto": compiled where a C compiler is found.

    Attributes
    ----------
    model_ : MLP
        The kept network, working on normalised inputs and output.
    x_scaler_, y_scaler_ : MapMinMax
        Normalisers fitted on all samples given to fit (training + validation, as MATLAB does).
    result_ : LMResult
        The kept restart's LM result (absent on a loaded network: its history is not saved).
        LM record of the kept network (losses in normalised units).
    restarts_ : list of dict
        Per initialisation: "seed", "loss", "val_loss", "n_epochs", "stop_reason".
    n_features_in_ : int
    fit_time_s_ : float
        Wall time of fit, s.
    """

    _loaded_result: dict | None = None  # a loaded network's recorded stop reason and epochs

    def __init__(self, n_hidden: int = 7, n_restarts: int = 3, seed: int = 0, max_epochs: int = 1000,
                 max_fail: int = 6, mu: float = 1e-3, min_grad: float = 1e-7, val_fraction: float = 0.15,
                 split: str = "random", init: str = "nguyen-widrow", n_threads: int | None = 1,
                 backend: str = "auto"):
        self.n_hidden = n_hidden
        self.n_restarts = n_restarts
        self.seed = seed
        self.max_epochs = max_epochs
        self.max_fail = max_fail
        self.mu = mu
        self.min_grad = min_grad
        self.val_fraction = val_fraction
        self.split = split
        self.init = init
        self.n_threads = n_threads
        self.backend = backend

    def _check_hyper(self) -> None:
        if int(self.n_restarts) != self.n_restarts or self.n_restarts < 1:
            raise ValueError(f"n_restarts == {self.n_restarts!r}, must be an integer >= 1")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction == {self.val_fraction!r}, must be in [0, 1)")
        if self.split not in ("random", "last"):
            raise ValueError(f"split == {self.split!r}, must be one of ['last', 'random']")
        if self.n_threads is not None and (int(self.n_threads) != self.n_threads or self.n_threads < 1):
            raise ValueError(f"n_threads == {self.n_threads!r}, must be None or an integer >= 1")
        check_backend(self.backend)

    def fit(self, X: ArrayLike, y: ArrayLike) -> NARXNetwork:
        """Train on X (N, F), y (N,); returns self. The restarts run one after the other here;
        `bipedsym.pipeline.train` spreads the restarts of all seven networks over worker processes through
        `restart_jobs` / `fit_restart` / `set_restarts`, with the same result."""
        jobs = self.restart_jobs(X, y)
        return self.set_restarts(jobs, [fit_restart(job) for job in jobs])

    def restart_jobs(self, X, y) -> list[RestartJob]:
        """Normalise, split and seed the restarts of `fit` on X (N, F), y (N,): one picklable
        `RestartJob` per initialisation, to run by `fit_restart` anywhere (this process or a worker)."""
        self._check_hyper()
        # scikit-learn's checks: 2-D finite X, y of as many samples (a column y raveled, with a warning)
        X, y = validate_data(self, X, y, dtype=np.float64, y_numeric=True)
        self._t0 = time.perf_counter()
        n = X.shape[0]
        self.x_scaler_ = MapMinMax().fit(X)
        self.y_scaler_ = MapMinMax().fit(y)
        xn = torch.from_numpy(self.x_scaler_.transform(X))
        yn = torch.from_numpy(self.y_scaler_.transform(y))
        seeds = np.random.SeedSequence(self.seed).generate_state(self.n_restarts + 1)
        n_val = int(round(self.val_fraction * n))
        if n - n_val < 1:
            raise ValueError(f"only {n} samples: nothing left for training after val_fraction == {self.val_fraction}")
        if self.split == "random":
            order = np.random.default_rng(int(seeds[0])).permutation(n)
        else:
            order = np.arange(n)
        tr, va = torch.from_numpy(np.sort(order[:n - n_val])), torch.from_numpy(np.sort(order[n - n_val:]))
        settings = {k: getattr(self, k) for k in ("n_hidden", "init", "mu", "min_grad", "max_epochs", "max_fail",
                                                  "n_threads")}
        # "auto" is decided (and the kernels compiled) here, in the calling process, not in every worker;
        # the estimator keeps "auto", so a saved network refits wherever it is loaded.
        settings["backend"] = self.backend if self.backend != "auto" else (
            "c" if mlp_kernel.available() else "torch")
        return [RestartJob(seed=int(seeds[r + 1]), x_train=xn[tr], y_train=yn[tr], x_val=xn[va] if n_val else None,
                           y_val=yn[va] if n_val else None, settings=settings) for r in range(self.n_restarts)]

    def set_restarts(self, jobs: list[RestartJob], results: list[LMResult]) -> NARXNetwork:
        """Keep the best of the restarts' results (validation loss, else training loss); returns self."""
        if len(results) != len(jobs) or not results:
            raise ValueError(f"{len(results)} results for {len(jobs)} restart jobs")
        self.restarts_ = [{"seed": job.seed, "loss": res.loss, "val_loss": res.val_loss, "n_epochs": res.n_epochs,
                           "stop_reason": res.stop_reason} for job, res in zip(jobs, results, strict=True)]
        scores = [res.loss if res.val_loss is None else res.val_loss for res in results]
        self.result_: LMResult = results[int(np.argmin(scores))]  # first of equals, as a sequential loop keeps
        self.model_ = self._model_from(self.result_.params, self.n_features_in_)
        self.fit_time_s_ = time.perf_counter() - getattr(self, "_t0", time.perf_counter())
        return self

    def _model_from(self, theta: torch.Tensor, n_inputs: int) -> MLP:
        net = MLP(n_inputs, int(self.n_hidden), seed=0, init=self.init)
        with torch.no_grad():
            torch.nn.utils.vector_to_parameters(torch.as_tensor(theta, dtype=torch.float64), net.parameters())
        return net

    def predict(self, X: ArrayLike) -> np.ndarray:
        """One-step predictions (N,) in the units of y from X (N, F)."""
        if not hasattr(self, "model_"):
            raise NotFitted("NARXNetwork is not fitted yet; call fit(X, y) first or NARXNetwork.load(path)")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        xn = self.x_scaler_.transform(X)
        if mlp_kernel.portable() and mlp_kernel.available() and len(xn):
            # the kernels' forward pass: the same bits on every CPU (torch's tanh and matmul are not)
            k = mlp_kernel.MLPKernel(xn.T, np.zeros(len(xn)), int(self.n_hidden))
            k.residual(torch.nn.utils.parameters_to_vector(self.model_.parameters()).detach().numpy().copy())
            out = k.e.copy()
        else:
            with torch.no_grad():
                out = self.model_(torch.from_numpy(xn)).numpy()
        return self.y_scaler_.inverse_transform(out)

    def save(self, path) -> Path:
        """Write weights, normalisers and metadata to one .npz (suffix added if missing); returns the path."""
        path = Path(path).with_suffix(".npz")
        _io.write_bytes(path, self.to_npz())
        return path

    def to_npz(self) -> bytes:
        """The .npz `save` writes, as bytes: weights, normalisers and metadata."""
        if not hasattr(self, "model_"):
            raise RuntimeError("NARXNetwork is not fitted yet; call fit(X, y) before save")
        theta = torch.nn.utils.parameters_to_vector(self.model_.parameters()).detach().numpy()
        meta = {"format": "bipedsym.NARXNetwork/1", "params": self.get_params(), "n_features_in": self.n_features_in_,
                "restarts": self.restarts_, "fit_time_s": self.fit_time_s_,
                **(self._loaded_result if self._loaded_result is not None else
                   {"stop_reason": self.result_.stop_reason, "n_epochs": self.result_.n_epochs})}
        arrays = {"theta": theta, "meta": np.array(json.dumps(meta))}
        for name, sc in (("x", self.x_scaler_), ("y", self.y_scaler_)):
            for attr in ("xmin_", "xmax_", "gain_", "offset_"):
                arrays[f"{name}_{attr}"] = getattr(sc, attr)
        return _io.npz_bytes(**arrays)

    @classmethod
    def load(cls, path) -> NARXNetwork:
        """Read a network written by `save`; predictions are bit-identical to the saved one's.

        (`bipedsym.learn.surrogate.SavedNetwork.read` reads the same file without torch.)"""
        with np.load(Path(path), allow_pickle=False) as f:
            return cls.from_arrays({k: f[k] for k in f.files}, source=str(path))

    @classmethod
    def from_arrays(cls, arrays, source="arrays") -> NARXNetwork:
        """The network of the arrays `save` writes (theta, meta, x_/y_ scalers' xmin_, xmax_, gain_, offset_)."""
        meta = json.loads(str(arrays["meta"]))
        if meta.get("format") != "bipedsym.NARXNetwork/1":
            raise ValueError(f"{source} is not a saved NARXNetwork (format {meta.get('format')!r})")
        est = cls(**meta["params"])
        for name in ("x", "y"):
            sc = MapMinMax()
            for attr in ("xmin_", "xmax_", "gain_", "offset_"):
                setattr(sc, attr, arrays[f"{name}_{attr}"])
            sc.n_features_in_ = sc.gain_.size
            setattr(est, f"{name}_scaler_", sc)
        est.n_features_in_ = int(meta["n_features_in"])
        est.model_ = est._model_from(torch.from_numpy(arrays["theta"]), est.n_features_in_)
        est.restarts_, est.fit_time_s_ = meta["restarts"], meta["fit_time_s"]
        # The LM history is not saved (no result_); restarts_ and this keep the summary, so a loaded
        # network saves again (it raised AttributeError before).
        est._loaded_result = {"stop_reason": meta.get("stop_reason"), "n_epochs": meta.get("n_epochs")}
        return est
