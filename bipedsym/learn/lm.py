"""Levenberg-Marquardt for small least-squares problems, with the step control of MATLAB's trainlm.

Minimises the mean squared residual ``L(theta) = mean(e(theta)**2)`` over a flat parameter vector
``theta`` (P,), float64. Each epoch:

1. evaluate the residual e (N,) and its exact Jacobian J = de/dtheta (N, P);
2. solve the damped normal equations ``(J^T J + mu I) dx = -J^T e``;
3. accept ``theta + dx`` if it lowers L (then ``mu *= mu_dec``, floored at 1e-20 as trainlm does),
   otherwise ``mu *= mu_inc`` and solve again in the same epoch, until a step is accepted or
   ``mu > mu_max``.

Stops (checked at the start of each epoch, in trainlm's order) when the loss reaches ``goal``,
``max_epochs`` are done, ``mu > mu_max``, the gradient norm ``||J^T e||`` falls below ``min_grad``
(trainlm's measure, not divided by N), or the validation loss has failed to improve ``max_fail``
epochs in a row. With a validation set the returned parameters are the ones of the best
validation loss, as trainlm returns them.

Two entry points:

``lm_minimize(residual, theta0, ...)``
    any residual function of a flat vector; the Jacobian comes from torch.func (forward mode when
    P <= N, reverse mode otherwise) unless a closed-form ``jacobian`` is given.
``levenberg_marquardt(model, residual_fn, ...)``
    any torch.nn.Module: ``residual_fn(forward)`` gets a callable that runs the model with the
    trial parameters (``torch.func.functional_call``) and returns the residual (N,). The best
    parameters are written back into the model.

    >>> import torch
    >>> t = torch.linspace(0, 1, 20, dtype=torch.float64)
    >>> r = lm_minimize(lambda th: th[0] * torch.exp(th[1] * t) - 2 * torch.exp(-t), torch.tensor([1.0, 0.0]))
    >>> [round(v, 6) for v in r.params.tolist()]
    [2.0, -1.0]
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.linalg.lapack import dposv
from torch.func import functional_call, jacfwd, jacrev

from bipedsym.learn import mlp_kernel

#: trainlm's floor on mu after an accepted step: below it the damping is numerically meaningless.
MU_MIN = 1e-20

_EPS64 = float(np.finfo(np.float64).eps)

#: Why `lm_minimize` stopped: the loss reached the goal; the epoch budget; the damping ran above
#: mu_max; ||J^T e|| fell below min_grad (converged); the validation loss failed to improve max_fail
#: times; the gradient became non-finite (overflow: not convergence); the callback asked.
STOP_REASONS = ("goal", "max_epochs", "mu_max", "min_grad", "max_fail", "non_finite", "callback")


@dataclass
class LMResult:
    """What `lm_minimize` and `levenberg_marquardt` return.

    Attributes
    ----------
    params : Tensor (P,), float64
        Final parameters: those of the best validation loss when a validation residual was given,
        else the last accepted ones.
    loss : float
        Training loss mean(e**2) at `params`.
    val_loss : float or None
        Validation loss mean(e_val**2) at `params`.
    n_epochs : int
        Epochs run (each one Jacobian evaluation and one or more solves).
    best_epoch : int
        Epoch whose parameters were returned (0 = the initial ones).
    stop_reason : str
        One of ``STOP_REASONS``.
    n_fallback_solves : int
        Damped solves where Cholesky failed and the eigen-decomposition fallback was used.
    history : dict of lists
        Per epoch, index 0 the initial state: "loss", "val_loss" (None without validation),
        "mu" (mu when the epoch's Jacobian was taken), "grad_norm" (||J^T e||).
    """

    params: torch.Tensor
    loss: float
    val_loss: float | None
    n_epochs: int
    best_epoch: int
    stop_reason: str
    n_fallback_solves: int = 0
    history: dict = field(default_factory=dict)


def solve_damped(jtj: torch.Tensor, jte: torch.Tensor, mu: float) -> tuple[torch.Tensor, bool]:
    """Solve ``(J^T J + mu I) dx = -J^T e``.

    Parameters
    ----------
    jtj : Tensor (P, P)
        Gauss-Newton matrix J^T J (symmetric positive semi-definite).
    jte : Tensor (P,)
        Gradient half J^T e.
    mu : float
        Damping, >= 0.

    Returns
    -------
    dx : Tensor (P,)
    used_fallback : bool
        True when Cholesky failed or hit a pivot at rounding level (matrix numerically singular:
        tiny mu on a rank-deficient J) and the minimum-norm solution on the eigenvalues above
        n eps max(eigenvalue) was used instead; in the portable build (`bipedsym.cbuild`), whose
        solve must not depend on the CPU, dx is then NaN instead, a step that LM rejects.
    """
    # A factorisation can "succeed" on a numerically singular matrix with a pivot made of rounding
    # error; such a pivot (below n eps max|A_ii|, the noise floor of the eigenvalues) yields a huge
    # arbitrary step along the null space, so it counts as a failure too.
    n = jtj.shape[0]
    lapack = jtj.dtype == torch.float64 and jtj.device.type == "cpu"
    if lapack and mlp_kernel.portable() and mlp_kernel.available():
        # The portable build: a sequential Cholesky in place of LAPACK's CPU-dispatched one, so the
        # accept/reject decisions, and LM's whole path, are the same on every CPU.
        x, info, l_min, d_max = mlp_kernel.chol_solve(jtj.numpy(), mu, jte.numpy())
        if info == 0 and l_min ** 2 > n * _EPS64 * d_max and np.isfinite(x).all():
            return torch.from_numpy(x), False
        # No pseudo-inverse here: it would need LAPACK's eigensolver, CPU-dispatched. A system that
        # cannot be factored gets no step (NaN: lm_minimize rejects it and raises mu, which makes
        # J^T J + mu I factorable again).
        return torch.full((n,), math.nan, dtype=jtj.dtype), True
    elif lapack:
        # LAPACK directly (one dposv: factor and solve), on NumPy views: for P ~ 50 torch's per-call
        # overhead is 3x the factorisation itself. The transposed copy of the symmetric matrix is
        # the Fortran-ordered array LAPACK wants; adding mu to the diagonal only is exactly jtj + mu I.
        an = jtj.numpy().copy().T
        diag = np.einsum("ii->i", an)  # a view
        diag += mu
        diag_max = diag.max()
        chol, x, info = dposv(an, -jte.numpy(), lower=0, overwrite_a=1)
        if info == 0 and np.einsum("ii->i", chol).min() ** 2 > n * _EPS64 * diag_max and np.isfinite(x).all():
            return torch.from_numpy(x), False
    eps = torch.finfo(jtj.dtype).eps
    a = jtj + mu * torch.eye(n, dtype=jtj.dtype)
    if not lapack:
        chol, info = torch.linalg.cholesky_ex(a)
        if int(info) == 0 and bool(torch.diagonal(chol).min() ** 2 > n * eps * torch.diagonal(a).max()):
            dx = torch.cholesky_solve(-jte.unsqueeze(-1), chol).squeeze(-1)
            if bool(torch.isfinite(dx).all()):
                return dx, False
    # Pseudo-inverse on the numerically non-zero eigenvalues: the step stays in the directions the
    # data determine, instead of blowing up along the null space.
    w, v = torch.linalg.eigh(0.5 * (a + a.T))
    keep = w > w.abs().max().clamp_min(torch.finfo(a.dtype).tiny) * a.shape[0] * torch.finfo(a.dtype).eps
    coef = torch.where(keep, (v.T @ -jte) / torch.where(keep, w, torch.ones_like(w)), torch.zeros_like(w))
    return v @ coef, True


def _check_hyper(mu, mu_dec, mu_inc, mu_max, min_grad, max_epochs, max_fail, goal) -> None:
    if not (mu > 0 and math.isfinite(mu)):
        raise ValueError(f"mu == {mu!r}, must be > 0 and finite")
    if not 0 < mu_dec < 1:
        raise ValueError(f"mu_dec == {mu_dec!r}, must be in (0, 1)")
    if not mu_inc > 1:
        raise ValueError(f"mu_inc == {mu_inc!r}, must be > 1")
    if not mu_max > mu:
        raise ValueError(f"mu_max == {mu_max!r}, must be > mu == {mu!r}")
    if not min_grad >= 0:
        raise ValueError(f"min_grad == {min_grad!r}, must be >= 0")
    if int(max_epochs) != max_epochs or max_epochs < 0:
        raise ValueError(f"max_epochs == {max_epochs!r}, must be an integer >= 0")
    if int(max_fail) != max_fail or max_fail < 1:
        raise ValueError(f"max_fail == {max_fail!r}, must be an integer >= 1")
    if not goal >= 0:
        raise ValueError(f"goal == {goal!r}, must be >= 0")


def _auto_jacobian(residual: Callable, n_params: int, n_res: int) -> Callable:
    # Forward mode costs P passes, reverse mode N: pick the cheaper for the problem's shape.
    jac = jacfwd(residual) if n_params <= n_res else jacrev(residual)

    def both(theta):
        return residual(theta), jac(theta)

    return both


def _normal_equations_from(jacobian: Callable) -> Callable:
    def normal_equations(theta):
        e, jac = jacobian(theta)
        e, jac = e.detach(), jac.detach().reshape(e.numel(), -1)
        return jac.T @ jac, jac.T @ e, float(torch.mean(e * e))

    return normal_equations


def lm_minimize(
    residual: Callable[[torch.Tensor], torch.Tensor],
    theta0,
    *,
    jacobian: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None,
    normal_equations: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, float]] | None = None,
    trial_loss: Callable[[torch.Tensor, float], float] | None = None,
    val_residual: Callable[[torch.Tensor], torch.Tensor] | None = None,
    val_loss: Callable[[torch.Tensor], float] | None = None,
    mu: float = 1e-3,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 1e10,
    min_grad: float = 1e-7,
    max_epochs: int = 1000,
    max_fail: int = 6,
    goal: float = 0.0,
    callback: Callable[[int, dict], bool | None] | None = None,
) -> LMResult:
    """Levenberg-Marquardt on a flat parameter vector (trainlm step control, see module doc).

    Parameters
    ----------
    residual : callable, Tensor (P,) -> Tensor (N,)
        Training residual e(theta), differentiable by torch.func when `jacobian` is None.
    theta0 : array-like (P,)
        Initial parameters; converted to float64.
    jacobian : callable, Tensor (P,) -> (Tensor (N,), Tensor (N, P)), optional
        Residual and its exact Jacobian in one call (e.g. closed form). Default: torch.func.
    normal_equations : callable, Tensor (P,) -> (Tensor (P, P), Tensor (P,), float), optional
        J^T J, J^T e and mean(e**2) in one call, for models that can form them faster than J itself
        (e.g. a symmetric rank-k update). Takes precedence over `jacobian`.
    trial_loss : callable, (Tensor (P,), float) -> float, optional
        ``trial_loss(theta, bound)``: the training loss mean(e**2) at a trial step, allowed to stop
        early and return any value >= bound once the loss is certain to be >= bound (the step is
        then rejected whatever the exact value). Default: mean(residual(theta)**2) in full.
    val_residual : callable, Tensor (P,) -> Tensor (M,), optional
        Validation residual: enables early stopping after `max_fail` non-improving epochs and the
        return of the best-validation parameters.
    val_loss : callable, Tensor (P,) -> float, optional
        mean(val_residual(theta)**2) computed by the caller (e.g. in a fixed summation order);
        default: from `val_residual` by torch. Needs `val_residual`.
    mu, mu_dec, mu_inc, mu_max : float
        Initial damping (> 0), its factor after an accepted step (in (0, 1)), after a rejected one
        (> 1), and the damping that stops training.
    min_grad : float
        Stop when ||J^T e|| < min_grad.
    max_epochs, max_fail : int
        Epoch budget; consecutive epochs without validation improvement that stop training.
    goal : float
        Stop when the training loss is <= goal.
    callback : callable(epoch, info) -> bool or None, optional
        Called after each epoch with info keys "loss", "val_loss", "mu", "grad_norm", "params";
        returning True stops training (stop_reason "callback").

    Returns
    -------
    LMResult
    """
    _check_hyper(mu, mu_dec, mu_inc, mu_max, min_grad, max_epochs, max_fail, goal)
    theta = torch.as_tensor(theta0, dtype=torch.float64).detach().clone().reshape(-1)
    if not bool(torch.isfinite(theta).all()):
        bad = int((~torch.isfinite(theta)).sum())
        raise ValueError(f"theta0 has {bad} non-finite entries of {theta.numel()}: LM needs a finite start")
    e = residual(theta).detach()
    if e.ndim != 1:
        raise ValueError(f"residual must return a 1-D tensor (N,), got shape {tuple(e.shape)}")
    if bool(torch.isnan(e).any()):
        raise ValueError(f"the residual at theta0 holds NaN ({int(torch.isnan(e).sum())} of {e.numel()} entries): "
                         f"LM cannot start there (non-finite data or targets?)")
    if normal_equations is None:
        if jacobian is None:
            jacobian = _auto_jacobian(residual, theta.numel(), e.numel())
        normal_equations = _normal_equations_from(jacobian)

    def loss_of(res):
        return float(torch.mean(res * res))

    if val_loss is not None and val_residual is None:
        raise ValueError("val_loss needs val_residual (it replaces only how the validation loss is summed)")
    val_sum = val_loss  # `val` below is the running validation loss
    if trial_loss is None:
        def trial_loss(th, bound):
            return loss_of(residual(th).detach())
        loss = loss_of(e)
    else:
        loss = trial_loss(theta, math.inf)  # the caller's own sum, so every loss compared is summed alike

    def val_loss_of(th) -> float | None:
        if val_residual is None:
            return None
        return float(val_sum(th)) if val_sum is not None else loss_of(val_residual(th).detach())

    val = val_loss_of(theta)
    # A non-finite initial validation loss (an overflowing start) counts as infinitely bad, so the
    # first finite one improves on it and early stopping still works.
    # (params, loss, validation loss, epoch); the validation loss is None only without validation,
    # where `val` is None at every epoch too, so it is a float wherever it is compared
    best: tuple[torch.Tensor, float, Any, int] = (
        theta.clone(), loss, val if val is None or math.isfinite(val) else math.inf, 0)
    history = {"loss": [loss], "val_loss": [val], "mu": [], "grad_norm": []}
    n_fallback, val_fail, epoch, stop = 0, 0, 0, None
    while True:
        jtj, jte, _ = normal_equations(theta)
        # exactly rounded sum of squares: the min_grad test does not hang on the CPU's vector width
        grad_norm = math.sqrt(math.fsum(v * v for v in jte.tolist()))
        history["mu"].append(mu)
        history["grad_norm"].append(grad_norm)
        if loss <= goal:
            stop = "goal"
        elif epoch >= max_epochs:
            stop = "max_epochs"
        elif mu > mu_max:
            stop = "mu_max"
        elif grad_norm < min_grad:
            stop = "min_grad"
        elif not math.isfinite(grad_norm):
            stop = "non_finite"
        elif val_fail >= max_fail:
            stop = "max_fail"
        if stop is not None:
            break
        epoch += 1
        while mu <= mu_max:
            dx, fell_back = solve_damped(jtj, jte, mu)
            n_fallback += fell_back
            trial = theta + dx
            loss_trial = trial_loss(trial, loss)
            if loss_trial < loss:  # NaN compares False: a blown-up step counts as rejected
                theta, loss = trial, loss_trial
                mu = max(mu * mu_dec, MU_MIN)
                break
            mu *= mu_inc
        val = val_loss_of(theta)
        history["loss"].append(loss)
        history["val_loss"].append(val)
        if val is None:
            best = (theta, loss, None, epoch)
        elif val < best[2]:
            best, val_fail = (theta, loss, val, epoch), 0
        elif val > best[2]:
            val_fail += 1
        if callback is not None and callback(epoch, {"loss": loss, "val_loss": val, "mu": mu,
                                                     "grad_norm": grad_norm, "params": theta}):
            stop = "callback"
            break
    params, best_loss, best_val, best_epoch = best
    return LMResult(params=params, loss=best_loss, val_loss=best_val, n_epochs=epoch, best_epoch=best_epoch,
                    stop_reason=stop, n_fallback_solves=n_fallback, history=history)


def flat_params(model: torch.nn.Module) -> torch.Tensor:
    """The model's parameters, in `named_parameters` order, as one float64 vector (P,)."""
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()]).to(torch.float64)


def unflatten_params(model: torch.nn.Module, theta: torch.Tensor) -> dict[str, torch.Tensor]:
    """Split a flat vector (P,) into a name -> tensor dict shaped like the model's parameters."""
    out, i = {}, 0
    for name, p in model.named_parameters():
        out[name] = theta[i:i + p.numel()].reshape(p.shape).to(p.dtype)
        i += p.numel()
    if i != theta.numel():
        raise ValueError(f"theta has {theta.numel()} entries, the model has {i} parameters")
    return out


def levenberg_marquardt(
    model: torch.nn.Module,
    residual_fn: Callable[[Callable], torch.Tensor],
    *,
    val_fn: Callable[[Callable], torch.Tensor] | None = None,
    jacobian: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None,
    **hyper,
) -> LMResult:
    """Train a torch module by Levenberg-Marquardt; the best parameters are loaded into it.

    Parameters
    ----------
    model : torch.nn.Module
        Small model (P up to a few hundred parameters: J^T J is P x P). Use float64 parameters;
        float32 ones are trained in float64 and cast back when written.
    residual_fn : callable(forward) -> Tensor (N,)
        Training residual. `forward(*args, **kwargs)` runs `model` with the trial parameters, so
        ``residual_fn = lambda f: f(X).squeeze(-1) - y`` fits y. Calling ``residual_fn(model)``
        must give the same residual at the model's current parameters.
    val_fn : callable(forward) -> Tensor (M,), optional
        Validation residual, same convention; enables early stopping.
    jacobian : callable, Tensor (P,) -> (Tensor (N,), Tensor (N, P)), optional
        Closed-form residual and Jacobian over the flat parameter vector (order of
        `model.parameters()`); default exact Jacobian by torch.func.
    **hyper
        mu, mu_dec, mu_inc, mu_max, min_grad, max_epochs, max_fail, goal, callback of `lm_minimize`.

    Returns
    -------
    LMResult
    """

    def as_residual(fn):
        def residual(theta):
            params = unflatten_params(model, theta)
            return fn(lambda *args, **kwargs: functional_call(model, params, args, kwargs)).reshape(-1)

        return residual

    result = lm_minimize(as_residual(residual_fn), flat_params(model), jacobian=jacobian,
                         val_residual=None if val_fn is None else as_residual(val_fn), **hyper)
    with torch.no_grad():
        for p, value in zip(model.parameters(), unflatten_params(model, result.params).values(), strict=True):
            p.copy_(value)
    return result
