"""Identified physics: the body parameters estimated from a recorded run by least squares.

The equations of motion are linear in 10 base parameters, products of the unknown masses, centre-
of-mass distances and inertias (derived and lumped by ``derive/regressor.py``; names in
`BASE_PARAMETERS`)::

    A(q) q'' - b(q, q', M, F) = Y(q, q', q'', F) theta - y0(q, M, F)        (the lengths l1, l2 and
    A(q) q' = Y_p(q, q') theta,   f = dT/dq - dV/dq + Q = Y_f(q, q', F) theta + y0      g known)

`identify` stacks one equation per recorded interval, solves for theta by least squares and turns
theta into the paper's parameters.

Which equation per interval (measured: `identify`'s docstring, ``tests/test_identify.py``): a
recorded sample holds q, q' at the end of its interval and M, F as means over it. The default
``estimator="momentum"`` integrates the equations over each interval,

    [A q']_{k-1}^{k} - integral f dt = 0,   i.e.
    (Y_p(k) - Y_p(k-1)) theta / dt - (mean of Y_f over the interval) theta = y0(mid, M[k], F[k]),

with the smooth part of Y_f (dT/dq - dV/dq) by the trapezoid rule on the two recorded states and
the force part at the interval's midpoint with the recorded mean F: the momentum difference is
exact, whatever happens inside the interval (an impact included), and the moments enter exactly
as their mean. ``"midpoint"`` evaluates Y at the midpoint state with q'' = (q'[k] - q'[k-1]) / dt
(the same data, A held constant over the interval); ``"central"`` puts q'' = (q'[k+1] - q'[k-1])
/ 2 dt at the recorded state, with the means of the two neighbouring intervals' M and F.

Least squares: rows weighted per coordinate by the inverse RMS of a first fit's residual (the
seven equations have different units and errors), columns scaled to unit norm;
``numpy.linalg.lstsq``. The condition number is that of the weighted, scaled regressor; above
`MAX_CONDITION` the data do not identify theta and `identify` raises a ValueError naming the
base parameters the data leave undetermined.

From theta to the paper's parameters: with point-mass links (``inertias=False``, the paper's
model, I0 = I1 = I2 = 0) the six unknowns m0, m1, m2, r0, r1, r2 follow in closed form -- r0
directly (the tip forces' lever arm), m1 + m2 = ((m1 + m2) r0) / r0, m2 = (m2 r2)^2 / (I2 + m2
r2^2), r2 = (I2 + m2 r2^2) / (m2 r2), m1 = (m1 + m2) - m2, r1 = ((m1 r1 + m2 l1) - m2 l1) / m1,
m0 = total - 2 (m1 + m2) -- and the four equations to spare (I0 + 2 (m1 + m2) r0^2, I1 + m1 r1^2
+ m2 l1^2, and the two products with r0) are the consistency check (`Identified.consistency`);
a Gauss-Newton fit of the six to all ten, weighted by the least-squares normal matrix, then
uses every equation. With free inertias (``inertias=True``) one leg direction is lost: the data
identify m0, r0, I0, m1 + m2 and the leg combinations m1 r1 + m2 l1, I1 + m1 r1^2 + m2 l1^2,
m2 r2, I2 + m2 r2^2 -- not m1, m2, r1, r2, I1, I2 one by one. l0 enters no equation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._generated import numpy_model
from bipedsym._validate import choice, finite_array
from bipedsym.model import backends
from bipedsym.model.params import Params

if TYPE_CHECKING:
    from bipedsym.pipeline.dataset import WalkData
    from bipedsym.sim.run import Trajectory

BASE_PARAMETERS: tuple[str, ...] = numpy_model.BASE_PARAMETERS
KNOWN: tuple[str, ...] = numpy_model.KNOWN  # ('l1', 'l2', 'g'): the regressor's known constants
N_BASE = len(BASE_PARAMETERS)
ESTIMATORS = ("momentum", "midpoint", "central")
#: Above this condition number of the weighted, column-scaled regressor the estimate would lose
#: more than half of float64's 16 digits: the data do not identify the parameters.
MAX_CONDITION = 1e8
#: A base parameter whose standard error exceeds this share of its estimate is not identified (noise
#: fitted as motion: a robot that stands still under noisy sensors).
MAX_RELATIVE_STD = 0.2
#: The parameters the point-mass model identifies, and those it holds at zero.
POINT_MASS_PARAMETERS = ("m0", "m1", "m2", "r0", "r1", "r2")
#: What the free-inertia model identifies (beyond the base set itself).
INERTIA_ESTIMATES = ("m0", "r0", "I0", "m1 + m2", *BASE_PARAMETERS[4:8])


def _evaluate(name: str, backend: str, *args: np.ndarray) -> np.ndarray:
    """A regressor function on batched arrays, by either backend."""
    return backends.evaluate(name, backend, *args)


def _known(known) -> np.ndarray:
    if isinstance(known, Params):
        return np.array([getattr(known, n) for n in KNOWN])
    return finite_array(known, "known", len(KNOWN))


def regressor(q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, M: ArrayLike, F: ArrayLike, known: ArrayLike, *,
              backend: str = "numpy") -> tuple[np.ndarray, np.ndarray]:
    """(Y, y0) with A(q) q'' - b(q, q', M, F) = Y theta - y0 for theta = `base_parameters(p)`.

    Parameters
    ----------
    q, qd, qdd : (..., 7) coordinates and their first and second derivatives, m, rad and per s, s^2
    M : (..., 4) joint moments, N m;  F : (..., 4) tip forces, N
    known : a `Params` (only l1, l2, g are read) or an array (..., 3) [l1, l2, g], m and m/s^2

    Returns
    -------
    Y : (..., 7, 10);  y0 : (..., 7), N and N m (the parameter-free generalised force).
    """
    choice(backend, "backend", backends.BACKENDS)
    q, qd, qdd = (finite_array(v, n, 7) for v, n in ((q, "q"), (qd, "qd"), (qdd, "qdd")))
    M, F, k = finite_array(M, "M", 4), finite_array(F, "F", 4), _known(known)
    return _evaluate("regressor", backend, q, qd, qdd, F, k), _evaluate("regressor_known", backend, q, M, F, k)


def base_parameters(p: Params | ArrayLike, *, backend: str = "numpy") -> np.ndarray:
    """theta(p), (..., 10): the base parameters of a `Params` (or of arrays (..., 13) of them)."""
    a = p.as_array() if isinstance(p, Params) else finite_array(p, "p", len(Params.names()))
    return _evaluate("base_parameters", backend, a)


@dataclass(frozen=True)
class Identified:
    """What `identify` found. Attributes:

    params : `Params` with the identified values (l0, l1, l2, g as given), or None where the data
        identify only combinations (``inertias=True``)
    estimates : {name: value} every identified quantity by its paper name (SI units)
    base, base_std : {base parameter: estimate}, {base parameter: standard error} (from the
        residual; on noise-free data the residual is the estimator's discretisation error)
    condition : condition number of the weighted, column-scaled regressor
    residual_rms : RMS residual of the equations, per coordinate [x0, y0, alpha, ...] (N, N m)
    residual_relative : RMS residual / RMS right-hand side, all equations together
    consistency : the point-mass model's four equations to spare, each as (value implied by the
        other estimates) / (its own estimate) - 1; empty for ``inertias=True``
    not_identifiable : what the data and model cannot determine, with the reason
    estimator, intervals, n_equations : how the estimate was made
    """

    params: Params | None
    estimates: dict[str, float]
    base: dict[str, float]
    base_std: dict[str, float]
    condition: float
    residual_rms: tuple[float, ...]
    residual_relative: float
    consistency: dict[str, float]
    not_identifiable: tuple[str, ...]
    estimator: str
    intervals: int
    n_equations: int
    noise: float | None = None

    def relative_errors(self, true: Params) -> dict[str, float]:
        """{name: estimate / true - 1} for every estimate whose true value is nonzero."""
        values = _quantities(true)
        return {name: value / values[name] - 1 for name, value in self.estimates.items() if values[name] != 0}

    def to_dict(self) -> dict:
        """Plain JSON-ready record (results/identified.json)."""
        return {
            "params": None if self.params is None else self.params.as_dict(),
            "estimates": self.estimates, "base": self.base, "base_std": self.base_std,
            "condition": self.condition, "residual_rms": list(self.residual_rms),
            "residual_relative": self.residual_relative, "consistency": self.consistency,
            "not_identifiable": list(self.not_identifiable), "estimator": self.estimator,
            "intervals": self.intervals, "n_equations": self.n_equations, "noise": self.noise,
        }


def _quantities(p: Params) -> dict[str, float]:
    """Every quantity `identify` may estimate, by its name, for a known robot."""
    named = {n: float(getattr(p, n)) for n in (*POINT_MASS_PARAMETERS, "I0")}
    named.update(zip(BASE_PARAMETERS, base_parameters(p).tolist(), strict=True))
    named["m1 + m2"] = p.m1 + p.m2
    return named


def _noisy(data, noise: float, seed: int):
    """q, qd, M, F with Gaussian noise of `noise` x each channel's standard deviation."""
    rng = np.random.default_rng(seed)
    out = []
    for a in (data.q, data.qd, data.M, data.F):
        a = np.asarray(a, dtype=float)
        out.append(a + rng.normal(size=a.shape) * noise * a.std(axis=0))
    return out


def _equations(t, q, qd, M, F, k, estimator: str, intervals: int):
    """Stacked equations G theta = h: G (n, 7, 10), h (n, 7), in N and N m."""
    if estimator == "central":
        dt2 = (t[2:] - t[:-2])[:, None]
        qdd = (qd[2:] - qd[:-2]) / dt2
        Mc, Fc = (M[1:-1] + M[2:]) / 2, (F[1:-1] + F[2:]) / 2
        G = numpy_model.regressor(q[1:-1], qd[1:-1], qdd, Fc, k)
        h = numpy_model.regressor_known(q[1:-1], Mc, Fc, k)
    else:
        dt = (t[1:] - t[:-1])[:, None]
        qm, qdm = (q[1:] + q[:-1]) / 2, (qd[1:] + qd[:-1]) / 2
        Mk, Fk = M[1:], F[1:]  # interval k runs from sample k-1 to sample k; M[k], F[k] are its means
        h = numpy_model.regressor_known(qm, Mk, Fk, k)
        if estimator == "midpoint":
            G = numpy_model.regressor(qm, qdm, (qd[1:] - qd[:-1]) / dt, Fk, k)
        else:
            Yp = numpy_model.momentum_regressor(q, qd, k)
            zero = np.zeros_like(F[:1])
            Yf = numpy_model.force_regressor(q, qd, zero, k)  # dT/dq - dV/dq at the recorded states
            Yf_force = numpy_model.force_regressor(qm, np.zeros_like(qm), Fk, k) - numpy_model.force_regressor(
                qm, np.zeros_like(qm), zero, k)
            G = (Yp[1:] - Yp[:-1]) / dt[..., None] - (Yf[1:] + Yf[:-1]) / 2 - Yf_force
    if intervals > 1:
        n = len(G) // intervals * intervals
        G = G[:n].reshape(-1, intervals, 7, N_BASE).mean(axis=1)
        h = h[:n].reshape(-1, intervals, 7).mean(axis=1)
    return G, h


def _solve(G, h):
    """Row-weighted, column-scaled least squares: theta, its covariance, the condition number, the
    residual (n, 7) and the scaled regressor's singular values and right singular vectors."""
    w = np.ones(7)
    for _ in range(2):  # unweighted, then each coordinate's equations by 1 / RMS of its residual
        A = (G * w[:, None]).reshape(-1, N_BASE)
        y = (h * w).reshape(-1)
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        z, _, _, s = np.linalg.lstsq(A / scale, y, rcond=None)
        theta = z / scale
        r = np.einsum("nij,j->ni", G, theta) - h
        rms = np.sqrt(np.mean(r**2, axis=0))
        w = 1 / np.where(rms > 0, rms, 1.0)
    condition = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    _, _, vt = np.linalg.svd(A / scale, full_matrices=False)
    dof = max(A.shape[0] - N_BASE, 1)
    sigma2 = float(np.sum((A @ theta - y) ** 2) / dof)
    cov = sigma2 * np.linalg.pinv((A / scale).T @ (A / scale)) / np.outer(scale, scale)
    return theta, cov, condition, r, s, vt


def identify(data: WalkData | Trajectory, *, window: slice = slice(None), noise: float | None = None, seed: int = 0,
             known: Params | None = None, inertias: bool = False, estimator: str = "momentum",
             intervals: int = 1) -> Identified:
    """Estimate the body parameters from a recorded run by least squares (see the module docstring).

    Parameters
    ----------
    data : a data set (`bipedsym.pipeline.dataset.load`) or a `Trajectory`: t (N,) s, q, qd (N, 7)
        at the sample instants, M (N, 4) N m and F (N, 4) N as means over each sample's interval
    window : the samples to use (a slice with step 1; interval k joins samples k-1 and k)
    noise : if given, add Gaussian noise of `noise` x each channel's standard deviation to q, qd,
        M and F first (a robustness study; `seed` seeds it)
    known : the known constants l0, l1, l2, g (default: the data set's recorded ``meta["params"]``)
    inertias : False (default) for the paper's point-mass links, I0 = I1 = I2 = 0; True to leave
        the inertias free (then only combinations of the leg parameters are identified)
    estimator : "momentum" (default, measured best), "midpoint" or "central"
    intervals : average this many consecutive interval equations into one (>= 1). For the momentum
        form this is the same equation over a longer interval (the momenta telescope), so noise on
        q' enters once per `intervals` samples: with noisy data use 8 (measured below)

    Raises
    ------
    ValueError
        Naming the reason: a window that holds too few samples; data that do not identify the base
        parameters (the weighted, scaled regressor's condition number above `MAX_CONDITION`: a
        robot standing still; or a standard error above `MAX_RELATIVE_STD` of its estimate: noise
        fitted as motion); estimates that describe no valid `Params`.

    Notes
    -----
    Measured on a 3-5 s simulated walk of the default robot (5 ms samples, RK4 at 0.5 ms):
    noise-free, the momentum form recovers m0, m1, m2, r0, r1, r2 to 2e-4 relative (condition
    number 12-18), the midpoint form to 5e-3, the central form to 1e-2; with 1 % noise on q, q', M
    and F, up to 10 % (m2) with intervals=1 and about 1 % with intervals=8 (errors in the
    variables: the noise on q' divided by dt biases the inertia terms).
    """
    choice(estimator, "estimator", ESTIMATORS)
    if not isinstance(window, slice) or window.step not in (None, 1):
        raise ValueError(f"window == {window!r}, must be a slice with step 1")
    if isinstance(intervals, bool) or not isinstance(intervals, int) or intervals < 1:
        raise ValueError(f"intervals == {intervals!r}, must be an integer >= 1")
    known = _known_params(data, known)
    k = _known(known)
    t = finite_array(data.t, "t")[window]
    if noise is not None:
        if isinstance(noise, bool) or not (isinstance(noise, int | float) and 0 <= noise < 1):
            raise ValueError(f"noise == {noise!r}, must be a fraction in [0, 1) of each channel's std")
        arrays = _noisy(data, float(noise), seed)
    else:
        arrays = [data.q, data.qd, data.M, data.F]
    q, qd, M, F = (finite_array(a, n, s)[window] for a, n, s in zip(arrays, ("q", "qd", "M", "F"), (7, 7, 4, 4),
                                                                    strict=True))
    rows = (len(t) - 1 - (estimator == "central")) // intervals  # each row holds the 7 equations
    if 7 * rows < 2 * N_BASE:
        need = -(-2 * N_BASE // 7) * intervals + 1 + (estimator == "central")
        raise ValueError(f"window holds {len(t)} samples, {7 * max(rows, 0)} equations for {N_BASE} base parameters; "
                         f"identification needs at least {need} samples (twice as many equations as unknowns)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must increase strictly within the window")
    G, h = _equations(t, q, qd, M, F, k, estimator, intervals)
    theta, cov, condition, r, s, vt = _solve(G, h)
    still = float(np.max(np.abs(qd[:, 2:]))) if len(qd) else 0.0
    if not condition < MAX_CONDITION:
        weak = vt[s < s[0] / MAX_CONDITION]
        raise ValueError(_not_identified(f"condition number {condition:.1e}, above {MAX_CONDITION:.0e}",
                                         _chiefly(weak), len(weak), still))
    std = np.sqrt(np.maximum(np.diag(cov), 0))
    relative = std / np.maximum(np.abs(theta), np.finfo(float).tiny)
    if np.any(relative > MAX_RELATIVE_STD):
        loose = [j for j in np.argsort(-relative) if relative[j] > MAX_RELATIVE_STD]
        names = ", ".join(f"{BASE_PARAMETERS[j]} = {theta[j]:.3g} +- {std[j]:.2g}" for j in loose[:3])
        raise ValueError(_not_identified(f"condition number {condition:.1e}, but standard errors above "
                                         f"{MAX_RELATIVE_STD:.0%} of the estimate", names, len(loose), still))
    base = dict(zip(BASE_PARAMETERS, theta.tolist(), strict=True))
    base_std = dict(zip(BASE_PARAMETERS, std.tolist(), strict=True))
    consistency: dict[str, float]
    params: Params | None
    not_identifiable: tuple[str, ...]
    if inertias:
        estimates, consistency, params = _inertia_model(theta, cov), {}, None
        not_identifiable = (
            "l0: enters no equation (drawing only)",
            "m1, m2, r1, r2, I1, I2 one by one: with free inertias the data identify only m1 + m2, "
            "l1*m2 + m1*r1, I1 + l1**2*m2 + m1*r1**2, m2*r2 and I2 + m2*r2**2 (fix one, e.g. m2, for the rest)",
        )
    else:
        estimates, consistency = _point_mass_model(theta, cov, known)
        try:
            params = known.replace(**estimates, I0=0.0, I1=0.0, I2=0.0)
        except ValueError as exc:
            raise ValueError(f"the estimates describe no robot ({exc}): the data do not identify the parameters "
                             f"well enough (condition number {condition:.1e}, largest relative standard error "
                             f"{np.max(relative):.1e}); use more or less noisy data, or intervals > 1") from None
        not_identifiable = ("l0: enters no equation (drawing only)",)
    return Identified(
        params=params, estimates=estimates, base=base, base_std=base_std, condition=condition,
        residual_rms=tuple(np.sqrt(np.mean(r**2, axis=0)).tolist()),
        residual_relative=float(np.sqrt(np.mean(r**2)) / np.sqrt(np.mean(h**2))),
        consistency=consistency, not_identifiable=not_identifiable, estimator=estimator,
        intervals=intervals, n_equations=int(h.size), noise=noise,
    )


def _known_params(data, known: Params | None) -> Params:
    if known is not None:
        if not isinstance(known, Params):
            raise ValueError(f"known must be a Params (its l0, l1, l2, g are used), got {type(known).__name__}")
        return known
    recorded = getattr(data, "meta", None) or {}
    if "params" not in recorded:
        raise ValueError("the data record no params; pass known=Params(l1=..., l2=..., g=...) (the known lengths)")
    return Params.from_mapping(recorded["params"])


def _chiefly(directions: np.ndarray) -> str:
    """The base parameters that weigh most in the undetermined `directions` (rows, unit vectors)."""
    weight = np.linalg.norm(directions, axis=0)
    order = [j for j in np.argsort(-weight) if weight[j] > 0.3]
    return ", ".join(BASE_PARAMETERS[j] for j in order)


def _not_identified(how: str, which: str, count: int, still: float) -> str:
    """The failure message: how it shows, which base parameters, and why."""
    if still == 0:
        why = ("the robot stands still (every joint's q' is 0): standing still gives one static balance of "
               "gravity and the ground forces, and never excites the inertia terms")
    elif still < 0.05:
        why = f"the robot barely moves (largest joint speed {still:.1e} rad/s): the inertia terms are not excited"
    else:
        why = ("the motion does not excite every direction of the dynamics, or noise swamps it (intervals > 1 "
               "averages it down)")
    return (f"the data do not identify the body parameters ({how}; {count} of {N_BASE} base parameters "
            f"undetermined, chiefly {which}): {why}; record a run that moves every joint (e.g. a walk)")


def _jacobian(fun, x, h=1e-6):
    f0 = fun(x)
    J = np.empty((f0.size, x.size))
    for j in range(x.size):
        step = h * max(abs(x[j]), 1e-3)
        e = np.zeros_like(x)
        e[j] = step
        J[:, j] = (fun(x + e) - fun(x - e)) / (2 * step)
    return J


def _gauss_newton(fun, x0, theta, cov, iterations: int = 20):
    """min (fun(x) - theta)^T cov^-1 (fun(x) - theta) from x0."""
    W = np.linalg.pinv(cov)
    x = x0.copy()
    for _ in range(iterations):
        r = fun(x) - theta
        J = _jacobian(fun, x)
        step = np.linalg.solve(J.T @ W @ J, -J.T @ W @ r)
        x = x + step
        if np.max(np.abs(step) / np.maximum(np.abs(x), 1e-12)) < 1e-13:
            break
    return x


def _point_mass_model(theta, cov, known: Params) -> tuple[dict[str, float], dict[str, float]]:
    total, r0, s0, j0, a1, j1, b2, j2, ra1, rb2 = theta
    l1 = known.l1
    legs = s0 / r0
    m2 = b2**2 / j2
    r2 = j2 / b2
    m1 = legs - m2
    r1 = (a1 - m2 * l1) / m1
    m0 = total - 2 * legs
    x0 = np.array([m0, m1, m2, r0, r1, r2])
    consistency = {
        "I0 + 2*m1*r0**2 + 2*m2*r0**2": 2 * legs * r0**2 / j0 - 1,
        "I1 + l1**2*m2 + m1*r1**2": (m1 * r1**2 + m2 * l1**2) / j1 - 1,
        "l1*m2*r0 + m1*r0*r1": r0 * a1 / ra1 - 1,
        "m2*r0*r2": r0 * b2 / rb2 - 1,
    }
    base = known.as_array()
    index = [Params.names().index(n) for n in POINT_MASS_PARAMETERS]

    def fun(x):
        p = base.copy()
        p[index] = x
        p[10:] = 0.0
        return numpy_model.base_parameters(p)

    x = _gauss_newton(fun, x0, theta, cov)
    return dict(zip(POINT_MASS_PARAMETERS, x.tolist(), strict=True)), {k: float(v) for k, v in consistency.items()}


def _inertia_model(theta, cov) -> dict[str, float]:
    total, r0, s0, j0, a1, j1, b2, j2, ra1, rb2 = theta
    legs = s0 / r0
    x0 = np.array([total - 2 * legs, r0, j0 - 2 * legs * r0**2, legs, a1, j1, b2, j2])

    def fun(x):
        m0, r0_, I0, legs_, a1_, j1_, b2_, j2_ = x
        return np.array([m0 + 2 * legs_, r0_, legs_ * r0_, I0 + 2 * legs_ * r0_**2, a1_, j1_, b2_, j2_,
                         r0_ * a1_, r0_ * b2_])

    x = _gauss_newton(fun, x0, theta, cov)
    return dict(zip(INERTIA_ESTIMATES, x.tolist(), strict=True))


def report(data: WalkData | Trajectory, *, noise: float = 0.01, seed: int = 0, noisy_intervals: int = 8) -> dict:
    """The identified physics of a data set, JSON-ready, in one call (``results/identified.json``).

    ``noise_free``: `identify` on the data as recorded; ``noisy``: with `noise` x each channel's
    standard deviation added (seeded) and `noisy_intervals` intervals per equation. Where the data
    set records its true parameters (``meta["params"]``, a simulated walk), each block carries the
    relative error of every estimate. A run that cannot be identified gives its reason under
    ``error`` instead of raising.
    """
    recorded = getattr(data, "meta", None) or {}
    true = Params.from_mapping(recorded["params"]) if "params" in recorded else None
    out: dict = {"base_parameters": list(BASE_PARAMETERS), "known": list(KNOWN)}
    runs: tuple[tuple[str, dict[str, Any]], ...] = (  # (name, keyword arguments of `identify`)
        ("noise_free", {}), ("noisy", {"noise": noise, "seed": seed, "intervals": noisy_intervals}))
    for name, kwargs in runs:
        try:
            r = identify(data, **kwargs)
        except ValueError as exc:
            out[name] = {"error": str(exc)}
            continue
        out[name] = r.to_dict()
        if true is not None:
            out[name]["relative_errors"] = r.relative_errors(true)
    return out
