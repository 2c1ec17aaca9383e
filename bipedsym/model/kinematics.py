"""The two-link inverse kinematics of a leg (`leg_ik`), for code that builds a pose point by point
(the gait's initial guess). It is the derivation's generated ``leg_ik`` (derive/kinematics.py), the
function the walking controller runs as CasADi's C (``bipedsym/csrc/walking.c``).

Angles as in the paper's Fig. 1: beta is the thigh relative to the torso, alpha the torso's lean,
so the thigh's world-frame forward angle is phi = beta - alpha (from the downward vertical, positive
forward); the knee flexion gamma puts the knee in front of the hip-tip line, and the shank's forward
angle is phi - gamma.
"""

from __future__ import annotations

import math

import numpy as np

from bipedsym.model import backends
from bipedsym.model.params import Params

#: `leg_ik` clips the hip-tip distance to [|l1 - l2| + MIN_REACH_MARGIN, MAX_REACH (l1 + l2)]: a
#: straight or fully folded leg has no unique knee angle, and the knee's rate blows up near both.
MIN_REACH_MARGIN, MAX_REACH = 0.05, 0.995

_L1, _L2 = Params.names().index("l1"), Params.names().index("l2")


def leg_ik(dx: float, dy: float, l1: float, l2: float) -> tuple[float, float]:
    """Two-link inverse kinematics of a leg with the knee in front.

    Arguments: (dx, dy) the tip relative to the hip, m (dy < 0 below it); l1, l2 the thigh and
    shank lengths, m. Returns (phi, gamma), rad: the thigh's world-frame forward angle and the knee
    flexion (>= 0) that put the tip at (dx, dy), the reach clipped to what the leg can do (see
    MAX_REACH: beyond it the tip lies on the line towards (dx, dy)). With the torso leaning by
    alpha, beta = phi + alpha.
    """
    for name, value in (("dx", dx), ("dy", dy), ("l1", l1), ("l2", l2)):
        if not (isinstance(value, int | float | np.floating | np.integer) and not isinstance(value, bool)
                and math.isfinite(value)):
            raise ValueError(f"leg_ik: {name} == {value!r}, must be a finite number")
    for name, value in (("l1", l1), ("l2", l2)):
        if value <= 0:
            raise ValueError(f"leg_ik: {name} == {value!r}, must be a length > 0 (m)")
    p = np.ones(len(Params.names()))  # only the lengths l1, l2 enter leg_ik
    p[_L1], p[_L2] = l1, l2
    phi, gamma = backends.numpy_function("leg_ik")(np.array([dx, dy], dtype=float), p,
                                                   np.array([MIN_REACH_MARGIN, MAX_REACH]))
    return float(phi), float(gamma)
