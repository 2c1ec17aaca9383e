"""Scalar kinematics of one state, for code that runs every sample or builds a guess point by point:
the two-link inverse kinematics of a leg (`leg_ik`), and the leg tips, hip and horizontal centre of
mass in plain float math (`SampleKinematics`).

The generated functions (`bipedsym.model.foot_positions`, `joint_positions`, `center_of_mass`,
`center_of_mass_velocity`) are the reference. On one state each costs about 20 us through NumPy,
against about 3 us for all of `SampleKinematics` (measured), and the walking controller evaluates
them every 5 ms sample of a 60 s walk; so the formulas are written out here once, with the body
parameters read from `Params`, and tests/test_kinematics.py checks them against the generated
functions (the tips and hip are the generated expressions' operations in the same order; the
centre of mass sums the links in another order, equal to rounding).

Angles as in the paper's Fig. 1: beta is the thigh relative to the torso, alpha the torso's lean,
so the thigh's world-frame forward angle is phi = beta - alpha (from the downward vertical, positive
forward); the knee flexion gamma puts the knee in front of the hip-tip line, and the shank's forward
angle is phi - gamma.
"""

from __future__ import annotations

import math

from bipedsym.model.params import Params

#: `leg_ik` clips the hip-tip distance to [|l1 - l2| + MIN_REACH_MARGIN, MAX_REACH (l1 + l2)]: a
#: straight or fully folded leg has no unique knee angle, and the knee's rate blows up near both.
MIN_REACH_MARGIN, MAX_REACH = 0.05, 0.995


def leg_ik(dx: float, dy: float, l1: float, l2: float) -> tuple[float, float]:
    """Two-link inverse kinematics of a leg with the knee in front.

    Arguments: (dx, dy) the tip relative to the hip, m (dy < 0 below it); l1, l2 the thigh and
    shank lengths, m. Returns (phi, gamma), rad: the thigh's world-frame forward angle and the knee
    flexion (>= 0) that put the tip at (dx, dy), the reach clipped to what the leg can do (see
    MAX_REACH: beyond it the tip lies on the line towards (dx, dy)). With the torso leaning by
    alpha, beta = phi + alpha.
    """
    reach = min(max(math.hypot(dx, dy), abs(l1 - l2) + MIN_REACH_MARGIN), MAX_REACH * (l1 + l2))
    c = (reach * reach - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    gamma = math.acos(min(max(c, -1.0), 1.0))
    phi = math.atan2(dx, -dy) + math.atan2(l2 * math.sin(gamma), l1 + l2 * math.cos(gamma))
    return phi, gamma


class SampleKinematics:
    """Leg tips, hip and the horizontal centre of mass and its velocity of one state, in float math.

    `SampleKinematics(p)(q, qd)` with q, qd sequences of 7 floats (lists: indexing a list is what
    makes this cheap) returns (tips, hip, com_x, com_xd): tips [x_L, y_L, x_R, y_R] m (as
    `model.foot_positions`), hip (x, y) m (row 1 of `model.joint_positions`), com_x m and com_xd
    m/s (the x entries of `model.center_of_mass` and `model.center_of_mass_velocity`).
    """

    def __init__(self, p: Params):
        self.r0, self.l1, self.l2, self.r1, self.r2 = p.r0, p.l1, p.l2, p.r1, p.r2
        m = p.total_mass
        self.weights = (p.m0 / m, p.m1 / m, p.m2 / m)  # mass fractions: torso, each thigh, each shank

    def __call__(self, q, qd) -> tuple[list[float], tuple[float, float], float, float]:
        r0, l1, l2, r1, r2 = self.r0, self.l1, self.l2, self.r1, self.r2
        w0, w1, w2 = self.weights
        x0, y0, a = q[0], q[1], q[2]
        xd0, ad = qd[0], qd[2]
        sa, ca = math.sin(a), math.cos(a)
        hx, hy = x0 - r0 * sa, y0 - r0 * ca
        hxd = xd0 - r0 * ca * ad
        com, comd = w0 * x0, w0 * xd0
        tips = []
        for j in (0, 1):
            th = a - q[3 + j]  # minus the thigh's forward angle
            ts = th + q[5 + j]  # minus the shank's
            thd = ad - qd[3 + j]
            tsd = thd + qd[5 + j]
            st, ct, ss, cs = math.sin(th), math.cos(th), math.sin(ts), math.cos(ts)
            kx, ky = hx - l1 * st, hy - l1 * ct
            kxd = hxd - l1 * ct * thd
            tips += [kx - l2 * ss, ky - l2 * cs]
            com += w1 * (hx - r1 * st) + w2 * (kx - r2 * ss)
            comd += w1 * (hxd - r1 * ct * thd) + w2 * (kxd - r2 * cs * tsd)
        return tips, (hx, hy), com, comd
