"""The two-link inverse kinematics of a leg (`leg_ik`), in float math, for code that builds a pose
point by point (the gait's initial guess). The walking controller computes the same in its C code
(``bipedsym/csrc/walking.c``; tests/test_kinematics.py holds the two together).

Angles as in the paper's Fig. 1: beta is the thigh relative to the torso, alpha the torso's lean,
so the thigh's world-frame forward angle is phi = beta - alpha (from the downward vertical, positive
forward); the knee flexion gamma puts the knee in front of the hip-tip line, and the shank's forward
angle is phi - gamma.
"""

from __future__ import annotations

import math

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
