"""Fixed-step integrators sharing one signature: `step(ops, f, x, dt) -> (x_next, aux_mean)`.

`f(x) -> (x_dot, aux)` is the vector field of x = (q, q'); `aux` is what the step applied (tip forces
and joint moments), returned as the step's quadrature-weighted mean so that dt * aux_mean is the
impulse the step actually used. Explicit Runge-Kutta methods are data (a Butcher tableau, checked
when constructed); semi-implicit Euler is its own one-screen class.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        n = x.shape[0] // 2
        xdot, aux = f(x)
        v = x[n:] + dt * xdot[n:]
        return ops.concat(x[:n] + dt * v, v), aux


RK4 = ExplicitRK("rk4", a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), b=(1 / 6, 1 / 3, 1 / 3, 1 / 6))

INTEGRATORS = {"rk4": RK4, "euler": SemiImplicitEuler()}
