"""The paper's Appendix A, transcribed as printed.

Only what the text extraction evidently lost is corrected, each correction marked `# extraction:`.
Two kinds of loss recur:

* the minus sign (U+2212) is dropped while "+" survives: in b5..b7 every place where two terms
  meet without an operator is restored as "-" (b5 then reads exactly like the printed b4 with
  L -> R, which is how its neighbours are laid out);
* subscripts are garbled: beta_1 for beta_L, F_Lv / F_R_w for F_Ly / F_Ry, F_R2 / F_R3 for
  F_Rx / F_Ry, t_5 / t_0 / r_5 for r_0 / r_2, m_z r_z for m_2 r_2, beta_perp for beta_L/beta_R.

Nothing else is changed: a sign or factor that the extraction printed clearly is kept even where
it is physically wrong, because finding those is the point of the cross-check. The derivation in
`lagrange.py` is the source of truth.
"""

from __future__ import annotations

import sympy as sp

from .symbols import (
    M_L1,
    M_L2,
    M_R1,
    M_R2,
    F_Lx,
    F_Ly,
    F_Rx,
    F_Ry,
    alpha,
    alpha_d,
    beta_L,
    beta_L_d,
    beta_R,
    beta_R_d,
    g,
    gamma_L,
    gamma_L_d,
    gamma_R,
    gamma_R_d,
    l1,
    l2,
    m0,
    m1,
    m2,
    r0,
    r1,
    r2,
)

cos, sin = sp.cos, sp.sin
a, bL, bR, gL, gR = alpha, beta_L, beta_R, gamma_L, gamma_R
ad, bLd, bRd, gLd, gRd = alpha_d, beta_L_d, beta_R_d, gamma_L_d, gamma_R_d

#: Upper triangle of A(q) as printed (A_ij for i <= j).
A = {
    "A11": m0 + 2 * m1 + 2 * m2,
    "A12": sp.Integer(0),
    "A13": -2 * (m1 + m2) * r0 * cos(a)
    - (l1 * m2 + m1 * r1) * cos(a - bL)
    - (l1 * m2 + m1 * r1) * cos(a - bR)
    - m2 * r2 * (cos(a - bL + gL) + cos(a - bR + gR)),
    # extraction: beta_1, gamma_1 -> beta_L, gamma_L
    "A14": (l1 * m2 + m1 * r1) * cos(a - bL) + m2 * r2 * cos(a - bL + gL),
    "A15": (l1 * m2 + m1 * r1) * cos(a - bR) + m2 * r2 * cos(a - bR + gR),
    "A16": -m2 * r2 * cos(a - bL + gL),
    "A17": -m2 * r2 * cos(a - bR + gR),
    "A22": m0 + 2 * m1 + 2 * m2,
    "A23": 2 * (m1 + m2) * r0 * sin(a)
    + (l1 * m2 + m1 * r1) * sin(a - bL)
    + (l1 * m2 + m1 * r1) * sin(a - bR)
    + m2 * r2 * (sin(a - bL + gL) + sin(a - bR + gR)),
    # extraction: beta_1, gamma_1 -> beta_L, gamma_L
    "A24": -(l1 * m2 + m1 * r1) * sin(a - bL) - m2 * r2 * sin(a - bL + gL),
    "A25": -(l1 * m2 + m1 * r1) * sin(a - bR) - m2 * r2 * sin(a - bR + gR),
    "A26": m2 * r2 * sin(a - bL + gL),
    "A27": m2 * r2 * sin(a - bR + gR),
    "A33": 2 * l1**2 * m2
    + 2 * (m1 + m2) * r0**2
    + 2 * (m1 * r1**2 + m2 * r2**2)
    + 2 * (l1 * m2 + m1 * r1) * r0 * (cos(bL) + cos(bR))
    + 2 * m2 * r0 * r2 * (cos(bL - gL) + cos(bR - gR))
    + 2 * l1 * m2 * r2 * (cos(gL) + cos(gR)),
    "A34": -(l1**2) * m2
    - (m1 * r1**2 + m2 * r2**2)
    - (l1 * m2 + m1 * r1) * r0 * cos(bL)
    - m2 * r0 * r2 * cos(bL - gL)
    - l1 * m2 * r2 * cos(gL),
    "A35": -(l1**2) * m2
    - (m1 * r1**2 + m2 * r2**2)
    - (l1 * m2 + m1 * r1) * r0 * cos(bR)
    - m2 * r0 * r2 * cos(bR - gR)
    - l1 * m2 * r2 * cos(gR),
    "A36": m2 * r2 * (r2 + r0 * cos(bL - gL) + l1 * cos(gL)),
    "A37": m2 * r2 * (r2 + r0 * cos(bR - gR) + l1 * cos(gR)),
    "A44": l1**2 * m2 + (m1 * r1**2 + m2 * r2**2) + 2 * l1 * m2 * r2 * cos(gL),
    "A45": sp.Integer(0),
    # extraction: printed under the label A_44; it is the entry between A45 and A47
    "A46": m2 * r2 * (-r2 - l1 * cos(gL)),
    "A47": sp.Integer(0),
    "A55": l1**2 * m2 + (m1 * r1**2 + m2 * r2**2) + 2 * l1 * m2 * r2 * cos(gR),
    "A56": sp.Integer(0),
    "A57": -m2 * r2 * (r2 + l1 * cos(gR)),
    "A66": m2 * r2**2,
    "A67": sp.Integer(0),
    "A77": m2 * r2**2,
}

#: b(q, q', M, F) as printed.
b = {
    "b1": -2 * ad**2 * (m1 + m2) * r0 * sin(a)
    + F_Rx
    + F_Lx
    - m2 * r2 * (gLd**2 + bLd**2 + ad**2 - 2 * (gLd * bLd - gLd * ad + bLd * ad)) * sin(a - bL + gL)
    + (m1 * r1 + l1 * m2)
    * ((2 * bRd * ad - bRd**2 - ad**2) * sin(a - bR) + (2 * bLd * ad - bLd**2 - ad**2) * sin(a - bL))
    - m2 * r2 * (gRd**2 + bRd**2 + ad**2 + 2 * (gRd * bRd - gRd * ad + bRd * ad)) * sin(a - bR + gR),
    # extraction: the line break splits one bracket "[(...)cos(a - bR) + (...)cos(a - bL)]"
    "b2": -2 * ad**2 * (m1 + m2) * r0 * cos(a)
    - m2 * r2 * (gLd**2 + bLd**2 + ad**2 - 2 * (gLd * bLd - gLd * ad + bLd * ad)) * cos(a - bL + gL)
    + F_Ry
    + F_Ly
    - m2 * r2 * (gRd**2 + bRd**2 + ad**2 + 2 * (gRd * bRd - gRd * ad + bRd * ad)) * cos(a - bR + gR)
    - g * (m0 + 2 * m2)
    + (m1 * r1 + l1 * m2)
    * ((2 * bRd * ad - bRd**2 - ad**2) * cos(a - bR) + (2 * bLd * ad - bLd**2 - ad**2) * cos(a - bL)),
    # extraction: F_Lv, F_Rv -> F_Ly, F_Ry in "r0 sin(a)[...]"; in "l1[F_Rv cos + F_Rv sin]" the
    # first multiplies cos like its neighbour F_Lx cos and is F_Rx, the second F_Ry; F_R_w, F_L_w
    # -> F_Ry, F_Ly; hats -> dots; beta_perp -> beta_L, beta_R in their order of appearance.
    "b3": m2 * r2 * l1 * ((gRd**2 - 2 * gRd * bRd) * sin(gR) + (gLd**2 - 2 * gLd * bLd) * sin(gL))
    + r0 * sin(a) * (F_Ly + F_Ry - 2 * g * (m1 + m2))
    - l1 * (F_Rx * cos(a - bR) + F_Ry * sin(a - bR) + F_Lx * cos(a - bL) + F_Ly * sin(a - bL))
    - l2
    * (
        F_Rx * cos(a - bR + gR)
        - F_Ry * sin(a - bR + gR)
        + F_Lx * cos(a - bL + gL)
        - F_Ly * sin(a - bL + gL)
    )
    - r0 * cos(a) * (F_Ly + F_Ry)
    - g * m2 * r2 * (sin(a - bL + gL) + sin(a - bR + gR))
    - m2
    * r0
    * r2
    * (
        (gLd**2 + bLd**2 - 2 * (gLd * bLd - gLd * ad + bLd * ad)) * sin(bL - gL)
        + (gRd**2 + bRd**2 - 2 * (gRd * bRd - gRd * ad + bRd * ad)) * sin(bR - gR)
    )
    - (m1 * r0 * r1 + m2 * r0 * l1) * ((bRd**2 - 2 * bRd * ad) * sin(bR) + (bLd**2 - 2 * bLd * ad) * sin(bL))
    - g * (l1 * m2 + m1 * r1) * (sin(a - bL) + sin(a - bR)),
    # extraction: F_L_2 1_2 -> F_Ly l2
    "b4": M_L1
    + F_Lx * l1 * cos(a - bL)
    + F_Lx * l2 * cos(a - bL + gL)
    - (F_Ly * l1 - g * m2 * l1 - g * m1 * r1) * sin(a - bL)
    - ad**2 * (m1 * r1 + l1 * m2) * r0 * sin(bL)
    - ad**2 * m2 * r0 * r2 * sin(bL - gL)
    - l1 * m2 * r2 * (gLd**2 + 2 * (ad - bLd) * gLd) * sin(gL)
    - (F_Ly * l2 - g * m2 * r2) * sin(a - bL + gL),
    # extraction: every lost operator restored as "-"; F_R2 -> F_Rx, F_R3 -> F_Ry, t_5 -> r0,
    # "r_5 r_5" -> r0 r2
    "b5": M_R1
    + F_Rx * l1 * cos(a - bR)
    + F_Rx * l2 * cos(a - bR + gR)
    - (F_Ry * l1 - g * m2 * l1 - g * m1 * r1) * sin(a - bR)
    - ad**2 * (m1 * r1 + l1 * m2) * r0 * sin(bR)
    - ad**2 * m2 * r0 * r2 * sin(bR - gR)
    - l1 * m2 * r2 * (gRd**2 + 2 * (ad - bRd) * gRd) * sin(gR)
    - (F_Ry * l2 - g * m2 * r2) * sin(a - bR + gR),
    # extraction: every lost operator restored as "-"; t_0 -> r0, m_z r_z -> m2 r2
    "b6": M_L2
    - F_Lx * l2 * cos(a - bL + gL)
    + ad**2 * m2 * r0 * r2 * sin(bL - gL)
    - l1 * m2 * r2 * (ad**2 + 2 * (ad - bLd) * bLd) * sin(gL)
    - (F_Ly * l2 - g * m2 * r2) * sin(a - bL + gL),
    # extraction: every lost operator restored as "-"; the two bare F_R read F_Rx (with cos, as in
    # b6) and F_Ry (with sin)
    "b7": M_R2
    - F_Rx * l2 * cos(a - bR + gR)
    + ad**2 * m2 * r0 * r2 * sin(bR - gR)
    - l1 * m2 * r2 * (ad**2 + 2 * (ad - bRd) * bRd) * sin(gR)
    - (F_Ry * l2 - g * m2 * r2) * sin(a - bR + gR),
}

#: Entries whose verdict depends on an operator that the extraction lost (restored as "-").
RESTORED_SIGNS = ("b5", "b6", "b7")
