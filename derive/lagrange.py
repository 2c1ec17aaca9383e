"""Lagrangian equations of motion A(q) q'' = b(q, q', M, F) (paper Eq. 4 and Appendix A).

The derivation follows the textbook in order:

1. kinetic energy T = sum_i 1/2 m_i |v_i|^2 + sum_i 1/2 I_i omega_i^2, with v_i = J_i(q) q';
2. potential energy V = g sum_i m_i y_i;
3. L = T - V, and the Euler-Lagrange equations d/dt dL/dq' - dL/dq = Q;
4. since T = 1/2 q'^T A(q) q', the equations read A q'' = b with
   b = Q - (dA/dt) q' + dT/dq - dV/dq   (the Coriolis/centrifugal terms written with A itself);
5. Q is the generalised force: the joint moments act on their own relative angle (a positive
   moment drives its angle positive, M_L1 on beta_L, M_L2 on gamma_L, ...), and the tip forces
   act through the tip Jacobians, Q_F = J_tips^T F.

No symbolic inverse of A is ever formed; the run time solves A q'' = b numerically.
"""

from __future__ import annotations

from functools import cache

import sympy as sp
from sympy.simplify.fu import TR8

from . import kinematics as kin
from .symbols import I0, I1, I2, F, M, beta_L, beta_R, g, gamma_L, gamma_R, m0, m1, m2, q, qd


def compact(expr: sp.Expr) -> sp.Expr:
    """Canonical sum of cosines and sines of angle combinations (products turned into sums).

    Products such as cos(a) cos(b) + sin(a) sin(b) become cos(a - b), so that every entry comes
    out in the short form that Appendix A prints.
    """
    return sp.expand(TR8(sp.expand(expr)))


def _point_masses():
    """(mass, position) of every point mass; the paper's links are point masses at their COMs."""
    points = [(m0, kin.torso_com)]
    for s in "LR":
        points += [(m1, kin.thigh_com[s]), (m2, kin.shank_com[s])]
    return points


def _rotating_links():
    """(inertia, absolute angle) of every link; the paper's model has I0 = I1 = I2 = 0."""
    links = [(I0, kin.theta_torso)]
    for s in "LR":
        links += [(I1, kin.theta_thigh[s]), (I2, kin.theta_shank[s])]
    return links


@cache
def mass_matrix() -> sp.Matrix:
    """A(q) = d^2 T / dq'^2, symmetric 7x7, from the point masses and link inertias."""
    A = sp.zeros(7, 7)
    for m, p in _point_masses():
        J = p.jacobian(q)
        A += m * J.T * J
    for inertia, theta in _rotating_links():
        w = sp.Matrix([theta]).jacobian(q)  # omega = w q'
        A += inertia * w.T * w
    return A.applyfunc(compact)


@cache
def potential_energy() -> sp.Expr:
    """V = g sum_i m_i y_i, with y up."""
    return sp.expand(g * sum(m * p[1] for m, p in _point_masses()))


@cache
def kinetic_energy() -> sp.Expr:
    """T = 1/2 q'^T A q'."""
    return sp.expand((qd.T * mass_matrix() * qd)[0] / 2)


@cache
def tip_jacobian() -> sp.Matrix:
    """d[x_L, y_L, x_R, y_R]/dq, 4x7, rows in the order of F (Eq. 3)."""
    return kin.tips.jacobian(q)


@cache
def generalized_forces() -> sp.Matrix:
    """Q = Q_M + J_tips^T F (7,): moments on their own joint angles, tip forces through J."""
    Q_M = sp.Matrix([0, 0, 0, M[0], M[1], M[2], M[3]])
    assert [q[3], q[4], q[5], q[6]] == [beta_L, beta_R, gamma_L, gamma_R]
    return Q_M + (tip_jacobian().T * F).applyfunc(compact)


@cache
def rhs() -> sp.Matrix:
    """b(q, q', M, F) = Q - (dA/dt) q' + dT/dq - dV/dq (7,)."""
    A = mass_matrix()
    A_dot = sum((A.diff(qk) * qdk for qk, qdk in zip(q, qd, strict=True)), sp.zeros(7, 7))
    T = kinetic_energy()
    V = potential_energy()
    dT_dq = sp.Matrix([T.diff(qk) for qk in q])
    dV_dq = sp.Matrix([V.diff(qk) for qk in q])
    b = generalized_forces() - A_dot * qd + dT_dq - dV_dq
    return b.applyfunc(compact)


@cache
def center_of_mass() -> sp.Matrix:
    """Whole-robot centre of mass (x, y)."""
    points = _point_masses()
    total = sum(m for m, _ in points)
    return (sum((m * p for m, p in points), sp.zeros(2, 1)) / total).applyfunc(sp.expand)


@cache
def energy() -> sp.Expr:
    """Total mechanical energy T + V, J."""
    return kinetic_energy() + potential_energy()
