# GENERATED FILE - DO NOT EDIT.
# Written by derive (python -m derive) from derive/*.py (sha256 cc4d44ccc7e386d9),
# SymPy 1.14.0, CasADi 3.8.2. Regenerate with `make derive`.
"""Equations of motion of the five-link biped, as plain NumPy (no SymPy at run time).

Every function broadcasts over leading axes of its inputs. Inputs:

- q: (..., 7) generalised coordinates [x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R], m and rad
- qd: (..., 7) their time derivatives, m/s and rad/s
- M: (..., 4) joint moments [M_L1, M_R1, M_L2, M_R2], N m
- F: (..., 4) tip forces [F_Lx, F_Ly, F_Rx, F_Ry], N
- p: (..., 13) body parameters ['l0', 'l1', 'l2', 'm0', 'm1', 'm2', 'r0', 'r1', 'r2', 'g', 'I0', 'I1', 'I2'], SI units
"""

import numpy as np
from numpy import cos, sin

COORDINATES = ('x0', 'y0', 'alpha', 'beta_L', 'beta_R', 'gamma_L', 'gamma_R')
MOMENTS = ('M_L1', 'M_R1', 'M_L2', 'M_R2')
FORCES = ('F_Lx', 'F_Ly', 'F_Rx', 'F_Ry')
PARAMETERS = ('l0', 'l1', 'l2', 'm0', 'm1', 'm2', 'r0', 'r1', 'r2', 'g', 'I0', 'I1', 'I2')


def _unstack(a):
    return tuple(np.moveaxis(a, -1, 0))


def mass_matrix(q, p):
    """A(q) of A q'' = b, shape (..., 7, 7), kg and kg m."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + (7, 7))
    _c0 = 2*m1
    _c1 = 2*m2
    _c2 = _c0 + _c1 + m0
    _c3 = r0*cos(alpha)
    _c4 = alpha - beta_L
    _c5 = cos(_c4)
    _c6 = l1*m2
    _c7 = m1*r1
    _c8 = _c4 + gamma_L
    _c9 = m2*r2
    _c10 = _c9*cos(_c8)
    _c11 = _c10 + _c5*_c6 + _c5*_c7
    _c12 = alpha - beta_R
    _c13 = cos(_c12)
    _c14 = _c12 + gamma_R
    _c15 = _c9*cos(_c14)
    _c16 = _c13*_c6 + _c13*_c7 + _c15
    _c17 = r0*sin(alpha)
    _c18 = sin(_c4)
    _c19 = _c9*sin(_c8)
    _c20 = _c18*_c6 + _c18*_c7 + _c19
    _c21 = sin(_c12)
    _c22 = _c9*sin(_c14)
    _c23 = _c21*_c6 + _c21*_c7 + _c22
    _c24 = l1**2
    _c25 = r0**2
    _c26 = r1**2
    _c27 = r2**2
    _c28 = r0*cos(beta_L)
    _c29 = _c1*l1
    _c30 = r0*cos(beta_R)
    _c31 = cos(gamma_L)
    _c32 = _c29*r2
    _c33 = _c31*_c32
    _c34 = cos(gamma_R)
    _c35 = _c32*_c34
    _c36 = _c0*r1
    _c37 = cos(beta_L - gamma_L)
    _c38 = _c1*r0*r2
    _c39 = cos(beta_R - gamma_R)
    _c40 = _c9*r0
    _c41 = _c37*_c40
    _c42 = I2 + _c27*m2
    _c43 = I1 + _c24*m2 + _c26*m1 + _c42
    _c44 = _c33 + _c43
    _c45 = _c39*_c40
    _c46 = _c35 + _c43
    _c47 = _c6*r2
    _c48 = _c31*_c47 + _c42
    _c49 = _c34*_c47 + _c42
    out[..., 0, 0] = _c2
    out[..., 0, 2] = -_c0*_c3 - _c1*_c3 - _c11 - _c16
    out[..., 2, 0] = out[..., 0, 2]
    out[..., 0, 3] = _c11
    out[..., 3, 0] = out[..., 0, 3]
    out[..., 0, 4] = _c16
    out[..., 4, 0] = out[..., 0, 4]
    out[..., 0, 5] = -_c10
    out[..., 5, 0] = out[..., 0, 5]
    out[..., 0, 6] = -_c15
    out[..., 6, 0] = out[..., 0, 6]
    out[..., 1, 1] = _c2
    out[..., 1, 2] = _c0*_c17 + _c1*_c17 + _c20 + _c23
    out[..., 2, 1] = out[..., 1, 2]
    out[..., 1, 3] = -_c20
    out[..., 3, 1] = out[..., 1, 3]
    out[..., 1, 4] = -_c23
    out[..., 4, 1] = out[..., 1, 4]
    out[..., 1, 5] = _c19
    out[..., 5, 1] = out[..., 1, 5]
    out[..., 1, 6] = _c22
    out[..., 6, 1] = out[..., 1, 6]
    out[..., 2, 2] = I0 + 2*I1 + 2*I2 + _c0*_c25 + _c0*_c26 + _c1*_c24 + _c1*_c25 + _c1*_c27 + _c28*_c29 + _c28*_c36 + _c29*_c30 + _c30*_c36 + _c33 + _c35 + _c37*_c38 + _c38*_c39
    out[..., 2, 3] = -_c28*_c6 - _c28*_c7 - _c41 - _c44
    out[..., 3, 2] = out[..., 2, 3]
    out[..., 2, 4] = -_c30*_c6 - _c30*_c7 - _c45 - _c46
    out[..., 4, 2] = out[..., 2, 4]
    out[..., 2, 5] = _c41 + _c48
    out[..., 5, 2] = out[..., 2, 5]
    out[..., 2, 6] = _c45 + _c49
    out[..., 6, 2] = out[..., 2, 6]
    out[..., 3, 3] = _c44
    out[..., 3, 5] = -_c48
    out[..., 5, 3] = out[..., 3, 5]
    out[..., 4, 4] = _c46
    out[..., 4, 6] = -_c49
    out[..., 6, 4] = out[..., 4, 6]
    out[..., 5, 5] = _c42
    out[..., 6, 6] = _c42
    return out

def rhs(q, qd, M, F, p):
    """b(q, q', M, F) of A q'' = b, shape (..., 7), N and N m."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d, = _unstack(qd)
    M_L1, M_R1, M_L2, M_R2, = _unstack(M)
    F_Lx, F_Ly, F_Rx, F_Ry, = _unstack(F)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], M.shape[:-1], F.shape[:-1], p.shape[:-1]) + (7,))
    _c0 = sin(alpha)
    _c1 = _c0*r0
    _c2 = 2*_c1
    _c3 = alpha_d**2
    _c4 = _c3*m1
    _c5 = _c3*m2
    _c6 = alpha - beta_L
    _c7 = sin(_c6)
    _c8 = _c7*l1
    _c9 = alpha - beta_R
    _c10 = sin(_c9)
    _c11 = _c10*l1
    _c12 = m1*r1
    _c13 = _c12*_c3
    _c14 = beta_L_d**2
    _c15 = _c14*m2
    _c16 = _c12*_c14
    _c17 = beta_R_d**2
    _c18 = _c17*m2
    _c19 = _c12*_c17
    _c20 = _c6 + gamma_L
    _c21 = sin(_c20)
    _c22 = _c5*r2
    _c23 = _c9 + gamma_R
    _c24 = sin(_c23)
    _c25 = _c21*r2
    _c26 = _c24*r2
    _c27 = gamma_L_d**2*m2
    _c28 = gamma_R_d**2*m2
    _c29 = 2*alpha_d*m2
    _c30 = 2*g
    _c31 = _c30*m1
    _c32 = _c30*m2
    _c33 = r0*cos(alpha)
    _c34 = 2*_c33
    _c35 = cos(_c6)
    _c36 = _c35*l1
    _c37 = cos(_c9)
    _c38 = _c37*l1
    _c39 = cos(_c20)
    _c40 = cos(_c23)
    _c41 = _c39*r2
    _c42 = _c40*r2
    _c43 = _c29*gamma_L_d
    _c44 = _c29*gamma_R_d
    _c45 = sin(beta_L)
    _c46 = l1*r0
    _c47 = _c45*_c46
    _c48 = sin(beta_R)
    _c49 = _c46*_c48
    _c50 = _c45*r0
    _c51 = _c48*r0
    _c52 = sin(beta_L - gamma_L)
    _c53 = r0*r2
    _c54 = _c52*_c53
    _c55 = sin(beta_R - gamma_R)
    _c56 = _c53*_c55
    _c57 = g*m2
    _c58 = F_Lx*_c39*l2 - F_Ly*_c21*l2 + _c25*_c57
    _c59 = F_Rx*_c40*l2 - F_Ry*_c24*l2 + _c26*_c57
    _c60 = _c12*g
    _c61 = sin(gamma_L)
    _c62 = l1*r2
    _c63 = _c61*_c62
    _c64 = 2*m2
    _c65 = F_Lx*_c36 - F_Ly*_c8 - _c27*_c63 - _c43*_c63 + _c57*_c8 + _c60*_c7 + _c63*_c64*beta_L_d*gamma_L_d
    _c66 = sin(gamma_R)
    _c67 = _c62*_c66
    _c68 = F_Rx*_c38 - F_Ry*_c11 + _c10*_c60 + _c11*_c57 - _c28*_c67 - _c44*_c67 + _c64*_c67*beta_R_d*gamma_R_d
    _c69 = _c22*r0
    _c70 = -_c52*_c69 + _c58
    _c71 = -_c55*_c69 + _c59
    _c72 = _c22*l1
    out[..., 0] = F_Lx + F_Rx - _c10*_c13 - _c10*_c19 + 2*_c10*alpha_d*beta_R_d*l1*m2 + 2*_c10*alpha_d*beta_R_d*m1*r1 - _c11*_c18 - _c11*_c5 - _c13*_c7 - _c15*_c25 - _c15*_c8 - _c16*_c7 - _c18*_c26 - _c2*_c4 - _c2*_c5 - _c21*_c22 + 2*_c21*alpha_d*beta_L_d*m2*r2 + 2*_c21*beta_L_d*gamma_L_d*m2*r2 - _c22*_c24 + 2*_c24*alpha_d*beta_R_d*m2*r2 + 2*_c24*beta_R_d*gamma_R_d*m2*r2 - _c25*_c27 - _c25*_c29*gamma_L_d - _c26*_c28 - _c26*_c29*gamma_R_d - _c5*_c8 + 2*_c7*alpha_d*beta_L_d*l1*m2 + 2*_c7*alpha_d*beta_L_d*m1*r1
    out[..., 1] = F_Ly + F_Ry - _c13*_c35 - _c13*_c37 - _c15*_c36 - _c15*_c41 - _c16*_c35 - _c18*_c38 - _c18*_c42 - _c19*_c37 - _c22*_c39 - _c22*_c40 - _c27*_c41 - _c28*_c42 - _c31 - _c32 - _c34*_c4 - _c34*_c5 + 2*_c35*alpha_d*beta_L_d*l1*m2 + 2*_c35*alpha_d*beta_L_d*m1*r1 - _c36*_c5 + 2*_c37*alpha_d*beta_R_d*l1*m2 + 2*_c37*alpha_d*beta_R_d*m1*r1 - _c38*_c5 + 2*_c39*alpha_d*beta_L_d*m2*r2 + 2*_c39*beta_L_d*gamma_L_d*m2*r2 + 2*_c40*alpha_d*beta_R_d*m2*r2 + 2*_c40*beta_R_d*gamma_R_d*m2*r2 - _c41*_c43 - _c42*_c44 - g*m0
    out[..., 2] = -F_Lx*_c33 + F_Ly*_c0*r0 - F_Rx*_c33 + F_Ry*_c0*r0 - _c1*_c31 - _c1*_c32 - _c15*_c47 - _c15*_c54 - _c16*_c50 - _c18*_c49 - _c18*_c56 - _c19*_c51 - _c27*_c54 - _c28*_c56 - _c43*_c54 - _c44*_c56 + 2*_c45*alpha_d*beta_L_d*l1*m2*r0 + 2*_c45*alpha_d*beta_L_d*m1*r0*r1 + 2*_c48*alpha_d*beta_R_d*l1*m2*r0 + 2*_c48*alpha_d*beta_R_d*m1*r0*r1 + 2*_c52*alpha_d*beta_L_d*m2*r0*r2 + 2*_c52*beta_L_d*gamma_L_d*m2*r0*r2 + 2*_c55*alpha_d*beta_R_d*m2*r0*r2 + 2*_c55*beta_R_d*gamma_R_d*m2*r0*r2 - _c58 - _c59 - _c65 - _c68
    out[..., 3] = M_L1 - _c13*_c50 - _c47*_c5 + _c65 + _c70
    out[..., 4] = M_R1 - _c13*_c51 - _c49*_c5 + _c68 + _c71
    out[..., 5] = M_L2 - _c15*_c63 - _c61*_c72 + 2*_c61*alpha_d*beta_L_d*l1*m2*r2 - _c70
    out[..., 6] = M_R2 - _c18*_c67 - _c66*_c72 + 2*_c66*alpha_d*beta_R_d*l1*m2*r2 - _c71
    return out

def foot_positions(q, p):
    """leg tips [x_L, y_L, x_R, y_R], shape (..., 4), m."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + (4,))
    _c0 = alpha - beta_L
    _c1 = _c0 + gamma_L
    _c2 = r0*sin(alpha) - x0
    _c3 = r0*cos(alpha) - y0
    _c4 = alpha - beta_R
    _c5 = _c4 + gamma_R
    out[..., 0] = -_c2 - l1*sin(_c0) - l2*sin(_c1)
    out[..., 1] = -_c3 - l1*cos(_c0) - l2*cos(_c1)
    out[..., 2] = -_c2 - l1*sin(_c4) - l2*sin(_c5)
    out[..., 3] = -_c3 - l1*cos(_c4) - l2*cos(_c5)
    return out

def foot_velocities(q, qd, p):
    """leg-tip velocities [xd_L, yd_L, xd_R, yd_R], shape (..., 4), m/s."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d, = _unstack(qd)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], p.shape[:-1]) + (4,))
    _c0 = -x0_d
    _c1 = alpha - beta_L
    _c2 = _c1 + gamma_L
    _c3 = l2*cos(_c2)
    _c4 = _c3 + l1*cos(_c1)
    _c5 = r0*cos(alpha)
    _c6 = l2*sin(_c2)
    _c7 = _c6 + l1*sin(_c1)
    _c8 = r0*sin(alpha)
    _c9 = alpha - beta_R
    _c10 = _c9 + gamma_R
    _c11 = l2*cos(_c10)
    _c12 = _c11 + l1*cos(_c9)
    _c13 = l2*sin(_c10)
    _c14 = _c13 + l1*sin(_c9)
    out[..., 0] = -_c0 - _c3*gamma_L_d + _c4*beta_L_d - alpha_d*(_c4 + _c5)
    out[..., 1] = _c6*gamma_L_d - _c7*beta_L_d + alpha_d*(_c7 + _c8) + y0_d
    out[..., 2] = -_c0 - _c11*gamma_R_d + _c12*beta_R_d - alpha_d*(_c12 + _c5)
    out[..., 3] = _c13*gamma_R_d - _c14*beta_R_d + alpha_d*(_c14 + _c8) + y0_d
    return out

def foot_jacobian(q, p):
    """d[x_L, y_L, x_R, y_R]/dq, shape (..., 4, 7); F enters b as J^T F."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + (4, 7))
    _c0 = r0*cos(alpha)
    _c1 = alpha - beta_L
    _c2 = _c1 + gamma_L
    _c3 = l2*cos(_c2)
    _c4 = _c3 + l1*cos(_c1)
    _c5 = r0*sin(alpha)
    _c6 = l2*sin(_c2)
    _c7 = _c6 + l1*sin(_c1)
    _c8 = alpha - beta_R
    _c9 = _c8 + gamma_R
    _c10 = l2*cos(_c9)
    _c11 = _c10 + l1*cos(_c8)
    _c12 = l2*sin(_c9)
    _c13 = _c12 + l1*sin(_c8)
    out[..., 0, 0] = 1
    out[..., 0, 2] = -_c0 - _c4
    out[..., 0, 3] = _c4
    out[..., 0, 5] = -_c3
    out[..., 1, 1] = 1
    out[..., 1, 2] = _c5 + _c7
    out[..., 1, 3] = -_c7
    out[..., 1, 5] = _c6
    out[..., 2, 0] = 1
    out[..., 2, 2] = -_c0 - _c11
    out[..., 2, 4] = _c11
    out[..., 2, 6] = -_c10
    out[..., 3, 1] = 1
    out[..., 3, 2] = _c13 + _c5
    out[..., 3, 4] = -_c13
    out[..., 3, 6] = _c12
    return out

def joint_positions(q, p):
    """[torso top, hip, knee L, tip L, knee R, tip R] as (x, y) pairs, shape (..., 12), m."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + (12,))
    _c0 = sin(alpha)
    _c1 = _c0*r0
    _c2 = cos(alpha)
    _c3 = _c2*r0
    _c4 = _c1 - x0
    _c5 = _c3 - y0
    _c6 = alpha - beta_L
    _c7 = _c4 + l1*sin(_c6)
    _c8 = _c5 + l1*cos(_c6)
    _c9 = _c6 + gamma_L
    _c10 = alpha - beta_R
    _c11 = _c4 + l1*sin(_c10)
    _c12 = _c5 + l1*cos(_c10)
    _c13 = _c10 + gamma_R
    out[..., 0] = _c0*l0 - _c1 + x0
    out[..., 1] = _c2*l0 - _c3 + y0
    out[..., 2] = -_c4
    out[..., 3] = -_c5
    out[..., 4] = -_c7
    out[..., 5] = -_c8
    out[..., 6] = -_c7 - l2*sin(_c9)
    out[..., 7] = -_c8 - l2*cos(_c9)
    out[..., 8] = -_c11
    out[..., 9] = -_c12
    out[..., 10] = -_c11 - l2*sin(_c13)
    out[..., 11] = -_c12 - l2*cos(_c13)
    return out

def center_of_mass(q, p):
    """whole-robot centre of mass (x, y), shape (..., 2), m."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + (2,))
    _c0 = 2*m1
    _c1 = 2*m2
    _c2 = (_c0 + _c1 + m0)**(-1.0)
    _c3 = r0*sin(alpha)
    _c4 = alpha - beta_L
    _c5 = sin(_c4)
    _c6 = l1*m2
    _c7 = alpha - beta_R
    _c8 = sin(_c7)
    _c9 = m1*r1
    _c10 = _c4 + gamma_L
    _c11 = m2*r2
    _c12 = _c7 + gamma_R
    _c13 = r0*cos(alpha)
    _c14 = cos(_c4)
    _c15 = cos(_c7)
    out[..., 0] = _c2*(-_c0*_c3 - _c1*_c3 - _c11*sin(_c10) - _c11*sin(_c12) - _c5*_c6 - _c5*_c9 - _c6*_c8 - _c8*_c9 + m0*x0 + 2*m1*x0 + 2*m2*x0)
    out[..., 1] = _c2*(-_c0*_c13 - _c1*_c13 - _c11*cos(_c10) - _c11*cos(_c12) - _c14*_c6 - _c14*_c9 - _c15*_c6 - _c15*_c9 + m0*y0 + 2*m1*y0 + 2*m2*y0)
    return out

def center_of_mass_velocity(q, qd, p):
    """velocity of the whole-robot centre of mass, shape (..., 2), m/s."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d, = _unstack(qd)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], p.shape[:-1]) + (2,))
    _c0 = alpha - beta_L
    _c1 = _c0 + gamma_L
    _c2 = m2*r2
    _c3 = _c2*cos(_c1)
    _c4 = 2*m1
    _c5 = 2*m2
    _c6 = (_c4 + _c5 + m0)**(-1.0)
    _c7 = _c6*gamma_L_d
    _c8 = alpha - beta_R
    _c9 = _c8 + gamma_R
    _c10 = _c2*cos(_c9)
    _c11 = _c6*gamma_R_d
    _c12 = cos(_c0)
    _c13 = l1*m2
    _c14 = m1*r1
    _c15 = _c12*_c13 + _c12*_c14 + _c3
    _c16 = cos(_c8)
    _c17 = _c10 + _c13*_c16 + _c14*_c16
    _c18 = r0*cos(alpha)
    _c19 = _c6*alpha_d
    _c20 = _c2*sin(_c1)
    _c21 = _c2*sin(_c9)
    _c22 = sin(_c0)
    _c23 = _c13*_c22 + _c14*_c22 + _c20
    _c24 = sin(_c8)
    _c25 = _c13*_c24 + _c14*_c24 + _c21
    _c26 = r0*sin(alpha)
    out[..., 0] = -_c10*_c11 + _c15*_c6*beta_L_d + _c17*_c6*beta_R_d - _c19*(_c15 + _c17 + _c18*_c4 + _c18*_c5) - _c3*_c7 + x0_d
    out[..., 1] = _c11*_c21 + _c19*(_c23 + _c25 + _c26*_c4 + _c26*_c5) + _c20*_c7 - _c23*_c6*beta_L_d - _c25*_c6*beta_R_d + y0_d
    return out

def kinetic_energy(q, qd, p):
    """T, shape (...), J."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d, = _unstack(qd)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], p.shape[:-1]) + ())
    _c0 = I2*alpha_d
    _c1 = alpha_d**2
    _c2 = x0_d**2
    _c3 = y0_d**2
    _c4 = I1*alpha_d
    _c5 = beta_L_d*gamma_L_d
    _c6 = beta_R_d*gamma_R_d
    _c7 = beta_L_d**2
    _c8 = (1/2)*I1
    _c9 = beta_R_d**2
    _c10 = (1/2)*I2
    _c11 = gamma_L_d**2
    _c12 = gamma_R_d**2
    _c13 = (1/2)*m0
    _c14 = r2**2
    _c15 = _c14*m2
    _c16 = _c15*alpha_d
    _c17 = l1**2
    _c18 = _c1*m2
    _c19 = r0**2
    _c20 = _c1*m1
    _c21 = r1**2
    _c22 = alpha_d*beta_L_d
    _c23 = _c17*m2
    _c24 = _c21*m1
    _c25 = alpha_d*beta_R_d
    _c26 = 2*r0
    _c27 = _c26*m1
    _c28 = alpha_d*x0_d
    _c29 = _c28*cos(alpha)
    _c30 = alpha_d*y0_d
    _c31 = _c30*sin(alpha)
    _c32 = _c26*m2
    _c33 = cos(gamma_L)
    _c34 = l1*m2
    _c35 = _c34*r2
    _c36 = _c33*_c35
    _c37 = alpha_d*gamma_L_d
    _c38 = cos(gamma_R)
    _c39 = _c35*_c38
    _c40 = alpha_d*gamma_R_d
    _c41 = (1/2)*_c7
    _c42 = _c41*m2
    _c43 = (1/2)*_c9
    _c44 = _c43*m2
    _c45 = (1/2)*_c15
    _c46 = _c18*l1
    _c47 = r0*cos(beta_L)
    _c48 = r0*cos(beta_R)
    _c49 = _c46*r2
    _c50 = _c20*r1
    _c51 = _c22*_c47
    _c52 = m1*r1
    _c53 = _c25*_c48
    _c54 = alpha - beta_L
    _c55 = sin(_c54)
    _c56 = _c30*_c55
    _c57 = alpha - beta_R
    _c58 = sin(_c57)
    _c59 = _c30*_c58
    _c60 = cos(_c54)
    _c61 = beta_L_d*x0_d
    _c62 = _c60*_c61
    _c63 = cos(_c57)
    _c64 = beta_R_d*x0_d
    _c65 = _c63*_c64
    _c66 = _c28*_c34
    _c67 = _c28*_c52
    _c68 = _c54 + gamma_L
    _c69 = sin(_c68)
    _c70 = m2*r2
    _c71 = _c30*_c70
    _c72 = _c57 + gamma_R
    _c73 = sin(_c72)
    _c74 = _c34*y0_d
    _c75 = _c55*beta_L_d
    _c76 = _c52*y0_d
    _c77 = _c70*cos(_c68)
    _c78 = _c58*beta_R_d
    _c79 = _c70*cos(_c72)
    _c80 = _c70*y0_d
    _c81 = _c69*_c80
    _c82 = _c73*_c80
    _c83 = r0*cos(beta_L - gamma_L)
    _c84 = _c70*_c83
    _c85 = r0*cos(beta_R - gamma_R)
    _c86 = _c70*_c85
    _c87 = _c18*r2
    out[...] = (1/2)*I0*_c1 + I1*_c1 + I2*_c1 - I2*_c5 - I2*_c6 - _c0*beta_L_d - _c0*beta_R_d + _c0*gamma_L_d + _c0*gamma_R_d + _c10*_c11 + _c10*_c12 + _c10*_c7 + _c10*_c9 + _c11*_c45 + _c12*_c45 + _c13*_c2 + _c13*_c3 + _c14*_c18 + _c14*_c42 + _c14*_c44 - _c15*_c5 - _c15*_c6 - _c16*beta_L_d - _c16*beta_R_d + _c16*gamma_L_d + _c16*gamma_R_d + _c17*_c18 + _c17*_c42 + _c17*_c44 + _c18*_c19 + _c19*_c20 + _c2*m1 + _c2*m2 + _c20*_c21 - _c22*_c23 - _c22*_c24 - 2*_c22*_c36 - _c22*_c84 - _c23*_c25 - _c24*_c25 + _c24*_c41 + _c24*_c43 - 2*_c25*_c39 - _c25*_c86 - _c27*_c29 + _c27*_c31 - _c28*_c77 - _c28*_c79 - _c29*_c32 + _c3*m1 + _c3*m2 + _c31*_c32 + _c33*_c49 - _c34*_c51 - _c34*_c53 + _c34*_c56 + _c34*_c59 + _c34*_c62 + _c34*_c65 + _c36*_c37 - _c36*_c5 + _c36*_c7 + _c37*_c84 + _c38*_c49 + _c39*_c40 - _c39*_c6 + _c39*_c9 - _c4*beta_L_d - _c4*beta_R_d + _c40*_c86 + _c46*_c47 + _c46*_c48 + _c47*_c50 + _c48*_c50 - _c51*_c52 - _c52*_c53 + _c52*_c56 + _c52*_c59 + _c52*_c62 + _c52*_c65 - _c60*_c66 - _c60*_c67 + _c61*_c77 - _c63*_c66 - _c63*_c67 + _c64*_c79 + _c69*_c71 + _c7*_c8 + _c71*_c73 - _c74*_c75 - _c74*_c78 - _c75*_c76 - _c76*_c78 - _c77*gamma_L_d*x0_d - _c79*gamma_R_d*x0_d + _c8*_c9 - _c81*beta_L_d + _c81*gamma_L_d - _c82*beta_R_d + _c82*gamma_R_d + _c83*_c87 + _c85*_c87
    return out

def potential_energy(q, p):
    """V, shape (...), J."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], p.shape[:-1]) + ())
    _c0 = 2*r0*cos(alpha)
    _c1 = alpha - beta_L
    _c2 = cos(_c1)
    _c3 = l1*m2
    _c4 = alpha - beta_R
    _c5 = cos(_c4)
    _c6 = m1*r1
    _c7 = m2*r2
    out[...] = g*(-_c0*m1 - _c0*m2 - _c2*_c3 - _c2*_c6 - _c3*_c5 - _c5*_c6 - _c7*cos(_c1 + gamma_L) - _c7*cos(_c4 + gamma_R) + m0*y0 + 2*m1*y0 + 2*m2*y0)
    return out

def energy(q, qd, p):
    """T + V, shape (...), J."""
    x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R, = _unstack(q)
    x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d, = _unstack(qd)
    l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2, = _unstack(p)
    out = np.zeros(np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], p.shape[:-1]) + ())
    _c0 = I2*alpha_d
    _c1 = g*y0
    _c2 = alpha_d**2
    _c3 = x0_d**2
    _c4 = y0_d**2
    _c5 = I1*alpha_d
    _c6 = beta_L_d*gamma_L_d
    _c7 = beta_R_d*gamma_R_d
    _c8 = 2*_c1
    _c9 = beta_L_d**2
    _c10 = (1/2)*I1
    _c11 = beta_R_d**2
    _c12 = (1/2)*I2
    _c13 = gamma_L_d**2
    _c14 = gamma_R_d**2
    _c15 = (1/2)*m0
    _c16 = r2**2
    _c17 = _c16*m2
    _c18 = _c17*alpha_d
    _c19 = 2*r0
    _c20 = _c19*cos(alpha)
    _c21 = _c20*m1
    _c22 = g*m2
    _c23 = l1**2
    _c24 = _c2*m2
    _c25 = r0**2
    _c26 = _c2*m1
    _c27 = r1**2
    _c28 = alpha_d*beta_L_d
    _c29 = _c23*m2
    _c30 = _c27*m1
    _c31 = alpha_d*beta_R_d
    _c32 = alpha_d*x0_d
    _c33 = alpha_d*y0_d
    _c34 = _c19*_c33*sin(alpha)
    _c35 = cos(gamma_L)
    _c36 = l1*m2
    _c37 = _c36*r2
    _c38 = _c35*_c37
    _c39 = alpha_d*gamma_L_d
    _c40 = cos(gamma_R)
    _c41 = _c37*_c40
    _c42 = alpha_d*gamma_R_d
    _c43 = (1/2)*_c9
    _c44 = _c43*m2
    _c45 = (1/2)*_c11
    _c46 = _c45*m2
    _c47 = (1/2)*_c17
    _c48 = _c24*l1
    _c49 = r0*cos(beta_L)
    _c50 = r0*cos(beta_R)
    _c51 = _c48*r2
    _c52 = _c26*r1
    _c53 = _c28*_c49
    _c54 = m1*r1
    _c55 = _c31*_c50
    _c56 = alpha - beta_L
    _c57 = cos(_c56)
    _c58 = _c57*g
    _c59 = alpha - beta_R
    _c60 = cos(_c59)
    _c61 = _c60*g
    _c62 = sin(_c56)
    _c63 = _c33*_c36
    _c64 = sin(_c59)
    _c65 = _c33*_c54
    _c66 = beta_L_d*x0_d
    _c67 = _c57*_c66
    _c68 = beta_R_d*x0_d
    _c69 = _c60*_c68
    _c70 = _c56 + gamma_L
    _c71 = cos(_c70)
    _c72 = _c22*r2
    _c73 = _c59 + gamma_R
    _c74 = cos(_c73)
    _c75 = _c32*_c36
    _c76 = _c32*_c54
    _c77 = sin(_c70)
    _c78 = m2*r2
    _c79 = _c33*_c78
    _c80 = sin(_c73)
    _c81 = _c36*y0_d
    _c82 = _c62*beta_L_d
    _c83 = _c54*y0_d
    _c84 = _c71*_c78
    _c85 = _c64*beta_R_d
    _c86 = _c74*_c78
    _c87 = _c78*y0_d
    _c88 = _c77*_c87
    _c89 = _c80*_c87
    _c90 = r0*cos(beta_L - gamma_L)
    _c91 = _c78*_c90
    _c92 = r0*cos(beta_R - gamma_R)
    _c93 = _c78*_c92
    _c94 = _c24*r2
    out[...] = (1/2)*I0*_c2 + I1*_c2 + I2*_c2 - I2*_c6 - I2*_c7 - _c0*beta_L_d - _c0*beta_R_d + _c0*gamma_L_d + _c0*gamma_R_d + _c1*m0 + _c10*_c11 + _c10*_c9 + _c11*_c12 + _c11*_c41 + _c12*_c13 + _c12*_c14 + _c12*_c9 + _c13*_c47 + _c14*_c47 + _c15*_c3 + _c15*_c4 + _c16*_c24 + _c16*_c44 + _c16*_c46 - _c17*_c6 - _c17*_c7 - _c18*beta_L_d - _c18*beta_R_d + _c18*gamma_L_d + _c18*gamma_R_d - _c20*_c22 - _c20*_c32*m2 - _c21*_c32 - _c21*g + _c23*_c24 + _c23*_c44 + _c23*_c46 + _c24*_c25 + _c25*_c26 + _c26*_c27 - _c28*_c29 - _c28*_c30 - 2*_c28*_c38 - _c28*_c91 - _c29*_c31 + _c3*m1 + _c3*m2 - _c30*_c31 + _c30*_c43 + _c30*_c45 - 2*_c31*_c41 - _c31*_c93 - _c32*_c84 - _c32*_c86 + _c34*m1 + _c34*m2 + _c35*_c51 - _c36*_c53 - _c36*_c55 - _c36*_c58 - _c36*_c61 + _c36*_c67 + _c36*_c69 + _c38*_c39 - _c38*_c6 + _c38*_c9 + _c39*_c91 + _c4*m1 + _c4*m2 + _c40*_c51 + _c41*_c42 - _c41*_c7 + _c42*_c93 + _c48*_c49 + _c48*_c50 + _c49*_c52 - _c5*beta_L_d - _c5*beta_R_d + _c50*_c52 - _c53*_c54 - _c54*_c55 - _c54*_c58 - _c54*_c61 + _c54*_c67 + _c54*_c69 - _c57*_c75 - _c57*_c76 - _c60*_c75 - _c60*_c76 + _c62*_c63 + _c62*_c65 + _c63*_c64 + _c64*_c65 + _c66*_c84 + _c68*_c86 - _c71*_c72 - _c72*_c74 + _c77*_c79 + _c79*_c80 + _c8*m1 + _c8*m2 - _c81*_c82 - _c81*_c85 - _c82*_c83 - _c83*_c85 - _c84*gamma_L_d*x0_d - _c86*gamma_R_d*x0_d - _c88*beta_L_d + _c88*gamma_L_d - _c89*beta_R_d + _c89*gamma_R_d + _c90*_c94 + _c92*_c94
    return out

