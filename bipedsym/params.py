"""Body parameters of the biped: the one typed, validated place where they and their defaults live.

The paper gives no numbers. The defaults are a human-scale, RABBIT-like robot: 1 m legs split
evenly between thigh and shank, centres of mass at mid-link, a 0.6 m torso whose centre stands
l1 + l2 + r0 = 1.3 m above the ground when the robot stands straight (the paper's Table 1 implies
a mean torso height of about 1.38 m), and 52 kg in all. The links are point masses
(I0 = I1 = I2 = 0), which is the paper's model; `Params.with_link_inertias()` gives the
uniform-rod inertias m l^2 / 12 as an option.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from bipedsym._generated import numpy_model
from bipedsym._settings import Settings, quantity, real


def _spec(default: float, unit: str, meaning: str, *, strict: bool = True):
    return quantity(default, unit, meaning, min=0.0, strict=strict)


@dataclass(frozen=True, kw_only=True)
class Params(Settings):
    """Link lengths, masses, centre-of-mass distances, gravity and optional link inertias.

    Field names follow the paper (Fig. 1a). All values SI. Construction validates every field;
    `Params(m0=25.0)` overrides one default.
    """

    l0: float = _spec(0.6, "m", "torso length (drawing only)")
    l1: float = _spec(0.5, "m", "thigh length")
    l2: float = _spec(0.5, "m", "shank length")
    m0: float = _spec(30.0, "kg", "torso mass")
    m1: float = _spec(7.0, "kg", "thigh mass (each)")
    m2: float = _spec(4.0, "kg", "shank mass (each)")
    r0: float = _spec(0.3, "m", "hip to torso centre of mass")
    r1: float = _spec(0.25, "m", "hip to thigh centre of mass")
    r2: float = _spec(0.25, "m", "knee to shank centre of mass")
    g: float = _spec(9.81, "m/s^2", "gravitational acceleration", strict=False)
    I0: float = _spec(0.0, "kg m^2", "torso inertia about its centre of mass", strict=False)
    I1: float = _spec(0.0, "kg m^2", "thigh inertia about its centre of mass", strict=False)
    I2: float = _spec(0.0, "kg m^2", "shank inertia about its centre of mass", strict=False)

    what = "parameter"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = real("Params", f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
            unit = f.metadata["unit"]
            if f.metadata["strict"] and value <= f.metadata["min"]:
                raise ValueError(f"Params.{f.name} == {value}, must be > 0 ({unit}, {f.metadata['meaning']})")
            if not f.metadata["strict"] and value < f.metadata["min"]:
                raise ValueError(f"Params.{f.name} == {value}, must be >= 0 ({unit}, {f.metadata['meaning']})")
        for r, length in (("r0", "l0"), ("r1", "l1"), ("r2", "l2")):
            if getattr(self, r) > getattr(self, length):
                raise ValueError(
                    f"Params.{r} == {getattr(self, r)} exceeds Params.{length} == {getattr(self, length)}: "
                    "a centre of mass must lie on its link"
                )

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
