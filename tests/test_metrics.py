"""The paper's indices (Eqs. 14-17) against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bipedsym.learn.metrics import INDEX_NAMES, indices, mae, mape, modified_mape, rmse

A = np.array([2.0, -4.0, 5.0, 1.0])
P = np.array([3.0, -4.0, 3.0, 1.5])
# errors |P - A| = 1, 0, 2, 0.5


def test_rmse_by_hand():
    assert rmse(A, P) == pytest.approx(math.sqrt((1 + 0 + 4 + 0.25) / 4))


def test_mae_by_hand():
    assert mae(A, P) == pytest.approx(3.5 / 4)


def test_mape_by_hand():
    assert mape(A, P) == pytest.approx((1 / 2 + 0 / 4 + 2 / 5 + 0.5 / 1) / 4 * 100)


def test_modified_mape_by_hand_uses_abs_mean():
    # mean(A) = 1.0; a negated series has mean -1.0 and the same index.
    assert modified_mape(A, P) == pytest.approx(3.5 / 4 / 1.0 * 100)
    assert modified_mape(-A, -P) == pytest.approx(modified_mape(A, P))


def test_indices_keys_and_values():
    out = indices(A, P)
    assert tuple(out) == INDEX_NAMES
    assert out["RMSE"] == pytest.approx(rmse(A, P)) and out["ModifiedMAPE"] == pytest.approx(87.5)


def test_perfect_prediction_is_zero_even_through_zero_actuals():
    a = np.array([0.0, 1.0, -2.0])
    assert indices(a, a) == {"RMSE": 0.0, "MAE": 0.0, "MAPE": 0.0, "ModifiedMAPE": 0.0}


def test_mape_infinite_when_actual_zero_and_error():
    assert math.isinf(mape([0.0, 1.0], [0.1, 1.0]))
    assert math.isinf(modified_mape([-1.0, 1.0], [0.0, 1.0]))


def test_rmse_at_least_mae():
    rng = np.random.default_rng(0)
    a, p = rng.normal(size=50), rng.normal(size=50)
    assert rmse(a, p) >= mae(a, p)


@pytest.mark.parametrize(("a", "p", "match"), [
    (np.zeros(3), np.zeros(4), "same shape"),
    ([], [], "empty"),
    ([1.0, np.nan], [1.0, 1.0], "finite"),
])
def test_bad_inputs_named(a, p, match):
    with pytest.raises(ValueError, match=match):
        indices(a, p)
