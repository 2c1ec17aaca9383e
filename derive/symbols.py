"""Symbol table of the five-link biped, in the paper's names and order.

Every symbol the derivation uses is declared here once, with its meaning, unit and the place in the
paper where it appears. The order of each tuple is the order of the arrays at run time: `Q` is the
paper's Eq. 1, `M` its Eq. 2, `F` its Eq. 3 (with the extraction's F_Lx F_Ry F_Lx F_Ry read as the
intended F_Lx F_Ly F_Rx F_Ry), `PARAMS` the paper's Fig. 1 constants followed by the optional link
inertias that the paper's point-mass model sets to zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp


@dataclass(frozen=True)
class Entry:
    """One row of the symbol table."""

    name: str
    meaning: str
    unit: str
    source: str


# Generalised coordinates, Eq. 1 and Fig. 1a.
COORDINATES = (
    Entry("x0", "horizontal position of the torso centre of mass", "m", "Eq. 1"),
    Entry("y0", "vertical position of the torso centre of mass (up)", "m", "Eq. 1"),
    Entry("alpha", "torso angle from the upward vertical, forward positive", "rad", "Eq. 1"),
    Entry("beta_L", "left thigh angle relative to the torso, forward swing positive", "rad", "Eq. 1"),
    Entry("beta_R", "right thigh angle relative to the torso, forward swing positive", "rad", "Eq. 1"),
    Entry("gamma_L", "left knee angle relative to the thigh, flexion positive", "rad", "Eq. 1"),
    Entry("gamma_R", "right knee angle relative to the thigh, flexion positive", "rad", "Eq. 1"),
)

# Joint moments, Eq. 2 and Fig. 1b: hips (torso-thigh) first, then knees (thigh-shank).
MOMENTS = (
    Entry("M_L1", "left hip moment, torso on left thigh", "N m", "Eq. 2"),
    Entry("M_R1", "right hip moment, torso on right thigh", "N m", "Eq. 2"),
    Entry("M_L2", "left knee moment, thigh on left shank", "N m", "Eq. 2"),
    Entry("M_R2", "right knee moment, thigh on right shank", "N m", "Eq. 2"),
)

# Ground forces on the leg tips, Eq. 3 and Fig. 1b.
FORCES = (
    Entry("F_Lx", "horizontal ground force on the left tip", "N", "Eq. 3"),
    Entry("F_Ly", "vertical ground force on the left tip", "N", "Eq. 3"),
    Entry("F_Rx", "horizontal ground force on the right tip", "N", "Eq. 3"),
    Entry("F_Ry", "vertical ground force on the right tip", "N", "Eq. 3"),
)

# The leg's inverse kinematics (derive/kinematics.py `leg_ik`, which the walking controller runs): the
# tip's place relative to the hip, and the reach the solution is clipped to.
LEG_TARGET = (
    Entry("d_x", "forward distance of the leg tip from the hip", "m", "leg_ik"),
    Entry("d_y", "height of the leg tip above the hip (negative below it)", "m", "leg_ik"),
)
REACH = (
    Entry("reach_margin", "least hip-tip distance beyond |l1 - l2| (a fully folded leg has no unique knee)", "m",
          "leg_ik"),
    Entry("reach_fraction", "greatest hip-tip distance as a fraction of l1 + l2 (a straight leg has no unique "
          "knee either)", "1", "leg_ik"),
)

# Body parameters, Fig. 1a; I0..I2 are this project's optional rotational inertias (paper: 0).
PARAMETERS = (
    Entry("l0", "torso length (drawing only: no term of A or b depends on it)", "m", "Fig. 1a"),
    Entry("l1", "thigh length, hip to knee", "m", "Fig. 1a"),
    Entry("l2", "shank length, knee to leg tip", "m", "Fig. 1a"),
    Entry("m0", "torso mass", "kg", "Fig. 1a"),
    Entry("m1", "thigh mass (each)", "kg", "Fig. 1a"),
    Entry("m2", "shank mass (each)", "kg", "Fig. 1a"),
    Entry("r0", "hip to torso centre of mass", "m", "Fig. 1a"),
    Entry("r1", "hip to thigh centre of mass", "m", "Fig. 1a"),
    Entry("r2", "knee to shank centre of mass", "m", "Fig. 1a"),
    Entry("g", "gravitational acceleration (acts along -y)", "m/s^2", "App. A"),
    Entry("I0", "torso moment of inertia about its centre of mass", "kg m^2", "extension, paper: 0"),
    Entry("I1", "thigh moment of inertia about its centre of mass", "kg m^2", "extension, paper: 0"),
    Entry("I2", "shank moment of inertia about its centre of mass", "kg m^2", "extension, paper: 0"),
)


def _symbols(entries, **assumptions):
    return tuple(sp.Symbol(e.name, **assumptions) for e in entries)


q = sp.Matrix(_symbols(COORDINATES, real=True))
qd = sp.Matrix([sp.Symbol(f"{e.name}_d", real=True) for e in COORDINATES])
qdd = sp.Matrix([sp.Symbol(f"{e.name}_dd", real=True) for e in COORDINATES])  # the regressor's q''
M = sp.Matrix(_symbols(MOMENTS, real=True))
F = sp.Matrix(_symbols(FORCES, real=True))
params = _symbols(PARAMETERS, positive=True)

leg_target = sp.Matrix(_symbols(LEG_TARGET, real=True))
reach = sp.Matrix(_symbols(REACH, positive=True))

x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R = q
x0_d, y0_d, alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d = qd
M_L1, M_R1, M_L2, M_R2 = M
F_Lx, F_Ly, F_Rx, F_Ry = F
l0, l1, l2, m0, m1, m2, r0, r1, r2, g, I0, I1, I2 = params

#: The regressor's split of the parameters (derive/regressor.py): `KNOWN` are measured directly
#: (lengths with a tape, g from the site) and are an input of the regressor; `UNKNOWN` are what the
#: equations of motion identify, through products of them. l0 enters no term of A or b.
KNOWN = (l1, l2, g)
UNKNOWN = (m0, m1, m2, r0, r1, r2, I0, I1, I2)

#: The paper's model has point-mass links: substituting this gives its Appendix A.
POINT_MASSES = {I0: 0, I1: 0, I2: 0}
