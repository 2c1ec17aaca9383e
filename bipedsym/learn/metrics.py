"""The paper's accuracy indices (Eqs. 14-17) of predicted values P against actual values A.

    RMSE         = sqrt(mean((P - A)**2))                   units of A
    MAE          = mean(|P - A|)                            units of A
    MAPE         = mean(|P - A| / |A|) * 100                %
    ModifiedMAPE = mean(|P - A|) / |mean(A)| * 100          %

MAPE divides sample by sample, so an actual value near zero (a joint angle crossing 0 rad, x0 at
the start) makes it explode; it is computed as the paper defines it and is infinite if any A is
exactly 0. The modified MAPE divides by the average actual value Av of the paper; its absolute
value is used so the index stays positive for a coordinate whose mean is negative. It is still
undefined (inf) when mean(A) == 0, and it depends on where the coordinate's zero lies: compare it
only across models of the same coordinate.

    >>> indices([1.0, 2.0, 4.0], [1.5, 2.0, 3.0])["MAE"]
    0.5
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._validate import finite_array

INDEX_NAMES = ("RMSE", "MAE", "MAPE", "ModifiedMAPE")


def _pair(actual, predicted) -> tuple[np.ndarray, np.ndarray]:
    a = finite_array(actual, "actual")
    p = finite_array(predicted, "predicted")
    if a.shape != p.shape:
        raise ValueError(f"actual and predicted must have the same shape, got {a.shape} and {p.shape}")
    if a.size == 0:
        raise ValueError("actual and predicted are empty, need at least one sample")
    return a, p


def rmse(actual: ArrayLike, predicted: ArrayLike) -> float:
    """Root mean squared error (Eq. 14), units of `actual`; arrays of any equal shape."""
    a, p = _pair(actual, predicted)
    return float(np.sqrt(np.mean((p - a) ** 2)))


def mae(actual: ArrayLike, predicted: ArrayLike) -> float:
    """Mean absolute error (Eq. 15), units of `actual`."""
    a, p = _pair(actual, predicted)
    return float(np.mean(np.abs(p - a)))


def mape(actual: ArrayLike, predicted: ArrayLike) -> float:
    """Mean absolute percentage error (Eq. 16), %: mean(|P - A| / |A|) * 100; inf if some A == 0."""
    a, p = _pair(actual, predicted)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(p - a) / np.abs(a)
    # 0/0 (exact prediction of a zero) contributes no error; x/0 with x > 0 is an infinite one.
    ratio = np.where((p == a), 0.0, ratio)
    return float(np.mean(ratio) * 100.0)


def modified_mape(actual: ArrayLike, predicted: ArrayLike) -> float:
    """Modified MAPE (Eq. 17), %: mean(|P - A|) / |mean(A)| * 100; inf if mean(A) == 0."""
    a, p = _pair(actual, predicted)
    err = float(np.mean(np.abs(p - a)))
    av = abs(float(np.mean(a)))
    if av == 0.0:
        return 0.0 if err == 0.0 else float("inf")
    return err / av * 100.0


def indices(actual: ArrayLike, predicted: ArrayLike) -> dict[str, float]:
    """All four indices of the paper: keys "RMSE", "MAE", "MAPE" (%), "ModifiedMAPE" (%).

    Parameters
    ----------
    actual, predicted : array-like, same shape (N,) (or any equal shape: indices pool all entries)

    Returns
    -------
    dict of str -> float
    """
    a, p = _pair(actual, predicted)
    return {"RMSE": rmse(a, p), "MAE": mae(a, p), "MAPE": mape(a, p), "ModifiedMAPE": modified_mape(a, p)}
