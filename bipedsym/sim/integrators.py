"""Fixed-step integrators sharing one signature: `step(ops, f, x, dt) -> (x_next, aux_mean)`.

`f(x) -> (x_dot, aux)` is the vector field of x = (q, q'); `aux` is what the step applied (tip forces
and joint moments), returned as the step's quadrature-weighted mean so that dt * aux_mean is the
impulse the step actually used. Explicit Runge-Kutta methods are data (a Butcher tableau, checked
when constructed); semi-implicit Euler is its own one-screen class.

Stability: `amplification` steps a method on the linear spring-damper y'' = -omega^2 y - c y' and
returns the growth per step (`stable`: at most 1); `spring_limit`, `damper_limit` and
`largest_stable_step` turn that into the limits the simulator checks its ground constants against
(RK4: omega dt < 2.83, c dt < 2.79).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from bipedsym.model.ops import NumpyOps


@dataclass(frozen=True)
class ExplicitRK:
    """Explicit Runge-Kutta method from its Butcher tableau (a strictly lower triangular)."""

    name: str
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]

    def __post_init__(self):
        s = len(self.b)
        if len(self.a) != s or any(len(row) != i for i, row in enumerate(self.a)):
            raise ValueError(f"{self.name}: a must be strictly lower triangular with {s} rows")
        if not np.isclose(sum(self.b), 1.0):
            raise ValueError(f"{self.name}: weights b must sum to 1, got {sum(self.b)}")

    def step(self, ops, f, x, dt):
        """One step of the tableau: (x at t + dt, the stage-weighted mean of f's auxiliary outputs)."""
        ks, auxs = [], []
        for row in self.a:
            xi = x
            for aij, kj in zip(row, ks, strict=True):
                if aij:
                    xi = xi + (dt * aij) * kj
            k, aux = f(xi)
            ks.append(k)
            auxs.append(aux)
        x_next = x
        aux_mean = 0
        for bi, k, aux in zip(self.b, ks, auxs, strict=True):
            x_next = x_next + (dt * bi) * k
            aux_mean = aux_mean + bi * aux
        return x_next, aux_mean


@dataclass(frozen=True)
class SemiImplicitEuler:
    """Symplectic Euler: v' = v + dt a(q, v), then q' = q + dt v'."""

    name: str = "euler"

    def step(self, ops, f, x, dt):
        """One step, velocities first then positions with the new velocities: (x at t + dt, aux)."""
        n = x.shape[0] // 2
        xdot, aux = f(x)
        v = x[n:] + dt * xdot[n:]
        return ops.concat(x[:n] + dt * v, v), aux


RK4 = ExplicitRK("rk4", a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), b=(1 / 6, 1 / 3, 1 / 3, 1 / 6))

INTEGRATORS: dict[str, ExplicitRK | SemiImplicitEuler] = {"rk4": RK4, "euler": SemiImplicitEuler()}


# --- linear stability: what step a spring-damper allows --------------------------------------


def amplification(method, omega_dt: float, damping_dt: float) -> float:
    """Spectral radius of one step of `method` on the unit spring-damper y'' = -omega^2 y - c y',
    given the dimensionless omega dt and c dt.

    Built by stepping the method itself on the two basis states, so any tableau (and semi-implicit
    Euler) is judged by the same code that integrates the robot.
    """
    a = np.array([[0.0, 1.0], [-omega_dt**2, -damping_dt]])  # in units of 1/dt, so dt = 1

    def f(x):
        return a @ x, np.zeros(1)

    columns = [method.step(NumpyOps, f, e, 1.0)[0] for e in np.eye(2)]
    return float(np.abs(np.linalg.eigvals(np.column_stack(columns))).max())


def stable(method, omega_dt: float, damping_dt: float) -> bool:
    """Whether one step of `method` does not amplify the spring-damper (see `amplification`). The
    undamped spring under semi-implicit Euler has |eigenvalues| == 1 exactly: rounding may put it
    a hair above, which still counts as stable."""
    return amplification(method, omega_dt, damping_dt) <= 1 + 1e-9


def _largest(ok) -> float:
    """The largest h >= 0 with ok(h') for all h' <= h, to 1e-6 (bracketed by doubling, then bisection)."""
    lo, hi = 0.0, 1.0
    while ok(hi):
        lo, hi = hi, 2 * hi
        if hi > 1e6:
            return math.inf
    while hi - lo > 1e-6 * hi:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


@functools.cache
def spring_limit(method) -> float:
    """Largest omega dt at which `method` keeps an undamped spring bounded: 2 sqrt(2) = 2.83 for
    classical RK4, 2 for semi-implicit Euler."""
    return _largest(lambda h: stable(method, h, 0.0))


@functools.cache
def damper_limit(method) -> float:
    """Largest c dt at which `method` keeps a pure damper y'' = -c y' stable: 2.79 for RK4, 2 for
    semi-implicit Euler."""
    return _largest(lambda h: stable(method, 0.0, h))


def largest_stable_step(method, omega: float, damping: float) -> float:
    """Largest dt (s) at which `method` integrates y'' = -omega^2 y - c y' stably (omega, c in 1/s)."""
    scale = max(omega, damping)
    if scale == 0:
        return math.inf
    return _largest(lambda h: stable(method, h * omega / scale, h * damping / scale)) / scale
