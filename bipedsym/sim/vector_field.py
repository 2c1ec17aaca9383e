"""The closed-loop vector field of one robot on the ground: PD law, contact law, A q'' = b.

Written against `bipedsym.model.ops` so the same formulas serve the NumPy reference path and the
compiled CasADi path. Layouts (flat vectors):

- x       (14,) [q, q']
- contact (6,)  [touching_L, anchor_xL, anchor_yL, touching_R, anchor_xR, anchor_yR]
- command (20,) [target(4), kp(4), kd(4), feedforward(4), limit(4)], joint order
  beta_L, beta_R, gamma_L, gamma_R (the order of M)
- windows (2 * 2 * WINDOW,) terrain windows of the left then the right tip
"""

from __future__ import annotations

from bipedsym.sim.ground import WINDOW, next_contact_state, tip_force

N_CONTACT = 6
N_COMMAND = 20
N_WINDOWS = 4 * WINDOW


def joint_moments(ops, command, q, qd):
    """M = clip(feedforward + kp (target - q_joint) - kd q'_joint, -limit, limit), (4,) N m."""
    M = []
    for j in range(4):
        target, kp, kd, ff, limit = (command[j + 4 * k] for k in range(5))
        m = ff + kp * (target - q[3 + j]) - kd * qd[3 + j]
        M.append(ops.minimum(ops.maximum(m, -limit), limit))
    return ops.vec(M)


def _tip(vec, side):
    return vec[2 * side], vec[2 * side + 1]


def vector_field(ops, model, command, contact, windows, p, cp):
    """f(x) -> (x', [F(4), M(4)]) with the contact state and command held over the step.

    `model` provides mass_matrix, rhs, foot_positions, foot_velocities for the backend.
    """

    def f(x):
        q, qd = x[:7], x[7:]
        tips, tips_d = model.foot_positions(q, p), model.foot_velocities(q, qd, p)
        F = []
        for side in (0, 1):
            win = windows[2 * WINDOW * side : 2 * WINDOW * (side + 1)]
            touching = contact[3 * side]
            anchor = (contact[3 * side + 1], contact[3 * side + 2])
            Fx, Fy, *_ = tip_force(ops, cp, win, _tip(tips, side), _tip(tips_d, side), touching, anchor)
            F += [Fx, Fy]
        F = ops.vec(F)
        M = joint_moments(ops, command, q, qd)
        qdd = ops.solve(model.mass_matrix(q, p), model.rhs(q, qd, M, F, p))
        return ops.concat(qd, qdd), ops.concat(F, M)

    return f


def contact_update(ops, model, x, contact, windows, p, cp):
    """Contact state after a step, and per tip [penetration, sliding] (4,)."""
    q, qd = x[:7], x[7:]
    tips, tips_d = model.foot_positions(q, p), model.foot_velocities(q, qd, p)
    new, info = [], []
    for side in (0, 1):
        win = windows[2 * WINDOW * side : 2 * WINDOW * (side + 1)]
        anchor = (contact[3 * side + 1], contact[3 * side + 2])
        t, ax, ay, sliding, pen = next_contact_state(
            ops, cp, win, _tip(tips, side), _tip(tips_d, side), contact[3 * side], anchor
        )
        new += [t, ax, ay]
        info += [pen, sliding]
    return ops.vec(new), ops.vec(info)
