"""The equations of motion as a regressor: linear in a base set of products of the body parameters.

Every entry of A(q) q'' - b(q, q', M, F) (paper Eq. 4) is a polynomial in the unknown parameters
m0, m1, m2, r0, r1, r2, I0, I1, I2 (`symbols.UNKNOWN`) whose coefficients are functions of the
state and of the known constants l1, l2, g (`symbols.KNOWN`)::

    A q'' - b = Y(q, q', q'', F; l1, l2, g) theta - y0(q, M, F; l1, l2)

The derivation, in order:

1. collect: expand A q'' - b in the parameter monomials (m0, m1 r1, m1 r0 r1, ..., 17 of them;
   r0 alone through the tip forces, since the hip sits r0 below the torso's centre, the origin
   of the coordinates); the parameter-free part is -y0 = -(Q_M + J_tips^T F at r0 = 0);
2. reduce: evaluate the 17 columns on random states (of one robot with random l1, l2, g) and keep them in
   `PREFERENCE` order while each adds to the numerical column rank; every column left out is an
   exact combination of kept ones, solved symbolically over Q(l1, l2, g) by matching the
   coefficients of each trigonometric-polynomial term, which folds its monomial into the base
   parameter of each column it combines (the classic lumping of a distal link's mass into its
   proximal joint: m2 at l1 along the thigh, the legs' masses at r0 along the torso);
3. the same base set serves the two other forms the identification needs, checked exactly: the
   momentum A(q) q' = Y_p(q, q') theta, and the remaining generalised force
   f = dT/dq - dV/dq + Q = Y_f(q, q', F) theta + y0, so that A q'' - b = d/dt(A q') - f.

What the base set says (its 10 entries, `base_parameters`): the total mass; the torso's first and
second moments about its centre with the legs lumped at the hip (m1 + m2) r0, I0 + 2 (m1 + m2)
r0^2; the thigh's with the shank lumped at the knee, m1 r1 + m2 l1 and I1 + m1 r1^2 + m2 l1^2;
the shank's, m2 r2 and I2 + m2 r2^2; r0 itself (the forces' lever arm about the torso's centre);
and r0 times the thigh's and the shank's first moments. With I0 = I1 = I2 = 0 (the paper's point
masses) the six parameters m0, m1, m2, r0, r1, r2 follow, with four equations to spare; with free
inertias only m0, r0, I0, m1 + m2 and the four leg moments do (one leg direction is lost: the
split of m1 + m2 between thigh and shank). Checked numerically here (`RANK_SAMPLES` random states
give column rank 10 of 17) and again on the emitted functions by ``tests/test_identify.py``.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import sympy as sp

from . import lagrange
from .emit import Output
from .lagrange import compact
from .symbols import KNOWN, UNKNOWN, F, M, q, qd, qdd

#: Monomials in the order they are offered to the base set: the first of a dependent group is kept
#: and names its base parameter (so m0 stands for the total mass, I1 for the thigh's second moment).
PREFERENCE = (
    "m0", "r0", "m1*r0", "I0", "m1*r1", "I1", "m2*r2", "I2", "m1*r0*r1", "m2*r0*r2",
    "m1", "m2", "m2*r0", "m1*r0**2", "m2*r0**2", "m1*r1**2", "m2*r2**2",
)
RANK_SAMPLES = 40
RANK_SEED = 20080102
RANK_RTOL = 1e-9  # a column is independent when it adds a singular value above this (columns scaled)

#: What the regressor's columns are functions of (its coefficients are functions of KNOWN).
_STATE = (*q, *qd, *qdd, *M, *F)


def _monomial(powers) -> sp.Expr:
    return sp.Mul(*[s**k for s, k in zip(UNKNOWN, powers, strict=True)])


def _collect(value: sp.Matrix) -> tuple[dict[sp.Expr, sp.Matrix], sp.Matrix]:
    """{monomial: coefficient column (n,)} and the parameter-free part of `value` (n,)."""
    columns: dict[sp.Expr, list] = {}
    constant = sp.zeros(value.rows, 1)
    for i, entry in enumerate(value):
        for powers, coefficient in sp.Poly(sp.expand(entry), *UNKNOWN).terms():
            if not any(powers):
                constant[i] = coefficient
                continue
            columns.setdefault(_monomial(powers), [0] * value.rows)[i] = coefficient
    return {m: sp.Matrix(c) for m, c in columns.items()}, constant


@cache
def equations() -> sp.Matrix:
    """A q'' - b (7,)."""
    return (lagrange.mass_matrix() * qdd - lagrange.rhs()).applyfunc(compact)


@cache
def momentum() -> sp.Matrix:
    """Generalised momentum A(q) q' (7,)."""
    return (lagrange.mass_matrix() * qd).applyfunc(compact)


@cache
def generalized_force() -> sp.Matrix:
    """f = dT/dq - dV/dq + Q (7,), so that A q'' - b = d/dt(A q') - f."""
    T, V = lagrange.kinetic_energy(), lagrange.potential_energy()
    f = sp.Matrix([T.diff(s) - V.diff(s) for s in q]) + lagrange.generalized_forces()
    return f.applyfunc(compact)


def _independent_columns(columns: dict[sp.Expr, sp.Matrix]) -> list[sp.Expr]:
    """The monomials, in PREFERENCE order, whose columns each raise the numerical rank."""
    order = [sp.sympify(name, locals={s.name: s for s in UNKNOWN}) for name in PREFERENCE]
    if set(order) != set(columns):
        raise AssertionError(f"PREFERENCE {sorted(map(str, order))} != monomials {sorted(map(str, columns))}")
    inputs = (*q, *qd, *qdd, *F, *KNOWN)
    f = sp.lambdify(inputs, sp.Matrix.hstack(*(columns[m] for m in order)), "numpy")
    rng = np.random.default_rng(RANK_SEED)
    known = rng.uniform(0.3, 1.5, len(KNOWN))  # one robot: the lumping's coefficients depend on l1, l2
    rows = []
    for _ in range(RANK_SAMPLES):
        x = rng.normal(size=len(inputs) - len(KNOWN))
        rows.append(np.asarray(f(*x, *known), dtype=float))
    Y = np.vstack(rows)
    Y /= np.linalg.norm(Y, axis=0)
    kept: list[int] = []
    for j in range(len(order)):
        s = np.linalg.svd(Y[:, kept + [j]], compute_uv=False)
        if s[-1] > RANK_RTOL * s[0]:
            kept.append(j)
    rank = np.linalg.matrix_rank(Y, tol=RANK_RTOL * np.linalg.norm(Y, 2))
    if rank != len(kept):  # pragma: no cover - guards the greedy selection
        raise AssertionError(f"greedy kept {len(kept)} columns, the regressor's rank is {rank}")
    return [order[j] for j in kept]


def _terms(column: sp.Matrix) -> dict[tuple, sp.Expr]:
    """{(row, state term): coefficient in Q(l1, l2, g)} of a column of trigonometric polynomials."""
    out = {}
    for i, entry in enumerate(column):
        entry = sp.expand(entry)
        if entry == 0:
            continue
        gens = sorted(entry.atoms(sp.sin, sp.cos), key=sp.default_sort_key)
        gens += [s for s in _STATE if entry.has(s)]
        for powers, coefficient in sp.Poly(entry, *gens).terms():
            term = sp.Mul(*[g**k for g, k in zip(gens, powers, strict=True)])
            out[(i, term)] = out.get((i, term), 0) + coefficient
    return out


def _combination(column: sp.Matrix, basis: list[sp.Matrix]) -> list[sp.Expr]:
    """Coefficients c (over Q(l1, l2, g)) with column == sum c_k basis_k, exactly; or raise."""
    c = sp.symbols(f"_k0:{len(basis)}")
    target, parts = _terms(column), [_terms(b) for b in basis]
    keys = set(target).union(*parts)
    eqs = [target.get(k, 0) - sum(ck * p.get(k, 0) for ck, p in zip(c, parts, strict=True)) for k in keys]
    solutions = sp.linsolve(eqs, c)
    if not solutions:  # pragma: no cover - guards the numerical rank
        raise AssertionError("a column that is numerically dependent is no exact combination of the kept ones")
    (solution,) = solutions
    return [sp.factor(v) for v in solution]


@cache
def base() -> tuple[tuple[sp.Expr, ...], tuple[sp.Expr, ...]]:
    """(kept monomials, base parameters theta as expressions in the parameters), both (n_base,)."""
    columns, _ = _collect(equations())
    kept = _independent_columns(columns)
    theta = list(kept)
    for monomial, column in columns.items():
        if monomial in kept:
            continue
        for k, c in enumerate(_combination(column, [columns[m] for m in kept])):
            theta[k] += c * monomial
    return tuple(kept), tuple(sp.expand(t) for t in theta)


def _reduced(value: sp.Matrix, name: str) -> tuple[sp.Matrix, sp.Matrix]:
    """(Y, constant) of `value` = Y theta + constant on the base set, checked exactly."""
    kept, theta = base()
    columns, constant = _collect(value)
    Y = sp.Matrix.hstack(*(columns.get(m, sp.zeros(value.rows, 1)) for m in kept))
    check = (Y * sp.Matrix(theta) + constant - value).applyfunc(compact)
    if check != sp.zeros(value.rows, 1):  # pragma: no cover - guards the lumping
        raise AssertionError(f"{name}: the base parameters do not reproduce it: {check.T}")
    return Y, constant


@cache
def regressors() -> dict[str, sp.Matrix]:
    """Y, y0, Y_p, Y_f: A q'' - b = Y theta - y0, A q' = Y_p theta, f = Y_f theta + y0."""
    Y, minus_y0 = _reduced(equations(), "A q'' - b")
    Y_p, zero = _reduced(momentum(), "A q'")
    Y_f, y0 = _reduced(generalized_force(), "f")
    if zero != sp.zeros(7, 1) or (y0 + minus_y0).applyfunc(compact) != sp.zeros(7, 1):  # pragma: no cover
        raise AssertionError("the parameter-free parts of A q'' - b and f differ")
    return {"Y": Y, "y0": y0, "Y_p": Y_p, "Y_f": Y_f}


def names() -> tuple[str, ...]:
    """The base parameters as text, e.g. 'm0 + 2*m1 + 2*m2'."""
    return tuple(str(t) for t in base()[1])


def outputs() -> list[Output]:
    """The regressor's emitted functions (after `emit.outputs()`, in this order)."""
    r = regressors()
    n = len(base()[1])
    return [
        Output("regressor", ("q", "qd", "qdd", "F", "k"), r["Y"],
               f"Y of A q'' - b = Y theta - y0, shape (..., 7, {n}); theta from base_parameters(p)", "Y"),
        Output("regressor_known", ("q", "M", "F", "k"), r["y0"],
               "y0 of A q'' - b = Y theta - y0: the parameter-free generalised force, shape (..., 7), N and N m",
               "y0"),
        Output("momentum_regressor", ("q", "qd", "k"), r["Y_p"],
               f"Y_p of the generalised momentum A(q) q' = Y_p theta, shape (..., 7, {n})", "Y_p"),
        Output("force_regressor", ("q", "qd", "F", "k"), r["Y_f"],
               f"Y_f of f = dT/dq - dV/dq + Q = Y_f theta + y0 (A q'' - b = d/dt(A q') - f), shape (..., 7, {n})",
               "Y_f"),
        Output("base_parameters", ("p",), sp.Matrix(base()[1]),
               f"theta(p), the {n} identifiable products, shape (..., {n}); names in BASE_PARAMETERS", "theta"),
    ]
