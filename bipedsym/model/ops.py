"""The handful of array operations the simulation formulas need, for NumPy and for CasADi.

The contact law, the PD law and the integrators are written once against this namespace, so the
NumPy reference path and the compiled CasADi path evaluate the same formulas.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class NumpyOps:
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    abs = staticmethod(np.abs)
    sign = staticmethod(np.sign)
    sqrt = staticmethod(np.sqrt)
    and_ = staticmethod(np.logical_and)
    or_ = staticmethod(np.logical_or)

    @staticmethod
    def vec(items):
        return np.array([np.asarray(i, dtype=float).item() for i in items])

    @staticmethod
    def concat(*parts):
        return np.concatenate([np.atleast_1d(p) for p in parts])

    @staticmethod
    def solve(A, b):
        return np.linalg.solve(A, b)


class CasadiOps:
    where = staticmethod(ca.if_else)
    maximum = staticmethod(ca.fmax)
    minimum = staticmethod(ca.fmin)
    abs = staticmethod(ca.fabs)
    sign = staticmethod(ca.sign)
    sqrt = staticmethod(ca.sqrt)
    and_ = staticmethod(ca.logic_and)
    or_ = staticmethod(ca.logic_or)

    @staticmethod
    def vec(items):
        return ca.vertcat(*items)

    @staticmethod
    def concat(*parts):
        return ca.vertcat(*parts)

    @staticmethod
    def solve(A, b):
        return cholesky_solve(A, b)


def cholesky_solve(A, b):
    """x with A x = b for a symmetric positive definite A, by Cholesky, written out for SX.

    A symbolic LU with pivoting would branch; A is SPD (tested), so a plain Cholesky is exact and
    stable and unrolls into straight-line code.
    """
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return ca.vertcat(*x)
