"""The closed-loop vector field of one robot on the ground: PD law, contact law, A q'' = b.

Written against `bipedsym.model.ops` so the same formulas serve the NumPy reference path and the
compiled CasADi path. The flat vectors' layouts are named here, once, for everything that packs or
unpacks them (this module, `bipedsym.sim.compiled`, `bipedsym.sim.run`; the C sources read them
from the header `bipedsym.sim.compiled.layout_header` writes from these names):

- state   (14,) [q (7), q' (7)]: slices Q, QD; JOINTS the joint angles within q
- contact (6,)  [touching_L, anchor_xL, anchor_yL, touching_R, anchor_xR, anchor_yR]: per tip
  side (0 left, 1 right) TOUCHING[side] and the anchor ANCHOR[side] (a slice of 2)
- command (20,) [target (4), kp (4), kd (4), feedforward (4), limit (4)], joint order beta_L,
  beta_R, gamma_L, gamma_R (the order of M): COMMAND[field] a slice of 4 per COMMAND_FIELDS entry;
  an infinite limit is held as LIMIT_BOUND
- windows (2 * 2 * WINDOW,) terrain windows of the left then the right tip: WINDOWS[side]
- info    (6,)  what a sample reports: PENETRATION[side] (deepest during the sample, m),
  SLIDING[side] (1.0 if it slid), TIP_X[side] (the tip's x at the sample's end, m)
"""

from __future__ import annotations

from bipedsym.sim.ground import WINDOW, next_contact_state, tip_force

N_Q = 7
N_STATE = 2 * N_Q
Q, QD = slice(0, N_Q), slice(N_Q, N_STATE)
JOINTS = slice(3, N_Q)  # beta_L, beta_R, gamma_L, gamma_R in q: the joints, in the order of M

N_CONTACT = 6
TOUCHING = (0, 3)
ANCHOR = (slice(1, 3), slice(4, 6))

N_JOINTS = 4  # and moments M (4,) [M_L1, M_R1, M_L2, M_R2]
N_FORCES = 4  # tip forces F (4,) [F_Lx, F_Ly, F_Rx, F_Ry]
COMMAND_FIELDS = ("target", "kp", "kd", "feedforward", "limit")
N_COMMAND = N_JOINTS * len(COMMAND_FIELDS)
COMMAND = {name: slice(N_JOINTS * k, N_JOINTS * (k + 1)) for k, name in enumerate(COMMAND_FIELDS)}
LIMIT_BOUND = 1e300  # an infinite moment limit, as the command vector holds it (compiled code needs a finite bound)

N_WINDOWS = 4 * WINDOW
WINDOWS = (slice(0, 2 * WINDOW), slice(2 * WINDOW, N_WINDOWS))

N_INFO = 6
PENETRATION, SLIDING, TIP_X = (0, 2), (1, 3), (4, 5)
N_STEP_INFO = len(PENETRATION) + len(SLIDING)  # what `contact_update` reports: the info row's first entries


def joint_moments(ops, command, q, qd):
    """M = clip(feedforward + kp (target - q_joint) - kd q'_joint, -limit, limit), (4,) N m."""
    M = []
    for j in range(N_JOINTS):
        target, kp, kd, ff, limit = (command[COMMAND[name].start + j] for name in COMMAND_FIELDS)
        m = ff + kp * (target - q[JOINTS.start + j]) - kd * qd[JOINTS.start + j]
        M.append(ops.minimum(ops.maximum(m, -limit), limit))
    return ops.vec(M)


def _tip(vec, side):
    return vec[2 * side], vec[2 * side + 1]


def _anchor(contact, side):
    a = ANCHOR[side]
    return contact[a.start], contact[a.start + 1]


def vector_field(ops, model, command, contact, windows, p, cp):
    """f(x) -> (x', [F(4), M(4)]) with the contact state and command held over the step.

    `model` provides mass_matrix, rhs, foot_positions, foot_velocities for the backend.
    """

    def f(x):
        q, qd = x[Q], x[QD]
        tips, tips_d = model.foot_positions(q, p), model.foot_velocities(q, qd, p)
        F = []
        for side in (0, 1):
            touching, anchor = contact[TOUCHING[side]], _anchor(contact, side)
            Fx, Fy, *_ = tip_force(ops, cp, windows[WINDOWS[side]], _tip(tips, side), _tip(tips_d, side), touching,
                                   anchor)
            F += [Fx, Fy]
        F = ops.vec(F)
        M = joint_moments(ops, command, q, qd)
        qdd = ops.solve(model.mass_matrix(q, p), model.rhs(q, qd, M, F, p))
        return ops.concat(qd, qdd), ops.concat(F, M)

    return f


def contact_update(ops, model, x, contact, windows, p, cp):
    """Contact state after a step, and per tip [penetration, sliding] (4,)."""
    q, qd = x[Q], x[QD]
    tips, tips_d = model.foot_positions(q, p), model.foot_velocities(q, qd, p)
    new, info = [], []
    for side in (0, 1):
        t, ax, ay, sliding, pen = next_contact_state(
            ops, cp, windows[WINDOWS[side]], _tip(tips, side), _tip(tips_d, side), contact[TOUCHING[side]],
            _anchor(contact, side)
        )
        new += [t, ax, ay]  # the contact layout: touching, anchor x, anchor y per tip
        info += [pen, sliding]  # the first 4 entries of the info layout (PENETRATION, SLIDING)
    return ops.vec(new), ops.vec(info)
