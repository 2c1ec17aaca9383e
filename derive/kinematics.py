"""Kinematics of the five-link biped, recovered from the paper's Appendix A.

Sign conventions (x forward, y up; all angles in the sagittal plane)::

                 torso top (l0 above the hip, drawing only)
                   \\
                    o  (x0, y0) torso centre of mass, r0 above the hip along the torso
                     \\   alpha: torso lean from the upward vertical, forward positive
                      \\
                       H  hip
                      / \\
        thigh L      /   \\   beta_L, beta_R: thigh angle relative to the torso line,
    (r1 from H)     /     \\  swing forward positive (thigh angle from the downward
                   K       \\  vertical is alpha - beta)
                    \\      K
     shank (r2 from  \\      \\   gamma_L, gamma_R: knee flexion relative to the thigh
     K), length l2    \\      \\  (shank angle from the downward vertical is alpha - beta + gamma)
                       T      T   leg tips, where the ground forces F act

Every link is a straight segment hanging from its proximal joint. A link whose absolute angle is
`theta` (from the downward vertical, measured so that a positive angle moves the distal end
backward, -x) points along (-sin theta, -cos theta). These conventions are the only ones that
reproduce the printed A13, A14, A23, A24 and A33; the test-suite checks all 28 entries.
"""

from __future__ import annotations

import sympy as sp

from .symbols import alpha, beta_L, beta_R, gamma_L, gamma_R, l1, l2, leg_target, r0, r1, r2, reach, x0, y0


def down(theta: sp.Expr, length: sp.Expr) -> sp.Matrix:
    """Vector of a link of `length` hanging at absolute angle `theta` (see module docstring)."""
    return sp.Matrix([-length * sp.sin(theta), -length * sp.cos(theta)])


#: Absolute link angles: torso (pointing up from the hip, so its "down" vector is hip -> COM
#: reversed), thighs and shanks.
theta_torso = alpha
theta_thigh = {"L": alpha - beta_L, "R": alpha - beta_R}
theta_shank = {"L": alpha - beta_L + gamma_L, "R": alpha - beta_R + gamma_R}

torso_com = sp.Matrix([x0, y0])
hip = torso_com + down(theta_torso, r0)
knee = {s: hip + down(theta_thigh[s], l1) for s in "LR"}
thigh_com = {s: hip + down(theta_thigh[s], r1) for s in "LR"}
shank_com = {s: knee[s] + down(theta_shank[s], r2) for s in "LR"}
tip = {s: knee[s] + down(theta_shank[s], l2) for s in "LR"}

#: Leg tips in the order of the force vector F = [F_Lx, F_Ly, F_Rx, F_Ry] (Eq. 3).
tips = sp.Matrix([tip["L"][0], tip["L"][1], tip["R"][0], tip["R"][1]])


def leg_ik() -> sp.Matrix:
    """The two-link inverse kinematics of a leg with the knee in front: [phi, gamma], rad, the thigh's
    world-frame forward angle (from the downward vertical, positive forward: phi = beta - alpha) and
    the knee flexion (>= 0) that put the tip at `leg_target` = (d_x, d_y) from the hip.

    The hip-tip distance is clipped to [|l1 - l2| + reach_margin, reach_fraction (l1 + l2)]: a straight
    or fully folded leg has no unique knee angle, and the knee's rate blows up near both; beyond the
    reach the tip lies on the line towards the target. The cosine is clipped to [-1, 1] as well, for
    the rounding of a reach at its bounds."""
    d_x, d_y = leg_target
    margin, fraction = reach
    distance = sp.Min(sp.Max(sp.sqrt(d_x**2 + d_y**2), sp.Abs(l1 - l2) + margin), fraction * (l1 + l2))
    cosine = (distance**2 - l1**2 - l2**2) / (2 * l1 * l2)
    gamma = sp.acos(sp.Min(sp.Max(cosine, -1), 1))
    phi = sp.atan2(d_x, -d_y) + sp.atan2(l2 * sp.sin(gamma), l1 + l2 * sp.cos(gamma))
    return sp.Matrix([phi, gamma])
