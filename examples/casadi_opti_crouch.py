"""The generated CasADi functions in your own optimal-control problem: a minimum-effort crouch.

The biped stands with both leg tips on the ground, which pushes on them with F = [F_Lx, F_Ly, F_Rx,
F_Ry] inside a friction cone. In one second it lowers its torso by 8 cm, upright at the end and at
rest at both ends, with the least integral of the squared joint moments M (plus a price on the
accelerations, which trapezoidal collocation would otherwise let alternate from node to node).
The equations of motion A(q) q'' = b(q, q', M, F) (the generated `mass_matrix` and `rhs`) are
constraints at every node, trapezoidal collocation ties the nodes together; plain `casadi.Opti`
and IPOPT. Run: python examples/casadi_opti_crouch.py
"""

import casadi as ca
import numpy as np

from bipedsym import Params, model
from bipedsym.model.backends import casadi_function

A, b, tips = (casadi_function(name) for name in ("mass_matrix", "rhs", "foot_positions"))
robot = Params()
p = robot.as_array()  # the 13 parameters l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2: every function's p
q0, _ = model.standing_state(robot, spread=0.25)  # legs apart, knees bent by 0.2 rad
N, T, drop, mu = 20, 1.0, 0.08, 0.8  # nodes, s, m, friction coefficient
h = T / N

opti = ca.Opti()
Q, V, Acc = opti.variable(7, N + 1), opti.variable(7, N + 1), opti.variable(7, N + 1)  # q, q', q''
M, F = opti.variable(4, N + 1), opti.variable(4, N + 1)  # joint moments N m, tip forces N
for k in range(N + 1):
    opti.subject_to(A(Q[:, k], p) @ Acc[:, k] == b(Q[:, k], V[:, k], M[:, k], F[:, k], p))  # A q'' = b
    opti.subject_to(opti.bounded(-mu * F[[1, 3], k], F[[0, 2], k], mu * F[[1, 3], k]))  # friction cone
    if k > 0:  # the tips stay where they stand (at k = 0, q = q0 says so: no redundant constraints for IPOPT)
        opti.subject_to(tips(Q[:, k], p) == tips(q0, p))
for k in range(N):  # trapezoidal collocation
    opti.subject_to(Q[:, k + 1] - Q[:, k] == h / 2 * (V[:, k] + V[:, k + 1]))
    opti.subject_to(V[:, k + 1] - V[:, k] == h / 2 * (Acc[:, k] + Acc[:, k + 1]))
opti.subject_to([Q[:, 0] == q0, V[:, 0] == 0, V[:, N] == 0, Q[1, N] == q0[1] - drop, Q[2, N] == 0])
opti.minimize(h * (ca.sumsqr(M) + 100 * ca.sumsqr(Acc)))  # effort, and q'' kept from ringing node to node
opti.set_initial(Q, np.repeat(q0[:, None], N + 1, axis=1))
opti.set_initial(F[[1, 3], :], robot.weight / 2)
opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
sol = opti.solve()  # raises if IPOPT does not converge

q, moments, forces = sol.value(Q), sol.value(M), sol.value(F)
print(f"crouch: torso {q0[1]:.3f} -> {q[1, -1]:.3f} m in {T:g} s, IPOPT {sol.stats()['return_status']} "
      f"after {sol.stats()['iter_count']} iterations")
print(f"peak |M| [M_L1, M_R1, M_L2, M_R2]: {np.round(np.abs(moments).max(axis=1), 1)} N m")
support = forces[[1, 3]].sum(axis=0)
print(f"vertical ground force {support.min():.0f} to {support.max():.0f} N (weight {robot.weight:.0f} N)")
