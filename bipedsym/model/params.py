"""Body parameters of the biped: the one typed, validated place where they and their defaults live.

The paper gives no numbers. The defaults are a human-scale, RABBIT-like robot: 1 m legs split
evenly between thigh and shank, centres of mass at mid-link, a 0.6 m torso whose centre stands
l1 + l2 + r0 = 1.3 m above the ground when the robot stands straight (the paper's Table 1 implies
a mean torso height of about 1.38 m), and 52 kg in all. The links are point masses
(I0 = I1 = I2 = 0), which is the paper's model; `Params.with_link_inertias()` gives the
uniform-rod inertias m l^2 / 12 as an option.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bipedsym._generated import numpy_model
from bipedsym._settings import Settings, quantity

#: Largest values a field takes: lengths up to 10 m and masses up to 10 t cover every walking robot
#: from a toy to a large machine; gravity up to 100 m/s^2 (about 10 Earth gravities; Jupiter's is 25);
#: inertias up to 1e5 kg m^2 (a 10 t, 10 m rod has m l^2 / 12 = 8.3e4). Beyond them a value is a
#: typo or a unit slip (a 1e308 kg torso), not a robot.
MAX_LENGTH, MAX_MASS, MAX_GRAVITY, MAX_INERTIA = 10.0, 1.0e4, 100.0, 1.0e5


def _length(default: float, meaning: str):
    return quantity(default, "m", meaning, gt=0, le=MAX_LENGTH)


def _mass(default: float, meaning: str):
    return quantity(default, "kg", meaning, gt=0, le=MAX_MASS)


def _inertia(default: float, meaning: str):
    return quantity(default, "kg m^2", meaning, ge=0, le=MAX_INERTIA)


@dataclass(frozen=True, kw_only=True)
class Params(Settings):
    """Link lengths, masses, centre-of-mass distances, gravity and optional link inertias.

    Field names follow the paper (Fig. 1a). All values SI. Construction validates every field;
    `Params(m0=25.0)` overrides one default. Allowed: lengths and centre-of-mass distances in
    (0, 10] m, each centre of mass on its link (r_i <= l_i); masses in (0, 1e4] kg; g in [0, 100]
    m/s^2; inertias in [0, 1e5] kg m^2 (`Params.rules()` lists them).
    """

    l0: float = _length(0.6, "torso length (drawing only)")
    l1: float = _length(0.5, "thigh length")
    l2: float = _length(0.5, "shank length")
    m0: float = _mass(30.0, "torso mass")
    m1: float = _mass(7.0, "thigh mass (each)")
    m2: float = _mass(4.0, "shank mass (each)")
    r0: float = _length(0.3, "hip to torso centre of mass")
    r1: float = _length(0.25, "hip to thigh centre of mass")
    r2: float = _length(0.25, "knee to shank centre of mass")
    g: float = quantity(9.81, "m/s^2", "gravitational acceleration", ge=0, le=MAX_GRAVITY)
    I0: float = _inertia(0.0, "torso inertia about its centre of mass")
    I1: float = _inertia(0.0, "thigh inertia about its centre of mass")
    I2: float = _inertia(0.0, "shank inertia about its centre of mass")

    what = "parameter"
    order = tuple((r, length, "a centre of mass must lie on its link") for r, length in
                  (("r0", "l0"), ("r1", "l1"), ("r2", "l2")))

    def as_array(self) -> np.ndarray:
        """Parameter vector (13,) in the order the generated functions take it (field order)."""
        return np.array([getattr(self, n) for n in self.names()], dtype=float)

    def with_link_inertias(self) -> Params:
        """The same robot with uniform-rod inertias I = m l^2 / 12 instead of point masses."""
        return self.replace(
            I0=self.m0 * self.l0**2 / 12, I1=self.m1 * self.l1**2 / 12, I2=self.m2 * self.l2**2 / 12
        )

    @property
    def total_mass(self) -> float:
        return self.m0 + 2 * self.m1 + 2 * self.m2

    @property
    def weight(self) -> float:
        """Total weight, N."""
        return self.total_mass * self.g


if Params.names() != numpy_model.PARAMETERS:  # pragma: no cover - guards a stale generated/
    raise ImportError(f"generated/ takes parameters {numpy_model.PARAMETERS}, Params has {Params.names()}")
